"""The fleet in containers, measured (DESIGN §15): image builds and sizes, the step round trip
between containers on a bridge network (TCP and TLS) against loopback on this host in the same
run, 16 agents in containers against the same fleet on loopback, and the time from
``dynafleet compose-demo`` (what ``make compose-demo`` runs once the images are current) to the
first step.

Run: ``.venv/bin/python -m bench.bench_containers [--rebuild] [--write]`` (``--rebuild``: the
three images built again from nothing, which takes minutes; ``--write``: bench/CONTAINER_RESULTS.md;
``--quick``: a smoke run). Needs a Docker engine with the Compose tool and the images.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.bench_fleet import BENCH_MAZE, fleet_rate, step_round_trip
from bench.machine import describe
from fleet.apps.containers import images
from fleet.apps.containers.bundle import ComposeSpec, write_bundle
from fleet.apps.containers.demo import Monitor, unique_project, wait_log
from fleet.apps.containers.engine import EngineError, docker, require_engine
from fleet.apps.containers.project import Project
from fleet.apps.containers.tls import add_tls, make_certificates
from fleet.apps.run_config import RunConfig
from fleet.wire.session import free_port

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "CONTAINER_RESULTS.md"


# -- TLS ----------------------------------------------------------------------------------------

def loopback_tls_rtt(samples: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        tls = make_certificates(Path(tmp))
        conf = Path(tmp) / "tls.json5"
        conf.write_text(json.dumps({"transport": {"link": {"tls": {
            "root_ca_certificate": str(tls / "ca.pem"),
            "listen_private_key": str(tls / "router.key"),
            "listen_certificate": str(tls / "router.pem")}}}}))
        return step_round_trip(samples, router=f"tls/localhost:{free_port()}",
                               zenoh_config=conf)


# -- the step round trip between containers -----------------------------------------------------

def container_rtt(samples: int, proto: str) -> dict[str, float]:
    """Router and central (grid) in containers, the measuring agent in a third one, all on
    the fleet's bridge network, each with its own zenoh file (user/password, access control;
    with ``tls`` also certificates)."""
    with tempfile.TemporaryDirectory(prefix="bench-rtt-") as tmp_s:
        tmp = Path(tmp_s)
        maze = tmp / "bench.maze"
        maze.write_text(BENCH_MAZE)
        run = RunConfig(maze=maze, agents=1, trials=1, out=tmp / "out", executor="grid",
                        fleet="rtt", progress=False)
        zdir = None
        if proto == "tls":
            first = write_bundle(run, ComposeSpec(), tmp / "plain")
            zdir = tmp / "secure"
            shutil.copytree(first.dir / "zenoh", zdir)
            shutil.copytree(make_certificates(tmp), zdir / "tls")
            add_tls(zdir, "/etc/dynafleet/tls")
        b = write_bundle(run, ComposeSpec(proto=proto, zenoh_dir=zdir), tmp / "bundle")
        p = Project(unique_project("bench"), b.compose_file, tmp / "logs")
        name = f"{p.name}-client"
        try:
            p.compose("up", "-d", "--no-build", "router", "central", what="compose up")
            wait_log(p, "central", "journal replayed", 120)
            mounts = ["-v", f"{ROOT / 'bench'}:/opt/bench:ro", "-v",
                      f"{b.dir / 'zenoh' / 'agent-0.json5'}:/etc/dynafleet/zenoh.json5:ro"]
            if proto == "tls":
                mounts += ["-v", f"{b.dir / 'zenoh' / 'tls'}:/etc/dynafleet/tls:ro"]
            r = docker("run", "--rm", "--name", name, "--network", p.network("fleet"), *mounts,
                       images.IMAGE, "python", "/opt/bench/step_rtt.py", "--router",
                       f"{proto}/router:7447", "--fleet", run.fleet, "--samples", str(samples),
                       "--zenoh-config", "/etc/dynafleet/zenoh.json5", what="the client",
                       timeout_s=600)
            return dict(json.loads(r.stdout.strip().splitlines()[-1]))
        finally:
            docker("rm", "-f", name, check=False, what="docker rm")
            p.save_logs()
            p.down()


# -- 16 agents ----------------------------------------------------------------------------------

def container_fleet_rate(agents: int, trials: int, seed: int) -> dict[str, float]:
    """Real steps per second of N agent containers (grid executor), from the moment every
    agent is stepping to the last exit, as :func:`bench.bench_fleet.fleet_rate` on loopback."""
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp_s:
        tmp = Path(tmp_s)
        maze = tmp / "bench.maze"
        maze.write_text(BENCH_MAZE)
        run = RunConfig(maze=maze, agents=agents, trials=trials, out=tmp / "out",
                        executor="grid", seed=seed, checkpoint_every=0, fleet="rate",
                        progress=False)
        port = free_port()
        b = write_bundle(run, ComposeSpec(router_port=port), tmp / "bundle")
        p = Project(unique_project("bench"), b.compose_file, tmp / "logs")
        monitor = None
        try:
            t_launch = time.monotonic()
            p.up()
            wait_log(p, "router", "router listening", 120)
            monitor = Monitor(run, b, port)
            monitor.open(120)
            fleet = monitor.fleet
            p.wait(lambda: len(fleet.progress) >= agents, 300, "every agent's first progress",
                   period_s=0.01)
            t0 = time.monotonic()
            before = sum(pr.total_steps for pr in list(fleet.progress.values()))

            def done() -> bool:
                st = p.states()
                return all(st[s]["Status"] == "exited" for s in b.agents.values())
            p.wait(done, 900, "every agent to finish", period_s=0.05)
            t1 = time.monotonic()
            codes = {s: p.states()[s]["ExitCode"] for s in b.agents.values()}
            if any(codes.values()):
                raise RuntimeError(f"agents failed: {codes}")
            monitor.close()
            monitor = None
            p.stop("central", timeout_s=30)
            p.cp_out("central", "/var/lib/dynafleet/.", run.out)
        finally:
            if monitor is not None:
                monitor.close()
            p.save_logs()
            p.down()
        results = [json.loads((run.out / f"agent_{k}.json").read_text()) for k in range(agents)]
        steps = sum(leg["steps"] for r in results for leg in r["legs"])
    return {"steps": steps, "wall_s": t1 - t0, "startup_s": t0 - t_launch,
            "steps_at_start": before, "steps_per_s": (steps - before) / (t1 - t0)}


# -- time to the first step ---------------------------------------------------------------------

def first_step(agents: int = 2) -> dict[str, float]:
    """``dynafleet compose-demo`` from its start to the first step, then interrupted (it takes
    its project down); also how long ``make images`` takes to find the images current."""
    t = time.monotonic()
    subprocess.run([sys.executable, "-m", "fleet.apps.containers.images"], check=True,
                   capture_output=True, cwd=ROOT, timeout=600)
    images_check = time.monotonic() - t
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as tmp:
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "fleet.apps.cli", "compose-demo", "--out",
                                 tmp, "--view-port", "0", "--agents", str(agents), "--project",
                                 unique_project("bench"), "--json"], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        got: dict[str, float] = {}
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                if not line.startswith("{"):
                    continue
                e = json.loads(line)
                if e.get("event") == "start":
                    got["up_s"] = time.monotonic() - t0
                if e.get("event") == "first_step":
                    got["first_step_s"] = time.monotonic() - t0
                    got["reported_s"] = float(e["seconds"])
                    break
        finally:
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(180)
            except subprocess.TimeoutExpired:
                proc.kill()
            got["teardown_s"] = time.monotonic() - t_stop
    if "first_step_s" not in got:
        err = proc.stderr.read() if proc.stderr else ""
        raise RuntimeError(f"compose-demo made no step: {err}")
    got["images_check_s"] = images_check
    return got


# -- report -------------------------------------------------------------------------------------

class Markdown:
    """The report's lines: each printed as it comes and kept for the results file."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, text: str) -> None:
        print(text, flush=True)
        self.lines.append(text)


def _header(out: Markdown, args: str, samples: int, agents: int, trials: int,
            seed: int) -> None:
    out("# Containers benchmark")
    out("")
    out(f"Command: `.venv/bin/python -m bench.bench_containers {args}` (samples {samples}, "
        f"{agents} agents x {trials} legs, seed {seed}).")
    out("")
    out(f"Machine: {describe()}; Docker server "
        f"{docker('version', '--format', '{{.Server.Version}}').stdout.strip()}, storage "
        f"{docker('info', '--format', '{{.Driver}}').stdout.strip()}.")
    out("")


def _images_section(out: Markdown, rebuild: bool) -> None:
    """The images' sizes, and with ``rebuild`` how long each takes from nothing."""
    out("## Images")
    out("")
    builds: dict[str, float] = {}
    if rebuild:
        rep = images.ensure(("base", "deps", "app"))
        builds = {k: v for k, v in rep.seconds.items()}
        # a code change: only the app image is built again
        app = images.ensure(("app",))
        builds["app after a code change"] = app.seconds["app"]
    rep = images.ensure()
    out("| image | size | built in |")
    out("|---|---|---|")
    for name in [n for n in ("base", "deps", "app", "sweep") if n in rep.images]:
        took = f"{builds[name]:.1f} s" if name in builds else "(current; not rebuilt)"
        out(f"| `{rep.images[name]}` | {rep.sizes_mb[name]:.0f} MB | {took} |")
    if builds:
        made = (f"{builds['wheelhouse']:.1f} s" if builds["wheelhouse"] else
                "(current: not downloaded again)")
        out(f"| wheelhouse (`pip download`) | | {made} |")
        out(f"| `{images.IMAGE}` after a code change | | "
            f"{builds['app after a code change']:.1f} s |")
        out(f"| all of them from nothing | | {builds['total']:.1f} s |")
    out("")


def _round_trip_section(out: Markdown, samples: int) -> None:
    """The step round trip on loopback and between containers, over TCP and TLS."""
    out("## Step round trip agent -> router -> central -> router -> agent")
    out("")
    out("| where | link | median | p99 | mean | samples |")
    out("|---|---|---|---|---|---|")
    rows = [("loopback, processes on this host", "tcp", lambda: step_round_trip(samples)),
            ("loopback, processes on this host", "tls", lambda: loopback_tls_rtt(samples)),
            ("containers on a bridge network", "tcp", lambda: container_rtt(samples, "tcp")),
            ("containers on a bridge network", "tls", lambda: container_rtt(samples, "tls"))]
    for where, link, fn in rows:
        r = fn()
        out(f"| {where} | {link} | {r['median_ms']:.3f} ms | {r['p99_ms']:.3f} ms | "
            f"{r['mean_ms']:.3f} ms | {r['n']} |")
    out("")


def _fleet_section(out: Markdown, agents: int, trials: int, seed: int) -> None:
    """``agents`` agents in containers against the same fleet on loopback."""
    out(f"## {agents} agents: fleet real steps per second")
    out("")
    c = container_fleet_rate(agents, trials, seed)
    h = fleet_rate(agents, trials, seed, step_link="router")  # containers: router
    h["steps_per_s"] = (h["steps"] - h["steps_at_start"]) / h["wall_s"]
    out("Counted from the moment every agent has reported progress (the start-up, shown apart, "
        "is staggered: the first agents are stepping while the last start) to the last exit; "
        "steps/s counts only the real steps made in that window.")
    out("")
    out("| where | real steps (all) | made before the window | window | steps/s | start-up |")
    out("|---|---|---|---|---|---|")
    for where, r in ((f"{agents} agent containers + central + router (bridge, user/password, "
                      f"access control)", c),
                     (f"{agents} agent processes + central + router on loopback "
                      f"(`dynafleet run`)", h)):
        out(f"| {where} | {r['steps']} | {r['steps_at_start']} | {r['wall_s']:.1f} s | "
            f"{r['steps_per_s']:.0f} | {r['startup_s']:.1f} s |")
    out("")


def _first_step_section(out: Markdown) -> None:
    out("## From `dynafleet compose-demo` to the first step")
    out("")
    f = first_step()
    out("| step | seconds |")
    out("|---|---|")
    out(f"| `make images` finding the images current | {f['images_check_s']:.1f} |")
    out(f"| compose-demo: containers created and started | {f['up_s']:.1f} |")
    out(f"| compose-demo: first real step (robot moving) | {f['first_step_s']:.1f} |")
    out(f"| Ctrl-C to everything taken down | {f['teardown_s']:.1f} |")
    out("")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a short smoke run; writes nothing")
    p.add_argument("--rebuild", action="store_true",
                   help="build the base, deps and app images again from nothing first")
    p.add_argument("--write", action="store_true", help=f"write {OUT.relative_to(ROOT)}")
    p.add_argument("--samples", type=int, default=3000)
    p.add_argument("--agents", type=int, default=16)
    p.add_argument("--trials", type=int, default=4)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    try:
        require_engine()
    except EngineError as exc:
        print(f"bench_containers: {exc}", file=sys.stderr)
        return 1
    samples = 300 if a.quick else a.samples
    agents = 2 if a.quick else a.agents
    trials = 2 if a.quick else a.trials
    out = Markdown()
    _header(out, " ".join(argv if argv is not None else sys.argv[1:]), samples, agents, trials,
            a.seed)
    _images_section(out, a.rebuild)
    _round_trip_section(out, samples)
    _fleet_section(out, agents, trials, a.seed)
    _first_step_section(out)
    if a.write and not a.quick:
        OUT.write_text("\n".join(out.lines) + "\n", encoding="utf-8")
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


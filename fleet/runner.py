"""``dynafleet run``: the whole distributed fleet on one machine (SPEC §1, §8, §9).

Starts an embedded zenoh router (a Python session in router mode on ``tcp/127.0.0.1:PORT``),
one central process and N agent processes (fresh interpreters, never forked after a session
exists), shows live progress per agent, and stops everything cleanly on Ctrl-C or when every
agent has finished. An agent that finished its trials leaves the floor (central removes it from
the occupancy), so it never blocks the others. Results: ``legs.csv`` and ``summary.json`` in the
format of :mod:`fleet.results`, beside each process's log, result JSON, checkpoint and central's
journal.

``--executor physical`` also starts the pybullet world process (:mod:`simworld.process`, robots on
the maze's starts) before central, which is then not given the maze (SPEC §7); agents get a
longer step timeout, since a real move takes seconds.

:class:`Fleet` is the process supervisor; the multi-process tests and the benchmark use it to
kill, restart and query single processes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from fleet.agent.main import learner_config
from fleet.core.learner import PRESETS, LegStats
from fleet.core.maze import MazeError, load_maze, shortest_path_length
from fleet.results import slug
from fleet.wire import messages as m
from fleet.wire.session import (
    DEFAULT_LEASE_MS,
    PARENT_ENV,
    check_endpoint,
    client_config,
    free_port,
    router_config,
    stop_on_signals,
    tcp_endpoint,
    undeclare_all,
)

REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class RunConfig:
    """One distributed run."""

    maze: Path
    agents: int
    trials: int
    out: Path
    executor: str = "grid"
    loss: float = 0.0
    """Drop probability of the cooperation channels (discovery and value)."""
    delay_s: float = 0.0
    duplicate: float = 0.0
    step_loss: float = 0.0
    """Drop probability of step requests and of their replies (exactly-once is kept)."""
    seed: int = 0
    run: int = 0
    preset: str = "default"
    planning: int | None = None
    merge: str | None = None
    share_free: bool | None = None
    zenoh_config: Path | None = None
    router: str | None = None
    """Endpoint the embedded router listens on (default: a free port on 127.0.0.1)."""
    external_router: bool = False
    """Connect to an existing router at ``router`` instead of embedding one."""
    fleet: str = "run"
    checkpoint_every: int = 200
    grace_s: float = 1.0
    max_decisions_per_leg: int = 100_000
    timeout_s: float | None = None
    progress: bool = True
    json_progress: bool = False
    """Progress as JSON lines on stdout (``--json``)."""
    view: str | None = None
    """``HOST:PORT`` of the live web view (loopback unless ``view_remote``)."""
    view_remote: bool = False
    lease_ms: int = DEFAULT_LEASE_MS
    image: str = "240x180"
    """Physical executor: the world's camera image ``WxH``."""
    camera_hz: float = 10.0
    """Physical executor: camera rate (simulated time)."""
    link: str = "ideal"
    """Physical executor: ``ideal`` or ``radio`` (seed1 §3.4)."""
    cruise: float = 16.0
    """Physical executor: the controller's cruise wheel speed, rad/s."""
    step_timeout_s: float | None = None
    """Agents' step query timeout (default: the agent's; 5 s with the physical executor)."""

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if self.executor not in ("grid", "physical"):
            raise ValueError(f"executor {self.executor!r} is not available; use grid or "
                             f"physical")
        if self.link not in ("ideal", "radio"):
            raise ValueError(f"link must be ideal or radio, got {self.link!r}")
        if not 1 <= self.agents <= m.MAX_AGENTS:
            raise ValueError(f"agents must be in 1..{m.MAX_AGENTS}, got {self.agents}")
        if self.trials < 1:
            raise ValueError(f"trials must be at least 1, got {self.trials}")
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if not 0.0 <= self.step_loss < 1.0:
            raise ValueError(f"step loss must be in [0, 1), got {self.step_loss}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.external_router and self.router is None:
            raise ValueError("an external router needs --router ENDPOINT")
        if self.router is not None:
            check_endpoint(self.router)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_ENV] = str(os.getpid())  # the children stop when the runner dies
    return env


class Fleet:
    """Supervisor of one fleet: router session, central and agent processes."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.endpoint = config.router or tcp_endpoint(free_port())
        config.out.mkdir(parents=True, exist_ok=True)
        self.session: Any = None
        self.central: subprocess.Popen[bytes] | None = None
        self.world: subprocess.Popen[bytes] | None = None
        self.agents: dict[int, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self.progress: dict[int, m.Progress] = {}
        self.rejections = m.Rejections()
        self._central_alive = threading.Event()
        self._decls: list[Any] = []
        #: Prepended to every child's command line (e.g. ``ip netns exec NS`` in fault tests).
        self.prefix: list[str] = []
        self._t0 = time.monotonic()

    # -- files ------------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        return self.config.out / name

    def result_path(self, k: int) -> Path:
        return self.path(f"agent_{k}.json")

    @property
    def label(self) -> str:
        """The configuration's label in legs.csv and summary.json (and the tables' names)."""
        return f"fleet-{self.config.preset}-loss{self.config.loss:g}"

    def checkpoint_path(self, k: int) -> Path:
        return self.path(f"agent_{k}.ckpt")

    # -- zenoh ------------------------------------------------------------------------------
    def open(self) -> None:
        import zenoh

        c = self.config
        if c.external_router:
            conf = client_config([self.endpoint], c.zenoh_config, c.lease_ms)
        else:
            conf = router_config([self.endpoint], c.zenoh_config, c.lease_ms)
        self.session = zenoh.open(conf)
        self._decls.append(self.session.declare_subscriber(m.key_progress(c.fleet),
                                                           self._on_progress))
        self._decls.append(self.session.liveliness().declare_subscriber(
            m.key_alive_central(c.fleet), self._on_central, history=True))

    def stream_camera(self, live: Any) -> None:
        """Show central's annotated camera picture (grid and tracked poses drawn on it, at most
        about 2 Hz: :mod:`central.physical.camera_feed`) in the live view."""

        def on_picture(sample: Any) -> None:  # decode and store only: no zenoh calls here
            try:
                _, _, jpeg = m.decode_view_camera(bytes(sample.payload.to_bytes()))
                live.state.set_camera(jpeg)
            except (m.Rejected, ValueError):
                self.rejections.count("camera_frame")

        self._decls.append(self.session.declare_subscriber(
            m.key_view_camera(self.config.fleet), on_picture))

    def _on_progress(self, sample: Any) -> None:
        try:
            msg = m.decode(bytes(sample.payload.to_bytes()), m.Progress, agents=self.config.agents)
            if m.agent_of_key(str(sample.key_expr)) != msg.sender:
                raise m.Rejected("sender_mismatch")
            assert isinstance(msg, m.Progress)
            self.progress[msg.sender] = msg
        except m.Rejected as exc:
            self.rejections.count(exc.reason)

    def _on_central(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self._central_alive.set()
        else:
            self._central_alive.clear()

    def wait_central(self, timeout_s: float = 30.0) -> bool:
        return self._central_alive.wait(timeout_s)

    def status(self, timeout_s: float = 2.0) -> m.Status | None:
        from fleet.wire.queries import query_status

        return query_status(self.session, self.config.fleet, timeout_s)

    # -- processes --------------------------------------------------------------------------
    def _spawn(self, args: list[str], log_name: str) -> subprocess.Popen[bytes]:
        log = open(self.path(log_name), "ab")  # noqa: SIM115 (closed in close())
        self._logs.append(log)
        return subprocess.Popen([*self.prefix, sys.executable, "-m", "fleet.cli", *args],
                                stdout=log,
                                stderr=subprocess.STDOUT, env=_env(), cwd=str(REPO_ROOT),
                                start_new_session=True)

    def world_args(self) -> list[str]:
        """The world process of the physical executor (lock-step, robots on the maze starts)."""
        c = self.config
        args = ["world", "--maze", str(c.maze), "--agents", str(c.agents), "--fleet", c.fleet,
                "--router", self.endpoint, "--image", c.image, "--camera-hz", str(c.camera_hz),
                "--seed", str(c.seed)]
        if c.zenoh_config is not None:
            args += ["--zenoh-config", str(c.zenoh_config)]
        return args

    def central_args(self) -> list[str]:
        c = self.config
        where = (["--maze", str(c.maze)] if c.executor == "grid" else
                 ["--link", c.link, "--camera-hz", str(c.camera_hz), "--cruise", str(c.cruise),
                  "--record", str(self.path("camera"))])
        args = ["central", "--executor", c.executor, *where, "--fleet", c.fleet,
                "--router", self.endpoint, "--preset", c.preset, "--agents", str(c.agents),
                "--journal", str(self.path("central.journal")), "--grace", str(c.grace_s),
                "--status-file", str(self.path("central.json"))]
        if c.zenoh_config is not None:
            args += ["--zenoh-config", str(c.zenoh_config)]
        return args

    def agent_args(self, k: int, resume: bool = False) -> list[str]:
        c = self.config
        args = ["agent", "--id", str(k), "--trials", str(c.trials), "--fleet", c.fleet,
                "--router", self.endpoint, "--preset", c.preset, "--seed", str(c.seed),
                "--run", str(c.run), "--loss", str(c.loss), "--delay", str(c.delay_s),
                "--duplicate", str(c.duplicate), "--step-loss", str(c.step_loss),
                "--checkpoint", str(self.checkpoint_path(k)),
                "--checkpoint-every", str(c.checkpoint_every),
                "--result", str(self.result_path(k)),
                "--tables", str(self.path("tables") / f"{slug(self.label)}_agent{k}.npz"),
                "--max-decisions", str(c.max_decisions_per_leg)]
        if c.planning is not None:
            args += ["--planning", str(c.planning)]
        timeout = c.step_timeout_s or (5.0 if c.executor == "physical" else None)
        if timeout is not None:
            args += ["--step-timeout", str(timeout)]
        if c.merge is not None:
            args += ["--merge", c.merge]
        if c.share_free:
            args += ["--share-free"]
        if c.zenoh_config is not None:
            args += ["--zenoh-config", str(c.zenoh_config)]
        if resume:
            args += ["--resume"]
        return args

    def start_world(self) -> None:
        self.world = self._spawn(self.world_args(), "world.log")

    def start_central(self) -> None:
        self.central = self._spawn(self.central_args(), "central.log")

    def start_agent(self, k: int, resume: bool = False) -> None:
        self.agents[k] = self._spawn(self.agent_args(k, resume), f"agent_{k}.log")

    #: What a run leaves in OUT; a new run replaces them (never other files).
    RUN_FILES = ("central.journal", "central.json", "central.log", "world.log", "legs.csv",
                 "summary.json", "agent_*.ckpt", "agent_*.json", "agent_*.log", "tables/*.npz",
                 "camera/*.png", "camera/*.gif", "camera/*.npz")

    def clear_previous(self) -> int:
        """Remove a previous run's files from OUT (its journal would otherwise be replayed by
        the new central, and its logs appended to); how many were removed."""
        n = 0
        for pattern in self.RUN_FILES:
            for p in self.config.out.glob(pattern):
                if p.is_file():
                    p.unlink()
                    n += 1
        return n

    def start(self) -> None:
        removed = self.clear_previous()
        if removed and self.config.progress:
            print(f"dynafleet run: {self.config.out} held a previous run: its {removed} files "
                  f"are replaced", flush=True)
        self.open()
        if self.config.executor == "physical":
            self.start_world()
        self.start_central()
        for k in range(self.config.agents):
            self.start_agent(k)

    def signal_central(self, sig: int) -> None:
        if self.central is not None and self.central.poll() is None:
            self.central.send_signal(sig)

    def signal_agent(self, k: int, sig: int) -> None:
        p = self.agents.get(k)
        if p is not None and p.poll() is None:
            p.send_signal(sig)

    def wait_agents(self, timeout_s: float | None = None,
                    agents: list[int] | None = None) -> dict[int, int | None]:
        """Wait until the given agents exited (or the timeout); their exit codes."""
        ids = list(self.agents) if agents is None else agents
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        last_print = -math.inf  # a first progress record at once, then one a second
        while True:
            codes = {k: self.agents[k].poll() for k in ids}
            if all(c is not None for c in codes.values()):
                if self.config.progress and self.config.json_progress:
                    print(json.dumps(self.progress_record()), flush=True)  # the final state
                return codes
            if deadline is not None and time.monotonic() > deadline:
                return codes
            if self.config.progress and time.monotonic() - last_print >= 1.0:
                last_print = time.monotonic()
                if self.config.json_progress:
                    print(json.dumps(self.progress_record()), flush=True)
                else:
                    print(self.progress_line(), flush=True)
            time.sleep(0.02)

    def progress_record(self) -> dict[str, Any]:
        """Per agent leg and steps, fleet totals, elapsed time and an estimate of what is left.

        The estimate extrapolates the legs finished so far; later legs are usually shorter
        (the fleet learns), so it errs on the long side.
        """
        c = self.config
        elapsed = time.monotonic() - self._t0
        agents = []
        legs_done = steps = 0
        for k in range(c.agents):
            p = self.progress.get(k)
            if p is None:
                agents.append({"agent": k, "state": "starting"})
                continue
            state = "done" if p.finished else "paused" if p.paused else "running"
            agents.append({"agent": k, "state": state, "leg": min(p.legs_done + 1, p.trials),
                           "trials": p.trials, "leg_steps": p.leg_steps,
                           "steps": p.total_steps})
            legs_done += min(p.legs_done, c.trials)
            steps += p.total_steps
        total_legs = c.agents * c.trials
        eta = (elapsed / legs_done * (total_legs - legs_done)) if legs_done else None
        return {"event": "progress", "elapsed_s": round(elapsed, 1), "legs_done": legs_done,
                "legs_total": total_legs, "steps": steps,
                "eta_s": None if eta is None else round(eta, 1), "agents": agents}

    def progress_line(self) -> str:
        rec = self.progress_record()
        parts = []
        for a in rec["agents"]:
            if a["state"] == "starting":
                parts.append(f"a{a['agent']}: starting")
            else:
                state = a["state"] if a["state"] != "running" else \
                    f"leg {a['leg']}/{a['trials']}"
                parts.append(f"a{a['agent']}: {state} {a['leg_steps']} st")
        eta = "" if rec["eta_s"] is None else f", ~{rec['eta_s']:.0f} s left"
        return (" | ".join(parts) + f"  [{rec['legs_done']}/{rec['legs_total']} legs, "
                f"{rec['steps']} steps, {rec['elapsed_s']:.0f} s{eta}]")

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM every child still running, then SIGKILL what did not stop in time."""
        procs = [p for p in self.agents.values() if p.poll() is None]
        for p in procs:
            p.send_signal(signal.SIGTERM)
        self._reap(procs, timeout_s)
        if self.central is not None and self.central.poll() is None:
            self.central.send_signal(signal.SIGTERM)
            # A physical central may be inside a world query when told to stop; let it finish
            # and write its status and journal rather than kill it.
            self._reap([self.central],
                       timeout_s if self.config.executor == "grid" else 3 * timeout_s)
        if self.world is not None and self.world.poll() is None:
            if self.central is not None and self.central.poll() not in (None, 0):
                # Central failed (e.g. the world stopped answering): the world's stacks go to
                # world.log before it is stopped, to say where it was.
                self.world.send_signal(signal.SIGUSR1)
            self.world.send_signal(signal.SIGTERM)
            self._reap([self.world], timeout_s)

    @staticmethod
    def _reap(procs: list[subprocess.Popen[bytes]], timeout_s: float) -> None:
        """Wait for ``procs``; one that did not stop in time first writes every thread's stack
        to its log (SIGUSR1, :func:`fleet.wire.session.stop_on_signals`), then is killed."""
        deadline = time.monotonic() + timeout_s
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                args = [str(a) for a in p.args]  # type: ignore[union-attr]
                what = args[args.index("fleet.cli") + 1] if "fleet.cli" in args else "?"
                print(f"dynafleet run: {what} (pid {p.pid}) did not stop in {timeout_s:.0f} s; "
                      f"its threads' stacks are in its log; killed", file=sys.stderr, flush=True)
                try:
                    p.send_signal(signal.SIGUSR1)
                    p.wait(1.0)
                except (subprocess.TimeoutExpired, ProcessLookupError):
                    pass
                p.kill()
                p.wait(5.0)

    def close(self) -> None:
        try:
            self.stop()
        finally:
            undeclare_all(*self._decls)
            self._decls.clear()
            if self.session is not None:
                self.session.close()
                self.session = None
            for log in self._logs:
                log.close()
            self._logs.clear()

    # -- results ----------------------------------------------------------------------------
    def read_result(self, k: int) -> dict[str, Any] | None:
        try:
            return dict(json.loads(self.result_path(k).read_text(encoding="utf-8")))
        except (FileNotFoundError, ValueError):
            return None

    def collect(self, wall_s: float) -> dict[str, Any]:
        """Write legs.csv and summary.json from the agents' result files; the summary."""
        from fleet import results

        c = self.config
        maze = load_maze(c.maze)
        rows: list[dict[str, Any]] = []
        label = self.label
        totals: dict[str, int] = {}
        finished = 0
        for k in range(c.agents):
            res = self.read_result(k)
            if res is None:
                continue
            finished += int(bool(res["finished"]))
            legs = [LegStats.from_counts(d) for d in res["legs"]]
            d = shortest_path_length(maze, maze.starts[k])
            rows += results.leg_rows(label, c.agents, c.run, k, legs, d, d)
            for name, v in res["counters"].items():
                totals[name] = totals.get(name, 0) + int(v)
        results.write_legs_csv(self.path("legs.csv"), rows)
        lc = learner_config(c.preset, c.planning, c.merge, c.share_free)
        summary = results.run_summary(rows, c.trials, lc, c.agents, label, {"loss": c.loss})
        steps = sum(int(r["steps"]) for r in rows)
        central: dict[str, Any] = {}
        try:
            central = json.loads(self.path("central.json").read_text(encoding="utf-8"))
        except (FileNotFoundError, ValueError):
            pass
        summary.update({
            "format": 1, "config": label, "maze": str(c.maze), "executor": c.executor,
            "seed": c.seed, "runs": 1, "max_decisions_per_leg": c.max_decisions_per_leg,
            "loss": c.loss, "step_loss": c.step_loss, "preset": c.preset,
            "agents_finished": finished, "wall_s": wall_s, "real_steps": steps,
            "real_steps_per_s": steps / wall_s if wall_s > 0 else None,
            "agent_counters": totals, "central_counters": central.get("counters", {}),
            "learner": lc.to_dict(),
        })
        results.write_summary(self.path("summary.json"), summary)
        if c.executor == "physical":  # seed1 Figure 3 from central's last recorded picture
            from fleet import plots

            try:
                plots.camera_overlay_from_record(self.path("camera"))
            except (OSError, ValueError) as exc:  # a figure is never worth the results
                print(f"dynafleet run: could not draw the camera overlay: {exc}",
                      file=sys.stderr, flush=True)
        return summary


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the fleet like Ctrl-C does


def main(config: RunConfig) -> int:
    """Run the fleet to the end; 0 when every agent finished its trials."""
    maze = load_maze(config.maze)
    if config.agents > len(maze.starts):
        raise MazeError(f"maze {maze.name} has {len(maze.starts)} starts, not {config.agents}")
    fleet = Fleet(config)
    t0 = time.monotonic()
    interrupted = False
    old = signal.signal(signal.SIGTERM, _interrupt)
    live = None
    try:
        fleet.start()
        if config.view is not None:
            from fleet.view.live import LiveView

            live = LiveView(fleet.session, config.fleet, config.view, maze=maze,
                            agents=config.agents, executor=config.executor,
                            allow_remote=config.view_remote).start()
            if config.executor == "physical":
                fleet.stream_camera(live)
        if config.progress and config.json_progress:
            print(json.dumps({"event": "start", "router": fleet.endpoint, "fleet": config.fleet,
                              "agents": config.agents, "out": str(config.out),
                              "view": None if live is None else live.url}), flush=True)
        elif config.progress:
            print(f"dynafleet run: router {fleet.endpoint}, fleet {config.fleet!r}, "
                  f"{config.agents} agents, out {config.out}", flush=True)
            if live is not None:
                print(f"dynafleet run: live view at {live.url}", flush=True)
        codes = fleet.wait_agents(config.timeout_s)
    except KeyboardInterrupt:
        interrupted = True
        codes = {k: p.poll() for k, p in fleet.agents.items()}
    finally:
        # A second Ctrl-C or SIGTERM while the fleet stops must not cut the cleanup short: a
        # zenoh session left open hangs the interpreter at exit (ZENOH_NOTES trap 1).
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            if live is not None:
                live.close()
        finally:
            fleet.close()
            signal.signal(signal.SIGTERM, old)
            signal.signal(signal.SIGINT, old_int)
    wall = time.monotonic() - t0
    summary = fleet.collect(wall)
    if config.progress and config.json_progress:
        print(json.dumps({"event": "done", "agents_finished": summary["agents_finished"],
                          "agents": config.agents, "real_steps": summary["real_steps"],
                          "wall_s": round(wall, 3), "out": str(config.out)}), flush=True)
    elif config.progress:
        print(f"dynafleet run: {summary['agents_finished']}/{config.agents} agents finished, "
              f"{summary['real_steps']} real steps in {wall:.1f} s; results in {config.out}",
              flush=True)
    if interrupted:
        return 130
    return 0 if all(c == 0 for c in codes.values()) else 1


def cli_main(argv: list[str]) -> int:
    from fleet.options import (
        Parser,
        UsageError,
        non_negative_int,
        positive_float,
        positive_int,
        probability,
    )

    p = Parser(prog="dynafleet run", description="The distributed fleet on this machine.")
    p.add_argument("--maze", required=True)
    p.add_argument("--agents", type=positive_int, required=True)
    p.add_argument("--trials", type=positive_int, required=True, help="legs per agent")
    p.add_argument("--executor", default="grid", choices=["grid", "physical"])
    p.add_argument("--image", default="240x180", help="physical: camera image WxH")
    p.add_argument("--camera-hz", type=positive_float, default=10.0,
                   help="physical: camera rate")
    p.add_argument("--link", default="ideal", choices=["ideal", "radio"],
                   help="physical: radio link model")
    p.add_argument("--cruise", type=positive_float, default=16.0,
                   help="physical: cruise wheel speed, rad/s (16: 0.4 m/s)")
    p.add_argument("--loss", type=probability, default=0.0,
                   help="drop probability of the cooperation channels")
    p.add_argument("--delay", type=float, default=0.0, help="cooperation delay, seconds")
    p.add_argument("--duplicate", type=probability, default=0.0)
    p.add_argument("--step-loss", type=probability, default=0.0)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--run", type=non_negative_int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--planning", type=non_negative_int, default=None)
    p.add_argument("--merge", choices=["mirrored", "literal"], default=None)
    p.add_argument("--share-free", action="store_true", default=None)
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--router", default=None,
                   help="endpoint of the embedded router (default tcp/127.0.0.1:<free port>)")
    p.add_argument("--external-router", action="store_true",
                   help="connect to a running router at --router instead of embedding one")
    p.add_argument("--fleet", default="run")
    p.add_argument("--checkpoint-every", type=non_negative_int, default=200)
    p.add_argument("--timeout", type=positive_float, default=None)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quiet", action="store_true", help="no progress")
    g.add_argument("--json", action="store_true", help="progress as JSON lines on stdout")
    p.add_argument("--view", default=None, metavar="HOST:PORT",
                   help="serve a live web view of the fleet, e.g. 127.0.0.1:8080")
    p.add_argument("--view-remote", action="store_true",
                   help="allow --view on a non-loopback address")
    p.add_argument("--localization", default="camera", choices=["camera", "odometry"],
                   help="physical: camera tracking by central, or seed2's wheel odometry")
    p.add_argument("--sensing", default="camera", choices=["camera", "sonar"],
                   help="physical: the cell ahead from the camera, or seed2's sonar")
    p.add_argument("--drift", type=float, default=0.005,
                   help="odometry: wheel-radius error (0: exact dead reckoning)")
    p.add_argument("--rehome", default="sonar", choices=["sonar", "every"],
                   help="odometry: re-home when sonar sees the drift, or every 3 trials")
    a = p.parse_args(argv)
    if not Path(a.maze).exists():
        raise MazeError(f"{a.maze}: no such maze file")
    if (a.localization, a.sensing) != ("camera", "camera"):
        return _seed2_mode(a)
    try:
        config = RunConfig(
            maze=Path(a.maze), agents=a.agents, trials=a.trials, out=Path(a.out),
            executor=a.executor, loss=a.loss, delay_s=a.delay, duplicate=a.duplicate,
            step_loss=a.step_loss, seed=a.seed, run=a.run, preset=a.preset,
            planning=a.planning, merge=a.merge, share_free=a.share_free,
            zenoh_config=Path(a.zenoh_config) if a.zenoh_config else None, router=a.router,
            external_router=a.external_router, fleet=a.fleet,
            checkpoint_every=a.checkpoint_every, timeout_s=a.timeout, progress=not a.quiet,
            json_progress=a.json, view=a.view, view_remote=a.view_remote, image=a.image,
            camera_hz=a.camera_hz, link=a.link, cruise=a.cruise)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return main(config)


def _seed2_mode(a: Any) -> int:
    """``--localization odometry --sensing sonar``: seed2's single robot (SPEC §7)."""
    from fleet.options import UsageError
    from fleet.seed2 import Seed2Config, Seed2RunConfig, drift_config, run_to_dir

    if (a.localization, a.sensing) != ("odometry", "sonar"):
        raise UsageError("seed2's mode is --localization odometry --sensing sonar together "
                         f"(got --localization {a.localization} --sensing {a.sensing})")
    if a.executor != "physical" or a.agents != 1:
        raise UsageError("--localization odometry --sensing sonar needs --executor physical "
                         "and --agents 1 (seed2's single robot)")
    if a.view is not None or a.json:
        raise UsageError("seed2's mode runs in one process: no --view, no --json")
    lc = learner_config(a.preset, 50 if a.planning is None else a.planning, a.merge,
                        a.share_free).with_(symmetric=False)  # seed2: 50 steps, no symmetry
    try:
        cfg = Seed2RunConfig(legs=a.trials, seed=a.seed, learner=lc,
                             executor=Seed2Config(odometry=drift_config(a.drift),
                                                  rehome=a.rehome))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return run_to_dir(Path(a.maze), Path(a.out), cfg, quiet=a.quiet)


def serve_router(endpoint: str, config_file: str | None = None,
                 lease_ms: int = DEFAULT_LEASE_MS) -> int:
    """A bare embedded router until SIGTERM/SIGINT (for multi-host and network-fault setups)."""
    import zenoh

    stop = stop_on_signals()
    with zenoh.open(router_config([check_endpoint(endpoint)], config_file, lease_ms)):
        print(f"router listening on {endpoint}", flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    # ``python -m fleet.runner ENDPOINT [CONFIG]``: a bare router (see deploy/README.md).
    sys.exit(serve_router(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None))

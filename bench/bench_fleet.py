"""Distributed fleet speed: the step round trip agent -> central -> agent in grid mode
(targets: median <= 0.3 ms, p99 <= 2 ms with ``--journal-sync flush``) and fleet real steps/s
for 1, 2, 4, 8 and 16 agent processes beside :func:`fleet.core.sim.run_fleet`'s rate on the
same maze in the same run (the ratio printed), for each journal sync mode asked for.

Run: ``.venv/bin/python -m bench.bench_fleet`` (writes bench/FLEET_RESULTS.md; ``--quick`` for a
short smoke run that writes nothing; ``--agents 1,4,16 --journal-sync record,flush`` for the
step path's table in BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
import uuid
from importlib.metadata import version
from math import nan
from pathlib import Path

import zenoh

from bench.machine import describe
from bench.step_rtt import measure, measure_link, summary
from central.defaults import JOURNAL_SYNCS
from fleet.agent.step_link import StepLink
from fleet.apps import runner
from fleet.apps.run_config import SPIN_US, StepLinkKind
from fleet.core.learner import PRESETS
from fleet.core.maze import parse_maze
from fleet.core.sim import run_fleet
from fleet.store.journal import Sync
from fleet.wire import messages as m
from fleet.wire.session import NetConfig, client_config

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "FLEET_RESULTS.md"

#: 16 starts along the top, a few walls, the goal bottom right.
BENCH_MAZE = """\
SSSSSSSSSSSSSSSS
................
..#....#....#...
..#....#....#...
................
.....#....#.....
.....#....#.....
...............G
"""


def step_round_trip(samples: int, router: str | None = None,
                    zenoh_config: Path | None = None,
                    journal_sync: Sync = "record", step_link: StepLinkKind = "router",
                    way: str = "query", spin_us: int = 0) -> dict[str, float]:
    """Median and p99 of StepRequest -> StepReply from a client process to a central process:
    through the run's router (``router``: its endpoint, e.g. ``tls/localhost:PORT`` with a
    ``zenoh_config`` holding the certificates), or with ``step_link="direct"`` to central's own
    listening session (DESIGN §8 "The direct step link"), there as a query or (``way="pubsub"``)
    as the agents' steps go, put and received (awaited awake for up to ``spin_us``)."""
    with tempfile.TemporaryDirectory() as tmp:
        maze_file = Path(tmp) / "bench.maze"
        maze_file.write_text(BENCH_MAZE)
        cfg = runner.RunConfig(maze=maze_file, agents=1, trials=1, out=Path(tmp) / "out",
                               progress=False, fleet=f"b{uuid.uuid4().hex[:8]}", router=router,
                               zenoh_config=zenoh_config, journal_sync=journal_sync,
                               step_link=step_link)
        fleet = runner.Fleet(cfg)
        try:
            fleet.open()
            fleet.start_central()
            if not fleet.wait_central(30):
                raise RuntimeError("central did not come up")
            to = fleet.step_endpoint if step_link == "direct" else fleet.endpoint
            assert to is not None
            if way == "pubsub":  # as an agent's link makes it: its router session beside
                times = _link_round_trips(fleet, samples, spin_us, zenoh_config)
            else:
                with zenoh.open(client_config([to], zenoh_config)) as client:
                    times = measure(client, cfg.fleet, samples)
        finally:
            fleet.close()
    return summary(times)


def _link_round_trips(fleet: runner.Fleet, samples: int, spin_us: int,
                      zenoh_config: Path | None) -> list[float]:
    assert fleet.step_endpoint is not None
    net = NetConfig(connect=(fleet.endpoint,), zenoh_config=zenoh_config)
    stop = threading.Event()
    with zenoh.open(client_config([fleet.endpoint], zenoh_config)) as main:
        link = StepLink(main, net, (fleet.step_endpoint,), stop, {}, spin_us,
                        pubsub=(m.key_step(fleet.config.fleet, 0),
                                m.key_step_request(fleet.config.fleet, 0),
                                m.key_step_reply(fleet.config.fleet, 0)))
        link.start()
        try:
            return measure_link(link, fleet.config.fleet, samples)
        finally:
            stop.set()
            link.close()


def fleet_rate(agents: int, trials: int, seed: int, journal_sync: Sync = "record",
               step_link: StepLinkKind = "direct") -> dict[str, float]:
    """Real steps per second of the distributed fleet: ``steps_per_s`` while the agents step
    (from the first agent's first answered step to the last agent's last, each agent's own
    clock: start-up and exit left out), ``wall_steps_per_s`` from the moment every agent is
    stepping to the last exit."""
    with tempfile.TemporaryDirectory() as tmp:
        maze_file = Path(tmp) / "bench.maze"
        maze_file.write_text(BENCH_MAZE)
        cfg = runner.RunConfig(maze=maze_file, agents=agents, trials=trials,
                               out=Path(tmp) / "out", seed=seed, progress=False,
                               checkpoint_every=0, fleet=f"b{uuid.uuid4().hex[:8]}",
                               journal_sync=journal_sync, step_link=step_link)
        fleet = runner.Fleet(cfg)
        try:
            t_launch = time.monotonic()
            fleet.start()
            while len(fleet.progress) < agents:
                if time.monotonic() - t_launch > 120:
                    raise RuntimeError("agents did not start")
                time.sleep(0.005)
            t0 = time.monotonic()
            before = sum(p.total_steps for p in list(fleet.progress.values()))
            codes = fleet.wait_agents(600)
            t1 = time.monotonic()
            st = fleet.status()
        finally:
            fleet.close()
        if any(c != 0 for c in codes.values()):
            raise RuntimeError(f"agents failed: {codes}")
        results = [fleet.read_result(k) for k in range(agents)]
        steps = sum(leg["steps"] for r in results if r for leg in r["legs"])
        requests = sum(r["seq"] for r in results if r)
        executed = sum(int(a["executed"]) for a in st.agents.values()) if st else -1
        syncs = int(st.counters.get("journal_syncs", 0)) if st else 0
        records = int(st.counters.get("journal_records", 0)) if st else 0
        spans = [r["stepping"] for r in results if r and len(r.get("stepping", [])) == 2]
        stepping = max(b for _, b in spans) - min(a for a, _ in spans) if spans else nan
        direct = sum(int(r["counters"].get("step_direct", 0)) for r in results if r)
    return {"steps": steps, "requests": requests, "executed": executed, "wall_s": t1 - t0,
            "startup_s": t0 - t_launch, "wall_steps_per_s": steps / (t1 - t0),
            "stepping_s": stepping, "steps_per_s": steps / stepping if stepping > 0 else nan,
            "steps_at_start": before, "direct_share": direct / requests if requests else nan,
            "records_per_sync": records / syncs if syncs else nan}


#: The ways a step round trip is sampled on each link: (label, way, spin µs).
RTT_WAYS = {"direct": [("direct pub/sub", "pubsub", 0),
                       (f"direct pub/sub, awake {SPIN_US} us", "pubsub", SPIN_US),
                       ("direct query", "query", 0)],
            "router": [("router query", "query", 0)]}


def round_trips(syncs: list[str], links: list[str], samples: int
                ) -> dict[tuple[str, str], dict[str, float]]:
    """The step round trip per journal sync mode and way of each link (:data:`RTT_WAYS`)."""
    rts: dict[tuple[str, str], dict[str, float]] = {}
    for sync in syncs:
        for link in links:
            for label, way, spin_us in RTT_WAYS[link]:
                rt = rts[sync, label] = step_round_trip(
                    samples, journal_sync=sync, step_link=link,  # type: ignore[arg-type]
                    way=way, spin_us=spin_us)
                print(f"step round trip, journal {sync}, {label}: median "
                      f"{rt['median_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms ({rt['n']} samples)",
                      flush=True)
    return rts


def sim_rate(agents: int, trials: int, seed: int) -> dict[str, float]:
    maze = parse_maze(BENCH_MAZE, name="bench")
    run_fleet(maze, 1, PRESETS["default"], 1, seed=seed)  # compile
    t0 = time.perf_counter()
    r = run_fleet(maze, agents, PRESETS["default"], trials, seed=seed)
    dt = time.perf_counter() - t0
    steps = sum(s.steps for legs in r.legs for s in legs)
    return {"steps": steps, "wall_s": dt, "steps_per_s": steps / dt}


Row = tuple[str, str, int, dict[str, float], dict[str, float]]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="a short smoke run; writes nothing")
    p.add_argument("--samples", type=int, default=5000)
    p.add_argument("--trials", type=int, default=4)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--agents", default=None, help="fleet sizes, e.g. 1,4,16 (default "
                   "1,2,4,8,16; --quick: 1,2)")
    p.add_argument("--journal-sync", default="record", help="central's journal sync modes, "
                   "e.g. record,flush (default record)")
    p.add_argument("--step-link", default="direct", help="how the steps reach central, e.g. "
                   "direct,router (default direct: dynafleet run's)")
    a = p.parse_args(argv)
    counts = ([int(n) for n in a.agents.split(",")] if a.agents else
              [1, 2] if a.quick else [1, 2, 4, 8, 16])
    syncs = a.journal_sync.split(",")
    for sync in syncs:
        if sync not in JOURNAL_SYNCS:
            p.error(f"--journal-sync {sync!r}: one of {', '.join(JOURNAL_SYNCS)}")
    links = a.step_link.split(",")
    for link in links:
        if link not in ("direct", "router"):
            p.error(f"--step-link {link!r}: direct or router")
    samples = 500 if a.quick else a.samples
    trials = 2 if a.quick else a.trials
    rts = round_trips(syncs, links, samples)
    rows: list[Row] = []
    for n in counts:
        s = sim_rate(n, trials, a.seed)
        for sync in syncs:
            for link in links:
                f = fleet_rate(n, trials, a.seed, sync, link)  # type: ignore[arg-type]
                rows.append((sync, link, n, f, s))
                print(f"{n:2d} agents, journal {sync}, {link}: fleet {f['steps_per_s']:6.0f} "
                      f"real steps/s while stepping ({f['steps']} steps in "
                      f"{f['stepping_s']:.2f} s; {f['wall_steps_per_s']:.0f}/s to the last "
                      f"exit, start-up {f['startup_s']:.1f} s); run_fleet "
                      f"{s['steps_per_s']:6.0f} steps/s: {s['steps_per_s'] / f['steps_per_s']:.1f}"
                      f"x the fleet's; records per sync {f['records_per_sync']:.1f}", flush=True)
    if a.quick:
        return 0
    OUT.write_text("\n".join(report(rts, rows, samples, trials, a.seed)), encoding="utf-8")
    print(f"wrote {OUT}")
    return 0


def report(rts: dict[tuple[str, str], dict[str, float]], rows: list[Row], samples: int,
           trials: int, seed: int) -> list[str]:
    """bench/FLEET_RESULTS.md's lines: the round trip per journal sync mode and step link
    (``rts``), and per mode, link and fleet size (``rows``: sync, link, agents, the fleet's rate,
    run_fleet's) the real steps per second."""
    lines = [
        "# Distributed fleet benchmark", "",
        "Command: `.venv/bin/python -m bench.bench_fleet` "
        f"(samples {samples}, trials {trials} legs per agent, seed {seed}, preset default, "
        "planning 100, grid executor, no loss).", "",
        f"Machine: {describe()}; eclipse-zenoh {_zenoh_version()}; load average "
        f"{os.getloadavg()[0]:.1f} at the end.", "",
        "## Step round trip agent -> central -> agent", "",
        "A client process's `StepRequest` query to the central process (grid executor, "
        "exactly-once journal on, with its sync mode) and back, msgpack encode/decode and "
        "validation included: `router` through the run's embedded router, `direct` to "
        "central's own listening session (DESIGN §8), as the agents' steps go there (pub/sub: "
        "put on the agent's request key, received on its reply key; also awaited awake, as one "
        "agent with a core to spare does) and as a query; the first 10 % of samples are dropped "
        "as warm-up.", "",
        "| journal sync | step link | samples | median | p99 | mean | target (flush) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (sync, link), rt in rts.items():
        met = rt["median_ms"] <= 0.3 and rt["p99_ms"] <= 2.0
        lines.append(f"| {sync} | {link} | {rt['n']} | {rt['median_ms']:.3f} ms | "
                     f"{rt['p99_ms']:.3f} ms | {rt['mean_ms']:.3f} ms | median <= 0.3 ms, "
                     f"p99 <= 2 ms: {'met' if met else 'missed'} |")
    lines += [
        "",
        "## Real steps per second", "",
        "Distributed: N agent processes + central + router on this machine. `steps/s` counts "
        "while the fleet steps: from the first agent's first answered step to the last agent's "
        "last (each agent's own record); `to exit` from the moment every agent is stepping to "
        "the last exit (start-up shown apart). `run_fleet`: the in-process simulator, same "
        "maze, agents, trials, seed, in the same benchmark run. Each agent also makes 100 "
        "hypothetical steps after every real step in both.", "",
        "| journal sync | step link | agents | fleet real steps | stepping | steps/s | to exit "
        "| start-up | records per sync | run_fleet steps/s | ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sync, link, n, f, s in rows:
        lines.append(f"| {sync} | {link} | {n} | {f['steps']} | {f['stepping_s']:.2f} s | "
                     f"{f['steps_per_s']:.0f} | {f['wall_steps_per_s']:.0f} | "
                     f"{f['startup_s']:.1f} s | {f['records_per_sync']:.1f} | "
                     f"{s['steps_per_s']:.0f} | {s['steps_per_s'] / f['steps_per_s']:.1f}x |")
    lines += ["", "The step counts differ because the distributed agents are asynchronous (they "
              "meet each other in other places than in lock-step rounds). Where a real step's "
              "time goes: `python -m bench.step_profile` (BENCHMARKS.md).", ""]
    return lines


def _zenoh_version() -> str:
    try:
        return version("eclipse-zenoh")
    except Exception:
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())

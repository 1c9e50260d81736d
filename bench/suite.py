"""The held-out benchmark suite: every maze kind and size, four learners, 1 to 8 robots.

Mazes of every kind :mod:`fleet.core.maze_gen` has (``random`` obstacles, ``perfect`` mazes with
loops, ``corridor``: rooms joined by one-cell corridors) and sizes from 8x8 to 40x40, narrow ones
included (one-cell corridors 6 cells wide, with 4 and with 8 starts), are drawn from seeds no
test and no tuning uses (:data:`HELD_OUT`; :data:`TUNE` is the set to tune on). Every maze is
run with the default preset, ``--preset paper``, ``--preset v1`` and ``--learner freespace``
(the classical planner, DESIGN §3.1), for 1, 2, 4 and 8 robots, on the fast in-process fleet
simulator (:func:`fleet.core.sim.run_fleet`, what ``dynafleet experiment`` runs), many seeded
runs in parallel. Traffic is what ``--traffic auto`` gives each (reservations with the default
preset and the freespace planner, none with paper and v1).

Run: ``python -m bench.suite --quick`` (a few minutes on 2 cores) or ``python -m bench.suite``
(every case, 50 runs per maze); ``--seeds tune`` for the tuning set. Results go to
``runs/suite/<quick|full>-<seeds>/`` (not committed): ``legs.csv`` (one row per leg of every
robot), ``suite.json`` (the settings, the seeds, the wall time) and ``mazes/`` (every maze as a
file). ``python -m bench.suite_report DIR`` turns them into the tables of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.core.driver import DriveLimits
from fleet.core.learner import PRESETS, LearnerConfig
from fleet.core.maze import Maze, MazeError, shortest_path_length
from fleet.core.maze_gen import (
    generate_corridor_maze,
    generate_maze,
    generate_perfect_maze,
)
from fleet.core.sim import run_fleet
from fleet.core.traffic import TrafficMode


@dataclass(frozen=True)
class SeedSet:
    """Where a suite's mazes and runs come from: maze ``i`` of a case is drawn from
    ``mazes[i]``; run ``r`` of every configuration is ``run_fleet(seed=runs, run=r)``."""

    name: str
    mazes: tuple[int, ...]
    runs: int


#: Seeds to tune on (the freespace rules of DESIGN §3 were tuned on them). Never report a number
#: measured on them as a result.
TUNE = SeedSet("tune", mazes=(4_100_011, 4_100_023, 4_100_037), runs=4_100_000)
#: The held-out seeds: no test and no tuning uses them; BENCHMARKS.md reports these only.
HELD_OUT = SeedSet("held-out", mazes=(7_300_013, 7_300_029, 7_300_041), runs=7_300_000)
SEED_SETS = {s.name: s for s in (TUNE, HELD_OUT)}


@dataclass(frozen=True)
class Case:
    """One maze family: a generator kind, a size, its parameters and how many starts."""

    name: str
    kind: str
    rows: int
    cols: int
    starts: int = 8
    density: float = 0.25
    loops: float = 0.1
    rooms: tuple[int, int] = (2, 2)
    corridor_length: int = 4

    def build(self, seed: int) -> Maze:
        """The case's maze drawn from ``seed`` (MazeError when the generator cannot)."""
        rng = np.random.default_rng(seed)
        name = f"{self.name}-s{seed}"
        if self.kind == "random":
            return generate_maze(self.rows, self.cols, self.density, self.starts, rng, name=name)
        if self.kind == "perfect":
            return generate_perfect_maze(self.rows, self.cols, self.starts, rng,
                                         loops=self.loops, name=name)
        if self.kind == "corridor":
            return generate_corridor_maze(self.rows, self.cols, self.starts, rng,
                                          rooms=self.rooms, corridor_length=self.corridor_length,
                                          loops=self.loops, name=name)
        raise MazeError(f"unknown maze kind {self.kind!r}")


CASES: tuple[Case, ...] = (
    Case("random8", "random", 8, 8, density=0.2),
    Case("random16", "random", 16, 16),
    Case("random24", "random", 24, 24),
    Case("random32", "random", 32, 32),
    Case("random40", "random", 40, 40),
    Case("perfect9", "perfect", 9, 9),
    Case("perfect15", "perfect", 15, 15),
    Case("perfect25", "perfect", 25, 25),
    Case("perfect39", "perfect", 39, 39, loops=0.05),
    Case("corridor12", "corridor", 12, 12, corridor_length=3, loops=0.0),
    Case("corridor20x30", "corridor", 20, 30, rooms=(2, 3), loops=1),
    Case("corridor40", "corridor", 40, 40, rooms=(3, 3), loops=2),
    Case("narrow6-4", "perfect", 15, 6, starts=4, loops=0.15),
    Case("narrow6-8", "perfect", 25, 6, starts=8, loops=0.15),
)
QUICK_CASES = ("random8", "random24", "perfect15", "corridor20x30", "narrow6-4", "narrow6-8")

#: The learners compared: label -> (configuration, traffic of ``--traffic auto``).
LEARNERS: dict[str, tuple[LearnerConfig, TrafficMode]] = {
    "default": (PRESETS["default"], "reservations"),
    "paper": (PRESETS["paper"], "none"),
    "v1": (PRESETS["v1"], "none"),
    "freespace": (PRESETS["default"].with_(learner="freespace"), "reservations"),
    # The default before the four freespace rules (DESIGN §3 "The freespace rules"): Manhattan
    # bounds, 100 backups a step, absolute threshold, 3 optimistic legs then unknown cells at 8
    # extra steps; measured beside the others, not run unless asked for (``--learners ...,v2``).
    "v2": (PRESETS["default"].with_(unknown_distance="manhattan", relative_theta=False,
                                    converge=False, optimistic_legs=3, unknown_cost=8.0),
           "reservations"),
    # The default with central's pushes (DESIGN §6, "Pushes"): the in-process grid executor's
    # traffic rule beside the reservations alone, also only when asked (``--learners ...,pibt``).
    "pibt": (PRESETS["default"], "pibt"),
}
#: The learners a suite runs unless told otherwise.
DEFAULT_LEARNERS = ("default", "paper", "v1", "freespace")
FLEET_SIZES = (1, 2, 4, 8)
LEGS = 10

SUITE_COLUMNS = ("case", "kind", "rows", "cols", "maze_seed", "learner", "agents", "run",
                 "agent", "leg", "direction", "steps", "decisions", "obstacle_hits",
                 "deadlocks", "robot_blocks", "escapes", "finished", "shortest")


@dataclass(frozen=True)
class SuiteSpec:
    """One suite run: which cases, seeds, learners, fleet sizes and how many runs."""

    cases: tuple[str, ...]
    seeds: str
    mazes_per_case: int
    runs: int
    learners: tuple[str, ...] = DEFAULT_LEARNERS
    agents: tuple[int, ...] = FLEET_SIZES
    legs: int = LEGS
    max_decisions_per_leg: int = 20_000


QUICK = SuiteSpec(cases=QUICK_CASES, seeds=HELD_OUT.name, mazes_per_case=1, runs=2,
                  max_decisions_per_leg=5_000)
FULL = SuiteSpec(cases=tuple(c.name for c in CASES), seeds=HELD_OUT.name, mazes_per_case=2,
                 runs=50)

#: One run: case, maze seed, learner, agents, run seed, run, legs, decisions per leg.
Task = tuple[str, int, str, int, int, int, int, int]


@functools.lru_cache(maxsize=64)
def maze_of(case: str, seed: int) -> Maze:
    return {c.name: c for c in CASES}[case].build(seed)


def run_task(task: Task) -> list[dict[str, Any]]:
    """Every leg of every robot of one seeded run, as rows of :data:`SUITE_COLUMNS`."""
    case_name, maze_seed, learner, agents, run_seed, run, legs, budget = task
    case = {c.name: c for c in CASES}[case_name]
    maze = maze_of(case_name, maze_seed)
    config, traffic = LEARNERS[learner]
    result = run_fleet(maze, agents, config, legs, seed=run_seed, run=run,
                       limits=DriveLimits(max_decisions_per_leg=budget), traffic=traffic)
    rows = []
    for k, agent_legs in enumerate(result.legs):
        d = shortest_path_length(maze, maze.starts[k])
        for s in agent_legs:
            rows.append({"case": case.name, "kind": case.kind, "rows": case.rows,
                         "cols": case.cols, "maze_seed": maze_seed, "learner": learner,
                         "agents": agents, "run": run, "agent": k, "leg": s.leg,
                         "direction": "out" if s.direction == 0 else "back", "steps": s.steps,
                         "decisions": s.decisions, "obstacle_hits": s.obstacle_hits,
                         "deadlocks": s.deadlocks, "robot_blocks": s.robot_blocks,
                         "escapes": s.escapes, "finished": int(s.finished), "shortest": d})
    return rows


def tasks_of(spec: SuiteSpec) -> list[Task]:
    seeds = SEED_SETS[spec.seeds]
    if spec.mazes_per_case > len(seeds.mazes):
        raise ValueError(f"the {seeds.name} set has {len(seeds.mazes)} maze seeds, not "
                         f"{spec.mazes_per_case}")
    known = {c.name: c for c in CASES}
    tasks: list[Task] = []
    for name in spec.cases:
        if name not in known:
            raise ValueError(f"no case {name!r}; the cases are {', '.join(known)}")
        for maze_seed in seeds.mazes[:spec.mazes_per_case]:
            maze_of(name, maze_seed)  # a maze the generator cannot draw fails here, at once
            for learner in spec.learners:
                for n in spec.agents:
                    if n > known[name].starts:
                        continue
                    tasks.extend((name, maze_seed, learner, n, seeds.runs, r, spec.legs,
                                  spec.max_decisions_per_leg) for r in range(spec.runs))
    # The longest runs first (big mazes, many robots, the papers' learner), so the workers
    # finish together.
    return sorted(tasks, key=lambda t: (-known[t[0]].rows * known[t[0]].cols * t[3],
                                        t[2] != "paper"))


def _indexed(item: tuple[int, Task]) -> tuple[int, list[dict[str, Any]], float]:
    """Task ``i``'s rows and the CPU seconds they took (a measure a loaded machine spoils less
    than the wall time)."""
    t0 = time.process_time()
    rows = run_task(item[1])
    return item[0], rows, time.process_time() - t0


def run_suite(spec: SuiteSpec, out: Path, jobs: int, progress: bool = True) -> dict[str, Any]:
    """Run ``spec`` on ``jobs`` workers; writes legs.csv, suite.json and mazes/ into ``out``."""
    tasks = tasks_of(spec)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mazes").mkdir(exist_ok=True)
    seeds = SEED_SETS[spec.seeds]
    for name in spec.cases:
        for s in seeds.mazes[:spec.mazes_per_case]:
            (out / "mazes" / f"{name}-s{s}.maze").write_text(maze_of(name, s).to_text())
    results: list[list[dict[str, Any]]] = [[] for _ in tasks]
    t0 = time.monotonic()
    step = max(1, len(tasks) // 20)
    cpu = 0.0
    with mp.get_context("spawn").Pool(jobs) if jobs > 1 else _Serial() as pool:
        for n, (i, rows, cpu_s) in enumerate(pool.imap_unordered(_indexed, enumerate(tasks),
                                                                 chunksize=1), start=1):
            results[i] = rows
            cpu += cpu_s
            if progress and n % step == 0:
                _say(n, len(tasks), t0)
    wall = time.monotonic() - t0
    rows = sorted((r for res in results for r in res),
                  key=lambda r: (r["case"], r["maze_seed"], r["learner"], r["agents"], r["run"],
                                 r["agent"], r["leg"]))
    with open(out / "legs.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=SUITE_COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    meta = {"format": 1, "spec": asdict(spec), "seed_set": asdict(seeds),
            "cases": [asdict(c) for c in CASES if c.name in spec.cases],
            "tasks": len(tasks), "jobs": jobs, "wall_s": round(wall, 1),
            "cpu_s": round(cpu, 1),
            "cpus": os.cpu_count(), "load_avg": list(os.getloadavg())}
    (out / "suite.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


class _Serial:
    """The pool's ``imap_unordered`` in this process (``--jobs 1``)."""

    def __enter__(self) -> _Serial:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn: Any, items: Any, chunksize: int = 1) -> Any:
        return map(fn, items)


def _say(done: int, total: int, t0: float) -> None:
    el = time.monotonic() - t0
    print(f"suite: {done}/{total} runs, {el:.0f} s, ~{el / done * (total - done):.0f} s left",
          file=sys.stderr, flush=True)


def _csv(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def spec_from_args(a: argparse.Namespace) -> SuiteSpec:
    spec = QUICK if a.quick else FULL
    changes: dict[str, Any] = {"seeds": a.seeds}
    if a.cases:
        changes["cases"] = _csv(a.cases)
    if a.learners:
        changes["learners"] = _csv(a.learners)
        bad = [x for x in changes["learners"] if x not in LEARNERS]
        if bad:
            raise ValueError(f"no learner {bad[0]!r}; the learners are {', '.join(LEARNERS)}")
    if a.agents:
        changes["agents"] = tuple(int(x) for x in _csv(a.agents))
    if a.runs is not None:
        changes["runs"] = a.runs
    if a.mazes_per_case is not None:
        changes["mazes_per_case"] = a.mazes_per_case
    if a.max_decisions is not None:
        changes["max_decisions_per_leg"] = a.max_decisions
    if any(v < 1 for k in ("runs", "mazes_per_case", "max_decisions_per_leg")
           for v in [changes.get(k, 1)]):
        raise ValueError("--runs, --mazes-per-case and --max-decisions must be at least 1")
    return SuiteSpec(**{**asdict(spec), **changes})


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.suite", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="6 cases, 1 maze each, 2 runs, 5000 decisions per leg (a few minutes on 2 "
                        "idle cores)")
    p.add_argument("--seeds", choices=sorted(SEED_SETS), default=HELD_OUT.name)
    p.add_argument("--cases", help="comma list of case names (default: the version's)")
    p.add_argument("--learners", help=f"comma list of {', '.join(LEARNERS)}")
    p.add_argument("--agents", help="comma list of fleet sizes (default 1,2,4,8)")
    p.add_argument("--runs", type=int, help="runs per maze and configuration")
    p.add_argument("--mazes-per-case", type=int)
    p.add_argument("--max-decisions", type=int, help="decisions per leg before it is unfinished")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", type=Path, help="results directory (default runs/suite/VERSION-SEEDS)")
    p.add_argument("--report", action="store_true", help="print the markdown report after")
    a = p.parse_args(argv)
    try:
        spec = spec_from_args(a)
        out = a.out or Path("runs/suite") / f"{'quick' if a.quick else 'full'}-{spec.seeds}"
        tasks_of(spec)
    except (ValueError, MazeError) as exc:
        print(f"bench.suite: {exc}", file=sys.stderr)
        return 2
    meta = run_suite(spec, out, max(1, a.jobs))
    print(f"bench.suite: {meta['tasks']} runs in {meta['wall_s']} s on {meta['jobs']} worker(s) "
          f"({meta['cpu_s']} CPU s); results in {out}")
    if a.report:
        from bench import suite_report  # lazy: the report only when asked for
        print(suite_report.render(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Real steps per leg of each learner option against the default (DESIGN §3-§5, README "Fewer
real steps"): 100 runs per row, mean and 95 % interval, unfinished legs counted with the steps
they took; the first leg against the number of free cells from 10x10 to 40x40; and fleets of 1,
2 and 4 agents (first leg, converged legs' steps, decisions, rounds standing and deadlocks;
the default, and with the v1 escape rule).

Run: ``.venv/bin/python -m bench.options_table`` (prints Markdown; ``--runs``, ``--trials``,
``--jobs``, ``--tables options,scaling,fleet`` to choose). Every run is the in-process simulator
(:func:`fleet.core.sim.run_fleet`), seeded: the same command prints the same figures.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bench.machine import describe
from fleet.core.learner import PRESETS, LearnerConfig
from fleet.core.maze import Maze, load_maze, shortest_path_length
from fleet.core.maze_gen import generate_maze
from fleet.core.sim import run_fleet
from fleet.core.traffic import resolve_traffic

ROOT = Path(__file__).resolve().parents[1]

#: The default and the default with one option set back (the rows of the options tables).
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "--planner uniform": {"planner": "uniform"},
    "--exploration none": {"exploration": "none"},
    "--execution boltzmann": {"execution": "boltzmann"},
    "--directions separate": {"directions": "separate"},
    "v2: the default before the freespace rules": {
        "unknown_distance": "manhattan", "relative_theta": False, "converge": False,
        "optimistic_legs": 3, "unknown_cost": 8.0},
    "--preset v1 (the default before v2)": {"preset": "v1"},
}


def config_of(changes: dict[str, Any]) -> LearnerConfig:
    changes = dict(changes)
    return PRESETS[changes.pop("preset", "default")].with_(**changes)


def one_run(job: tuple[Maze, int, dict[str, Any], int, int, str]) -> list[list[dict[str, Any]]]:
    maze, agents, changes, trials, run, traffic = job
    mode = resolve_traffic(traffic, changes.get("preset", "default"))
    fr = run_fleet(maze, agents, config_of(changes), trials, seed=2, run=run, traffic=mode)
    return [[s.counts() for s in legs] for legs in fr.legs]


def runs(pool: ProcessPoolExecutor, maze: Maze, agents: int, changes: dict[str, Any],
         trials: int, n: int, traffic: str = "auto") -> list[list[list[dict[str, Any]]]]:
    jobs = [(maze, agents, changes, trials, r, traffic) for r in range(n)]
    return list(pool.map(one_run, jobs, chunksize=max(1, n // 8)))


def mean_ci(values: Sequence[float]) -> str:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return "-"
    half = 1.96 * a.std(ddof=1) / math.sqrt(a.size) if a.size > 1 else 0.0
    return f"{a.mean():,.0f} ± {half:,.0f}"


def leg_column(results: list[list[list[dict[str, Any]]]], leg: int, key: str = "steps",
               agent: int | None = None) -> list[float]:
    out = []
    for run in results:
        for k, legs in enumerate(run):
            if (agent is None or k == agent) and leg < len(legs):
                out.append(float(legs[leg][key]))
    return out


def unfinished(results: list[list[list[dict[str, Any]]]]) -> int:
    return sum(not leg["finished"] for run in results for legs in run for leg in legs)


def options_tables(pool: ProcessPoolExecutor, mazes: list[str], n: int, trials: int) -> None:
    for name in mazes:
        maze = load_maze(ROOT / name)
        best = shortest_path_length(maze, maze.starts[0])
        free = int((~maze.obstacles).sum())
        print(f"\n#### `{name}`, 1 agent ({free} free cells, shortest path {best}; "
              f"{n} runs, {trials} legs)\n")
        cols = " | ".join(f"leg {k + 1}" for k in range(trials))
        print(f"| option | {cols} | unfinished |")
        print("|---|" + "---|" * trials + "---|")
        for label, changes in VARIANTS.items():
            res = runs(pool, maze, 1, changes, trials, n)
            cells = " | ".join(mean_ci(leg_column(res, k)) for k in range(trials))
            print(f"| {label} | {cells} | {unfinished(res)} |", flush=True)


def scaling_table(pool: ProcessPoolExecutor, n: int) -> None:
    print(f"\n#### First leg against free cells (default, 1 agent, {n} runs; random mazes of "
          "density 0.3 made by `generate_maze` with seed 7)\n")
    print("| maze | free cells | shortest | first leg | first leg / free cells | second leg |")
    print("|---|---|---|---|---|---|")
    for side in (10, 15, 20, 30, 40):
        maze = generate_maze(side, side, 0.3, 1, np.random.default_rng(7),
                             name=f"random{side}x{side}")
        free = int((~maze.obstacles).sum())
        best = shortest_path_length(maze, maze.starts[0])
        res = runs(pool, maze, 1, {}, 2, n)
        first = leg_column(res, 0)
        print(f"| {side}x{side} | {free} | {best} | {mean_ci(first)} | "
              f"{np.mean(first) / free:.2f} | {mean_ci(leg_column(res, 1))} |", flush=True)


#: Fleet rows besides the default (2 and 4 agents, ``--traffic auto``): the escape rule of v1.
FLEET_VARIANTS: dict[str, dict[str, Any]] = {
    "--escape retreat": {"escape": "retreat"},
}


def fleet_table(pool: ProcessPoolExecutor, mazes: list[str], n: int, trials: int,
                traffics: Sequence[str]) -> None:
    for name in mazes:
        maze = load_maze(ROOT / name)
        print(f"\n#### `{name}`: fleets ({n} runs, {trials} legs; converged: legs "
              f"{trials - 3}-{trials}, per agent and leg)\n")
        print("| agents | traffic | first leg | first leg / 1 agent's | converged steps | "
              "steps / shortest | decisions / shortest | rounds standing | "
              "deadlocks per converged leg | unfinished |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        one_first = None
        rows: list[tuple[str, int, str, dict[str, Any]]] = [
            (traffic, agents, "", {}) for traffic in traffics for agents in (1, 2, 4)]
        rows += [("auto", agents, label, changes) for label, changes in FLEET_VARIANTS.items()
                 for agents in (2, 4)]
        for traffic, agents, label, changes in rows:
            if agents > len(maze.starts):
                continue
            res = runs(pool, maze, agents, changes, trials, n, traffic)
            first = leg_column(res, 0)
            if agents == 1 and one_first is None:
                one_first = float(np.mean(first))
            late = range(trials - 4, trials)
            steps = [v for k in late for v in leg_column(res, k)]
            dec = [v for k in late for v in leg_column(res, k, "decisions")]
            dead = [v for k in late for v in leg_column(res, k, "deadlocks")]
            ratio = f"{np.mean(first) / one_first:.2f}" if one_first else "-"
            # Each agent's own shortest path (their starts differ), over the same legs.
            best = [shortest_path_length(maze, maze.starts[k]) for run in res
                    for k, legs in enumerate(run) for leg in late if leg < len(legs)]
            # Rounds a robot decided but did not move (waits, refusals, blocks, bumps).
            standing = np.mean(dec) - np.mean(steps)
            print(f"| {agents} | {traffic}{' ' + label if label else ''} | "
                  f"{mean_ci(first)} | {ratio} | "
                  f"{np.mean(steps):.1f} | {np.mean(steps) / np.mean(best):.2f} | "
                  f"{np.mean(dec) / np.mean(best):.2f} | {standing:.1f} | "
                  f"{np.mean(dead):.2f} | {unfinished(res)} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.options_table", description=__doc__)
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--tables", default="options,scaling,fleet")
    p.add_argument("--mazes", default="mazes/two_robot.maze,mazes/random20x20.maze,"
                                      "mazes/random40x40.maze")
    p.add_argument("--fleet-mazes", default="mazes/random20x20.maze")
    p.add_argument("--traffic", default="auto",
                   help="comma-separated traffic modes for the fleet table")
    a = p.parse_args(argv)
    tables = set(a.tables.split(","))
    t0 = time.perf_counter()
    print(f"Machine: {describe()}")
    with ProcessPoolExecutor(a.jobs) as pool:
        if "options" in tables:
            options_tables(pool, a.mazes.split(","), a.runs, a.trials)
        if "scaling" in tables:
            scaling_table(pool, a.runs)
        if "fleet" in tables:
            fleet_table(pool, a.fleet_mazes.split(","), a.runs, a.trials,
                        a.traffic.split(","))
    print(f"\n({time.perf_counter() - t0:.0f} s; `python -m bench.options_table "
          f"--runs {a.runs} --trials {a.trials} --tables {a.tables}`)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

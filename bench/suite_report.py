"""The held-out suite's results (``bench/suite.py``'s ``legs.csv``) as markdown tables.

Run: ``python -m bench.suite_report runs/suite/quick-held-out`` (``--write FILE`` to keep it).

What it reports, per learner and fleet size (legs numbered from 1; a leg that ran out of its
decision budget is *unfinished*: it counts in the unfinished column and in *stuck*, never in a
mean):

- per leg, the mean steps over the freespace planner's on the same maze and fleet size (the
  ratio of the means per maze, then the mean over mazes), and the mean of steps / shortest path;
- *stuck*: the share of robots (run x robot) whose every leg after leg 6 (legs 7-10) is longer
  than the shortest path, or unfinished;
- *first leg vs 1 robot*: the first leg's steps / shortest with N robots over the same with one
  robot (per maze, then the mean over mazes);
- the converged legs 7-10: steps / shortest, decisions / shortest, deadlocks per leg;

and the targets next to them (:data:`TARGETS`).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from statistics import fmean
from typing import Any

#: The targets: name -> (what, bound, applies to one robot only).
TARGETS = {
    "leg_vs_freespace": ("every leg's mean / freespace, 1 robot", 1.05, True),
    "late_vs_shortest": ("legs 6-10 / shortest, 1 robot", 1.03, True),
    "stuck": ("stuck after leg 6", 0.01, False),
    "first_vs_one": ("first leg / one robot's", 1.0, False),
    "conv_steps": ("legs 7-10 steps / shortest", 1.15, False),
    "conv_decisions": ("legs 7-10 decisions / shortest", 1.5, False),
    "conv_deadlocks": ("legs 7-10 deadlocks per leg", 0.5, False),
}
LEARNER_ORDER = ("default", "pibt", "freespace", "paper", "v1", "v2")
CONVERGED = range(6, 10)  # legs 7-10 (0-based)
LATE = range(5, 10)  # legs 6-10


def read_rows(path: Path) -> list[dict[str, Any]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in ("rows", "cols", "maze_seed", "agents", "run", "agent", "leg", "steps",
                  "decisions", "obstacle_hits", "deadlocks", "robot_blocks", "escapes",
                  "finished", "shortest"):
            r[k] = int(r[k])
    return rows


def _mean(xs: Iterable[float]) -> float | None:
    xs = list(xs)
    return fmean(xs) if xs else None


class Tables:
    """The suite's numbers, grouped: everything :func:`render` prints."""

    def __init__(self, rows: Sequence[dict[str, Any]]) -> None:
        self.rows = rows
        self.legs = 1 + max((r["leg"] for r in rows), default=-1)
        self.keys = sorted({(r["learner"], r["agents"]) for r in rows},
                           key=lambda k: (_order(k[0]), k[1]))
        self.cases = sorted({r["case"] for r in rows})
        # (learner, agents, maze, leg) -> finished rows; maze = (case, maze_seed)
        self.by: dict[tuple[str, int, tuple[str, int], int], list[dict[str, Any]]] = (
            defaultdict(list))
        self.unfinished: dict[tuple[str, int, int], int] = defaultdict(int)
        for r in rows:
            if r["finished"]:
                self.by[r["learner"], r["agents"], (r["case"], r["maze_seed"]), r["leg"]].append(r)
            else:
                self.unfinished[r["learner"], r["agents"], r["leg"]] += 1
        self.mazes = sorted({(r["case"], r["maze_seed"]) for r in rows})

    def _mazes_mean(self, learner: str, agents: int, leg: int, metric: Any,
                    mazes: Iterable[tuple[str, int]] | None = None) -> float | None:
        vals = []
        for mz in self.mazes if mazes is None else mazes:
            v = metric(learner, agents, mz, leg)
            if v is not None:
                vals.append(v)
        return _mean(vals)

    def steps(self, learner: str, agents: int, mz: tuple[str, int], leg: int) -> float | None:
        return _mean(r["steps"] for r in self.by.get((learner, agents, mz, leg), []))

    def vs_freespace(self, learner: str, agents: int, leg: int,
                     mazes: Iterable[tuple[str, int]] | None = None) -> float | None:
        def ratio(lr: str, n: int, mz: tuple[str, int], lg: int) -> float | None:
            a, b = self.steps(lr, n, mz, lg), self.steps("freespace", n, mz, lg)
            return None if a is None or not b else a / b
        return self._mazes_mean(learner, agents, leg, ratio, mazes)

    def per_shortest(self, learner: str, agents: int, legs: Iterable[int], field: str = "steps",
                     mazes: Iterable[tuple[str, int]] | None = None) -> float | None:
        ms = self.mazes if mazes is None else list(mazes)
        return _mean(r[field] / r["shortest"] for lg in legs for mz in ms
                     for r in self.by.get((learner, agents, mz, lg), []))

    def deadlocks(self, learner: str, agents: int, legs: Iterable[int]) -> float | None:
        return _mean(r["deadlocks"] for lg in legs for mz in self.mazes
                     for r in self.by.get((learner, agents, mz, lg), []))

    def stuck(self, learner: str, agents: int) -> float | None:
        """Share of robots whose legs 7-10 are all longer than the shortest path (or one of
        them unfinished); None without legs 7-10."""
        series: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
        for r in self.rows:
            if r["learner"] == learner and r["agents"] == agents:
                series[r["case"], r["maze_seed"], r["run"], r["agent"]].append(r)
        if self.legs < CONVERGED.stop:
            return None
        n_stuck = 0
        for legs in series.values():
            late = [r for r in legs if r["leg"] in CONVERGED]
            if len(late) < len(CONVERGED) or any(not r["finished"] for r in late):
                n_stuck += 1
            elif all(r["steps"] > r["shortest"] for r in late):
                n_stuck += 1
        return n_stuck / len(series) if series else None

    def first_vs_one(self, learner: str, agents: int) -> float | None:
        vals = []
        for mz in self.mazes:
            a = self.per_shortest(learner, agents, [0], mazes=[mz])
            b = self.per_shortest(learner, 1, [0], mazes=[mz])
            if a is not None and b:
                vals.append(a / b)
        return _mean(vals)

    def n_unfinished(self, learner: str, agents: int) -> int:
        return sum(v for (lr, n, _), v in self.unfinished.items() if lr == learner and n == agents)

    def measures(self, learner: str, agents: int) -> dict[str, float | None]:
        legs_fs = [self.vs_freespace(learner, agents, lg) for lg in range(self.legs)]
        known = [v for v in legs_fs if v is not None]
        late = [self.per_shortest(learner, agents, [lg]) for lg in LATE]
        late_known = [v for v in late if v is not None]
        return {
            "leg_vs_freespace": max(known) if known else None,
            "late_vs_shortest": max(late_known) if late_known else None,
            "stuck": self.stuck(learner, agents),
            "first_vs_one": None if agents == 1 else self.first_vs_one(learner, agents),
            "conv_steps": self.per_shortest(learner, agents, CONVERGED),
            "conv_decisions": self.per_shortest(learner, agents, CONVERGED, "decisions"),
            "conv_deadlocks": self.deadlocks(learner, agents, CONVERGED),
        }


def _order(learner: str) -> int:
    return LEARNER_ORDER.index(learner) if learner in LEARNER_ORDER else len(LEARNER_ORDER)


def _f(v: float | None, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.1f} %" if pct else f"{v:.2f}"


def _per_leg_table(t: Tables, title: str, value: Any) -> list[str]:
    head = ["learner", "robots", *[f"leg {i + 1}" for i in range(t.legs)], "unfinished legs"]
    out = [f"**{title}**", "", "| " + " | ".join(head) + " |",
           "|" + "|".join("---" for _ in head) + "|"]
    for lr, n in t.keys:
        cells = [_f(value(lr, n, lg)) for lg in range(t.legs)]
        out.append(f"| {lr} | {n} | " + " | ".join(cells) + f" | {t.n_unfinished(lr, n)} |")
    return [*out, ""]


def _targets_table(t: Tables) -> list[str]:
    names = list(TARGETS)
    head = ["learner", "robots", *[f"{TARGETS[k][0]} (target {'<=' if k != 'stuck' else '<='} "
                                   f"{_f(TARGETS[k][1], k == 'stuck')})" for k in names]]
    out = ["**Targets** (a bold value misses its target; 1-robot targets only on 1 robot)", "",
           "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for lr, n in t.keys:
        m = t.measures(lr, n)
        cells = []
        for k in names:
            v, (_, bound, one_only) = m[k], TARGETS[k]
            s = _f(v, k == "stuck")
            if v is not None and not (one_only and n != 1) and v > bound + 1e-12:
                s = f"**{s}**"
            cells.append("" if one_only and n != 1 else s)
        out.append(f"| {lr} | {n} | " + " | ".join(cells) + " |")
    return [*out, ""]


def _by_case_table(t: Tables) -> list[str]:
    learners = [lr for lr in LEARNER_ORDER if any(k == (lr, 1) for k in t.keys)]
    head = ["case", *[f"{lr}: leg 1 / freespace" for lr in learners if lr != "freespace"],
            *[f"{lr}: legs 7-10 / shortest" for lr in learners]]
    out = ["**One robot, by maze family**", "", "| " + " | ".join(head) + " |",
           "|" + "|".join("---" for _ in head) + "|"]
    for case in t.cases:
        mz = [m for m in t.mazes if m[0] == case]
        cells = [_f(t.vs_freespace(lr, 1, 0, mz)) for lr in learners if lr != "freespace"]
        cells += [_f(t.per_shortest(lr, 1, CONVERGED, mazes=mz)) for lr in learners]
        out.append(f"| {case} | " + " | ".join(cells) + " |")
    return [*out, ""]


def short_table(t: Tables) -> list[str]:
    """The README's table: per learner and fleet size the headline numbers."""
    head = ["learner", "robots", "leg 1 / freespace", "worst leg / freespace",
            "leg 1 / 1 robot's", "legs 7-10 / shortest", "decisions / shortest",
            "deadlocks per leg", "stuck", "unfinished legs"]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for lr, n in t.keys:
        m = t.measures(lr, n)
        out.append(f"| {lr} | {n} | {_f(t.vs_freespace(lr, n, 0))} | "
                   f"{_f(m['leg_vs_freespace'])} | {_f(m['first_vs_one'])} | "
                   f"{_f(m['conv_steps'])} | "
                   f"{_f(m['conv_decisions'])} | {_f(m['conv_deadlocks'])} | "
                   f"{_f(m['stuck'], True)} | {t.n_unfinished(lr, n)} |")
    out.append("| **target** | | | <= 1.05 (1 robot) | <= 1.00 | <= 1.15 (legs 6-10: <= 1.03 "
               "with 1 robot) | <= 1.5 | <= 0.5 | <= 1 % | |")
    return out


def render(results: Path, short: bool = False) -> str:
    """The markdown report of the suite results in directory ``results``."""
    rows = read_rows(results / "legs.csv")
    meta_path = results / "suite.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    t = Tables(rows)
    if short:
        return "\n".join(short_table(t))
    spec = meta.get("spec", {})
    lines = [f"Suite `{results.name}`: {len(t.mazes)} mazes ({', '.join(t.cases)}), seeds "
             f"`{spec.get('seeds', '?')}`, {spec.get('runs', '?')} runs per maze and "
             f"configuration, {t.legs} legs, at most {spec.get('max_decisions_per_leg', '?')} "
             f"decisions per leg; {meta.get('tasks', '?')} runs in {meta.get('wall_s', '?')} s "
             f"on {meta.get('jobs', '?')} worker(s), {meta.get('cpu_s', '?')} CPU s (load average "
             f"at the end "
             f"{', '.join(f'{x:.1f}' for x in meta.get('load_avg', []))}).", ""]
    lines += _targets_table(t)
    lines += _per_leg_table(t, "Mean steps per leg / the freespace planner's", t.vs_freespace)
    lines += _per_leg_table(t, "Mean steps per leg / shortest path",
                            lambda lr, n, lg: t.per_shortest(lr, n, [lg]))
    lines += _by_case_table(t)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.suite_report",
                                description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, help="a results directory of python -m bench.suite")
    p.add_argument("--write", type=Path, help="write the markdown here too")
    p.add_argument("--short", action="store_true", help="only the README's table")
    a = p.parse_args(argv)
    if not (a.results / "legs.csv").is_file():
        print(f"bench.suite_report: no legs.csv in {a.results}", file=sys.stderr)
        return 2
    text = render(a.results, a.short)
    print(text)
    if a.write:
        a.write.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

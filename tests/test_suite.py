"""The held-out benchmark suite (``bench/suite.py``) and its report (``bench/suite_report.py``):
its seeds are used by no test, it covers every maze kind, a small suite runs and reproduces, and
the report's ratios, stuck share and targets are the numbers of hand-made legs."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from bench import suite, suite_report
from fleet.core.maze_gen import MAZE_KINDS

ROOT = Path(__file__).resolve().parents[1]


def test_the_held_out_seeds_are_used_by_no_test_and_no_tuning() -> None:
    held = {*suite.HELD_OUT.mazes, suite.HELD_OUT.runs}
    tune = {*suite.TUNE.mazes, suite.TUNE.runs}
    assert not held & tune
    numbers = set()
    for p in (ROOT / "tests").rglob("*.py"):
        if p.name == "test_suite.py":
            continue
        text = p.read_text(encoding="utf-8").replace("_", "")
        numbers |= {int(x) for x in re.findall(r"\d{6,}", text)}
    assert not numbers & (held | tune)


def test_the_cases_cover_every_kind_size_and_the_narrow_mazes() -> None:
    assert {c.kind for c in suite.CASES} == set(MAZE_KINDS)
    sides = [s for c in suite.CASES for s in (c.rows, c.cols)]
    assert min(c.rows for c in suite.CASES) == 8 and max(sides) == 40
    narrow = [c for c in suite.CASES if c.cols == 6]
    assert sorted(c.starts for c in narrow) == [4, 8]
    for c in suite.CASES:
        maze = c.build(suite.HELD_OUT.mazes[0])
        assert len(maze.starts) == c.starts
        if c.name.startswith("narrow"):  # one-cell corridors: no free 2x2 block
            free = ~maze.obstacles
            assert not (free[1:, 1:] & free[:-1, 1:] & free[1:, :-1] & free[:-1, :-1]).any()
    assert set(suite.QUICK.cases) <= {c.name for c in suite.CASES}
    assert suite.FULL.runs >= 50 and set(suite.FULL.learners) == {"default", "paper", "v1",
                                                                  "freespace"}
    assert set(suite.DEFAULT_LEARNERS) < set(suite.LEARNERS)  # "v2" only when asked


def small_spec(**kw: Any) -> suite.SuiteSpec:
    base = {"cases": ("random8", "narrow6-4"), "seeds": "held-out", "mazes_per_case": 1,
            "runs": 2, "learners": ("default", "freespace"), "agents": (1, 2),
            "max_decisions_per_leg": 5000}
    return suite.SuiteSpec(**{**base, **kw})


def test_a_small_suite_runs_reproduces_and_reports(tmp_path: Path) -> None:
    spec = small_spec()
    meta = suite.run_suite(spec, tmp_path / "a", jobs=1, progress=False)
    assert meta["tasks"] == 2 * 2 * 2 * 2
    rows = suite_report.read_rows(tmp_path / "a" / "legs.csv")
    assert len(rows) == 2 * 2 * 2 * (1 + 2) * suite.LEGS  # mazes x learners x runs x robots x legs
    assert {r["learner"] for r in rows} == {"default", "freespace"}
    assert (tmp_path / "a" / "mazes" / f"random8-s{suite.HELD_OUT.mazes[0]}.maze").is_file()
    suite.run_suite(spec, tmp_path / "b", jobs=1, progress=False)
    assert ((tmp_path / "a" / "legs.csv").read_bytes()
            == (tmp_path / "b" / "legs.csv").read_bytes())
    text = suite_report.render(tmp_path / "a")
    assert "| freespace | 1 | 1.00 | 1.00 |" in text
    assert "Targets" in text and "legs 7-10 decisions / shortest" in text


def test_a_bad_option_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert suite.main(["--quick", "--cases", "nosuch"]) == 2
    assert "no case 'nosuch'" in capsys.readouterr().err
    assert suite.main(["--learners", "astar"]) == 2
    assert suite_report.main([str(ROOT / "nowhere")]) == 2


def leg(learner: str, agents: int, run: int, agent: int, leg_: int, steps: int,
        shortest: int = 10, finished: int = 1, deadlocks: int = 0) -> dict[str, Any]:
    return {"case": "c", "kind": "random", "rows": 8, "cols": 8, "maze_seed": 1,
            "learner": learner, "agents": agents, "run": run, "agent": agent, "leg": leg_,
            "direction": "out" if leg_ % 2 == 0 else "back", "steps": steps,
            "decisions": steps + 1, "obstacle_hits": 0, "deadlocks": deadlocks,
            "robot_blocks": 0, "escapes": 0, "finished": finished, "shortest": shortest}


def test_the_report_numbers_are_those_of_the_legs() -> None:
    rows = []
    for lg in range(10):
        rows.append(leg("freespace", 1, 0, 0, lg, 20 if lg == 0 else 10))
        # default: leg 1 24 (1.2x freespace), then 11 steps on every later leg of run 0
        # (stuck on a longer path), the shortest on run 1
        rows.append(leg("default", 1, 0, 0, lg, 24 if lg == 0 else 11))
        rows.append(leg("default", 1, 1, 0, lg, 24 if lg == 0 else 10))
        for k in (0, 1):  # two robots: a first leg of 12, one deadlock per leg
            rows.append(leg("default", 2, 0, k, lg, 12 if lg == 0 else 10, deadlocks=1))
    t = suite_report.Tables(rows)
    assert t.vs_freespace("default", 1, 0) == pytest.approx(1.2)
    assert t.vs_freespace("default", 1, 5) == pytest.approx(1.05)
    assert t.stuck("default", 1) == pytest.approx(0.5)
    assert t.stuck("freespace", 1) == 0.0
    assert t.first_vs_one("default", 2) == pytest.approx(1.2 / 2.4)
    m = t.measures("default", 1)
    assert m["leg_vs_freespace"] == pytest.approx(1.2)
    assert m["late_vs_shortest"] == pytest.approx(1.05)
    assert m["conv_decisions"] == pytest.approx(1.15)
    assert t.measures("default", 2)["conv_deadlocks"] == 1.0
    rows.append(leg("default", 2, 1, 0, 7, 500, finished=0))
    t = suite_report.Tables(rows)
    assert t.n_unfinished("default", 2) == 1
    assert t.stuck("default", 2) == pytest.approx(1 / 3)  # the unfinished robot

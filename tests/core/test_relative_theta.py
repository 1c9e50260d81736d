"""The relative sweep threshold when no value source is left (DESIGN §3, the freespace rules):
exact tests of the pure core.

A robot whose teammate's goal message was lost, but whose model holds the goal cell FREE from
the teammate's policy values (``share_free``), knows every cell and no goal: nothing is worth
anything, so every value falls by the factor gamma a round toward 0. Relative to the value that
is a change of ``1 - gamma`` for ever; without a floor the sweep ran until the values reached
the subnormal ``5 * 2 ** -1074`` that ``0.9 * E`` rounds back to, all equal, and the greedy
robot, choosing by its frozen policy among equal values, walked a cycle beside the goal.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fleet.core import kernels
from fleet.core.driver import DriveLimits
from fleet.core.dyna_ac import MIN_RELATIVE_FLOOR, DynaAgent, relative_floor
from fleet.core.grid import CellState, Outcome, neighbour_table
from fleet.core.learner import PRESETS
from fleet.core.maze import load_maze
from fleet.core.sim import run_fleet

REPO = Path(__file__).resolve().parents[2]
FREE = int(CellState.FREE)
#: The four options of DESIGN §3's freespace rules.
FREESPACE = {"unknown_distance": "freespace", "relative_theta": True, "converge": True,
             "optimistic_legs": 1_000_000, "unknown_cost": 0.0}


def no_source_corridor(n: int = 8) -> tuple[np.ndarray, ...]:
    """A corridor known FREE, no target, nothing assumed of the unknown, and values left over
    from what was there before (``gamma ** d`` toward the far end), every cell queued."""
    nbr = neighbour_table(1, n)
    model = np.full(n, FREE, dtype=np.int8)
    E = 0.9 ** np.arange(n, 0, -1, dtype=float)
    return nbr, model, E, np.zeros((n, 4)), np.ones(n)


def sweep(E: np.ndarray, nbr: np.ndarray, model: np.ndarray, w: np.ndarray, prio: np.ndarray,
          floor: float) -> int:
    return int(kernels.sweep_ac(E, w, model, nbr, np.full(E.shape[0], np.nan), -1, prio, 4.0,
                                0.9, kernels.ACTOR_BOUNDED, 3.0, 10 ** 8, 1e-6, True, floor))


def test_without_a_floor_the_values_underflow_to_one_subnormal() -> None:
    nbr, model, E, w, prio = no_source_corridor()
    n = sweep(E, nbr, model, w, prio, 0.0)
    assert n > 30_000  # about 7000 rounds of the factor gamma over 8 cells
    assert set(E.tolist()) == {5 * 2.0 ** -1074} and 0.9 * E[0] == E[0]


def test_with_the_floor_the_values_stop_in_normal_numbers_not_all_equal() -> None:
    nbr, model, E, w, prio = no_source_corridor()
    floor = 1e-8
    n = sweep(E, nbr, model, w, prio, floor)
    assert n < 2_000 and not prio.any()
    assert sys.float_info.min < E.min() and E.max() < floor
    assert len(set(E.tolist())) > 1 and np.all(0.9 * E < E)  # a real step can still lower them


def test_the_floor_is_below_every_value_worth_a_decision() -> None:
    c = PRESETS["default"].with_(**FREESPACE)
    assert relative_floor(c, 80) == pytest.approx(0.5 * 0.9 ** (2 * 80), rel=1e-12)
    assert relative_floor(c.with_(unknown_cost=8.0), 80) < relative_floor(c, 80)
    assert relative_floor(c.with_(unknown_cost=float("inf")), 80) == relative_floor(c, 80)
    assert relative_floor(c, 10 ** 6) == MIN_RELATIVE_FLOOR
    agent = DynaAgent(0, (1, 5), (0, 0), c.with_(relative_theta=False), np.random.default_rng(0))
    assert agent._floor == 0.0  # the absolute threshold is the sweep it was


def test_a_robot_that_knows_every_cell_but_not_the_goal_still_walks_on() -> None:
    # 1 x 5: the robot at 0 walks to 1, then a teammate's values make 2..4 known FREE; the
    # goal, 4, never reached it. It must walk into 4 to learn it is the goal.
    agent = DynaAgent(0, (1, 5), (0, 0), PRESETS["default"].with_(**FREESPACE),
                      np.random.default_rng(0))
    agent.plan()
    agent.observe(int(agent.decide()), Outcome.MOVED, (0, 1))
    agent.plan()
    for col in (2, 3, 4):
        agent.know_free((0, col))
    agent.plan()
    E = agent.E[agent.direction]
    assert sys.float_info.min < E.min() and len(set(E.tolist())) > 1
    for _ in range(20):
        a = int(agent.decide())
        nxt = agent.position[1] + (1 if a == 1 else -1)
        agent.observe(a, Outcome.MOVED, (0, nxt), is_goal=nxt == 4)
        agent.plan()
        if agent.legs_done:
            break
    assert agent.legs_done == 1 and agent.goal == 4


def test_the_fleet_run_that_stalled_finishes() -> None:
    # dynafleet experiment --maze mazes/two_robot.maze --agents 2 --loss 0.3 --seed 5 with the
    # four options, run 6: agent 0's goal message was lost; it walked 2975 steps of 3000.
    maze = load_maze(REPO / "mazes" / "two_robot.maze")
    res = run_fleet(maze, 2, PRESETS["default"].with_(**FREESPACE), 2, seed=5, run=6, loss=0.3,
                    limits=DriveLimits(max_decisions_per_leg=3000), traffic="reservations")
    assert not any(res.unfinished)
    assert all(len(legs) == 2 and all(s.finished for s in legs) for legs in res.legs)

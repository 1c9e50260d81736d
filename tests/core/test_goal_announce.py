"""The goal announced at every arrival (``repeat_goal``, DESIGN §5): a teammate that lost the
first announcement learns the goal from a later one, instead of searching for a cell it can only
find by walking onto it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleet.core.dyna_ac import DynaAgent
from fleet.core.grid import Action, Outcome
from fleet.core.learner import PRESETS, Discovery, DiscoveryKind
from fleet.core.maze import load_maze
from fleet.core.sim import run_fleet

REPO = Path(__file__).resolve().parents[2]
GOAL = Discovery((0, 2), DiscoveryKind.GOAL)


def _two_arrivals(repeat: bool) -> list[list[object]]:
    """What a robot in a 1x3 corridor says at each of its two arrivals at the goal (0, 2)."""
    config = PRESETS["default"].with_(repeat_goal=repeat)
    agent = DynaAgent(0, (1, 3), (0, 0), config, np.random.default_rng(0))
    said = []
    for _ in range(2):
        agent.observe(Action.RIGHT, Outcome.MOVED, (0, 1), False)
        said.append(agent.observe(Action.RIGHT, Outcome.MOVED, (0, 2), True))
        agent.observe(Action.LEFT, Outcome.MOVED, (0, 1), False)  # the return leg
        agent.observe(Action.LEFT, Outcome.MOVED, (0, 0), False)
    assert agent.legs_done == 4
    return said


def test_the_goal_is_announced_at_every_arrival() -> None:
    first, second = _two_arrivals(repeat=True)
    assert GOAL in first and GOAL in second


def test_without_the_option_only_the_first_arrival_announces_it() -> None:
    first, second = _two_arrivals(repeat=False)
    assert GOAL in first and GOAL not in second


def test_the_paper_and_v1_presets_announce_it_once() -> None:
    assert not PRESETS["paper"].repeat_goal and not PRESETS["v1"].repeat_goal
    assert PRESETS["default"].repeat_goal


def test_a_teammate_that_lost_the_first_announcement_takes_the_second() -> None:
    _, second = _two_arrivals(repeat=True)
    mate = DynaAgent(1, (1, 3), (0, 0), PRESETS["default"], np.random.default_rng(1))
    assert mate.goal_cell is None
    for msg in second:
        if isinstance(msg, Discovery):
            mate.receive_discovery(msg.cell, msg.kind, sender=0)
    assert mate.goal_cell == (0, 2)
    # Told again, it is no news and nobody is suspected of lying.
    assert not mate.receive_discovery((0, 2), DiscoveryKind.GOAL, sender=0)
    assert mate.goal_cell == (0, 2)


def test_under_loss_no_robot_searches_blind_for_hundreds_of_steps() -> None:
    # random20x20, 4 robots, 30 % of messages lost: without the repeat a robot whose goal
    # message was lost, with no unknown cell left next to a known free one, can only find the
    # goal by walking onto it (DESIGN §3, the freespace rules: "blind" robots).
    maze = load_maze(REPO / "mazes" / "random20x20.maze")
    longest = {}
    for repeat in (True, False):
        config = PRESETS["default"].with_(repeat_goal=repeat)
        runs = [run_fleet(maze, 4, config, 4, seed=5, run=r, loss=0.3, traffic="reservations")
                for r in range(12)]
        assert not any(any(r.unfinished) for r in runs)
        longest[repeat] = max(leg.steps for r in runs for legs in r.legs for leg in legs)
    assert longest[True] < 400 <= longest[False], longest

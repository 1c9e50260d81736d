"""Pushes with priority inheritance (DESIGN §6, :mod:`fleet.core.pibt`, ``traffic = "pibt"``):
the older robot pushes the one in its way aside, down a chain, never deeper into a dead end, and
a push that fails changes nothing; the executors and the agents that see them."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fleet.core.agents import make_agent
from fleet.core.arbitration import Request, Verdict, arbitrate
from fleet.core.conformance import check_executor
from fleet.core.grid import Action, Cell, Outcome
from fleet.core.grid_executor import GridExecutor
from fleet.core.learner import PRESETS, BlockReason
from fleet.core.maze import load_maze, parse_maze
from fleet.core.pibt import distance_map, route
from fleet.core.sim import run_fleet
from fleet.core.traffic import Traffic, make_traffic

REPO = Path(__file__).resolve().parents[2]
CORRIDOR = ".#######.\n.........\n.#######.\n"
DEAD_END = ".....\n##.##\n##.##\n##.##\n"


def floor(text: str) -> np.ndarray:
    return np.array([[ch != "#" for ch in line] for line in text.strip().splitlines()])


def decide(mode: str, text: str, cells: Mapping[int, Cell], moves: Mapping[int, Cell],
           age: Mapping[int, int], rank: Mapping[int, int] | None = None,
           goal: Cell | None = None) -> dict[int, Verdict]:
    """One round on a fresh floor whose robots have been on their way ``age`` rounds."""
    traffic = make_traffic(mode, floor(text), goal=goal)  # type: ignore[arg-type]
    assert isinstance(traffic, Traffic)
    traffic.age = dict(age)
    requests = [Request(a, cells[a], t) for a, t in moves.items()]
    return arbitrate(requests, cells, rank=rank, traffic=traffic)


def test_face_to_face_in_a_corridor_the_older_robot_pushes_the_other_back() -> None:
    cells, moves = {0: (1, 3), 1: (1, 4)}, {0: (1, 4), 1: (1, 3)}
    assert [v.reason for v in decide("reservations", CORRIDOR, cells, moves,
                                     {0: 9, 1: 2}).values()] == [BlockReason.SWAP] * 2
    assert decide("pibt", CORRIDOR, cells, moves, {0: 9, 1: 2}) == {
        0: Verdict(0, True), 1: Verdict(1, True, to=(1, 5))}
    assert decide("pibt", CORRIDOR, cells, moves, {0: 2, 1: 9}) == {
        0: Verdict(0, True, to=(1, 2)), 1: Verdict(1, True)}


def test_priority_is_inherited_down_a_chain() -> None:
    cells = {0: (1, 2), 1: (1, 3), 2: (1, 4)}
    moves = {0: (1, 3), 1: (1, 2), 2: (1, 3)}
    got = decide("pibt", CORRIDOR, cells, moves, {0: 9, 1: 2, 2: 1}, rank={0: 0, 1: 1, 2: 2})
    assert got == {0: Verdict(0, True), 1: Verdict(1, True, to=(1, 4)),
                   2: Verdict(2, True, to=(1, 5))}


def test_a_push_that_fails_changes_nothing() -> None:
    # Robot 3 stands at the end of the chain and asks for nothing: nobody can make room.
    cells = {0: (1, 2), 1: (1, 3), 2: (1, 4), 3: (1, 5)}
    moves = {0: (1, 3), 1: (1, 2), 2: (1, 3)}
    age = {0: 9, 1: 2, 2: 1, 3: 0}
    rank = {0: 0, 1: 1, 2: 2, 3: 3}
    assert (decide("pibt", CORRIDOR, cells, moves, age, rank)
            == decide("reservations", CORRIDOR, cells, moves, age, rank))


def test_the_older_robot_coming_out_of_a_corridor_pushes_the_one_in_its_way_aside() -> None:
    cells, moves = {0: (1, 2), 1: (0, 2)}, {0: (0, 2), 1: (1, 2)}
    got = decide("reservations", DEAD_END, cells, moves, {0: 9, 1: 1})
    assert got[0].reason == BlockReason.RESERVED and got[1].reason == BlockReason.SWAP
    got = decide("pibt", DEAD_END, cells, moves, {0: 9, 1: 1})
    assert got == {0: Verdict(0, True), 1: Verdict(1, True, to=(0, 1))}
    # The one waiting to enter is older, but the other is never pushed deeper into a dead end:
    # the reservations' answer stands.
    assert (decide("pibt", DEAD_END, cells, moves, {0: 1, 1: 9})
            == decide("reservations", DEAD_END, cells, moves, {0: 1, 1: 9}))


def test_an_older_robot_entering_a_through_corridor_pushes_the_one_coming_out_back() -> None:
    cells, moves = {0: (1, 0), 1: (1, 1)}, {0: (1, 1), 1: (1, 0)}
    assert decide("pibt", CORRIDOR, cells, moves, {0: 9, 1: 1}) == {
        0: Verdict(0, True), 1: Verdict(1, True, to=(1, 2))}


def test_a_refused_entry_never_pushes() -> None:
    # Robot 1 inside the dead end, robot 0 asks to enter it: refused for the traffic inside.
    cells = {0: (0, 2), 1: (2, 2)}
    got = decide("pibt", DEAD_END, cells, {0: (1, 2), 1: (3, 2)}, {0: 9, 1: 0})
    assert not got[0].granted and got[0].reason == BlockReason.RESERVED and got[0].to is None
    assert got[1] == Verdict(1, True)


def test_a_robot_is_never_pushed_deeper_into_a_dead_end() -> None:
    # Both inside the dead end: the one deeper could only come out past the older one.
    cells, moves = {0: (1, 2), 1: (2, 2)}, {0: (2, 2), 1: (1, 2)}
    got = decide("pibt", DEAD_END, cells, moves, {0: 9, 1: 2})
    assert got == decide("reservations", DEAD_END, cells, moves, {0: 9, 1: 2})
    assert not got[0].granted and not got[1].granted


def test_a_pushed_robot_keeps_off_the_pushers_route_and_heads_for_its_own_target() -> None:
    text = ".....\n.....\n.....\n"
    # 0 comes down column 2 for the goal (2, 2); 1 in its way wants up: it is pushed to a side.
    cells, moves = {0: (0, 2), 1: (1, 2)}, {0: (1, 2), 1: (0, 2)}
    got = decide("pibt", text, cells, moves, {0: 9, 1: 2}, goal=(2, 2))
    assert got[0] == Verdict(0, True) and got[1].to in ((1, 1), (1, 3))
    assert route(make_traffic("pibt", floor(text), goal=(2, 2)), 0, (0, 2), 4) == [  # type: ignore[arg-type]
        (1, 2), (2, 2)]


def test_distances_over_the_floor() -> None:
    d = distance_map(floor(DEAD_END), (3, 2))
    assert d[0, 0] == 5 and d[3, 2] == 0 and d[1, 0] == -1


def test_the_grid_executor_answers_a_push_with_the_cell_moved_to() -> None:
    maze = parse_maze("0...1\n####.\n....G\n", "<corridor>")
    ex = GridExecutor(maze, 2, rank={0: 0, 1: 1}, traffic="pibt")
    ex.cells = {0: (0, 1), 1: (0, 2)}
    assert ex.traffic is not None
    ex.traffic.age = {0: 9, 1: 0}
    ex.submit(0, 1, 1)  # RIGHT
    ex.submit(1, 0, 1)  # LEFT
    out = {r.agent: r for r in ex.advance(0.0)}
    assert out[0].outcome == Outcome.MOVED and out[0].cell == (0, 2)
    assert out[1].outcome == Outcome.MOVED and out[1].cell == (0, 3)
    assert ex.positions() == {0: (0, 2), 1: (0, 3)}


def test_grid_executor_with_pushes_keeps_the_step_contract() -> None:
    maze = parse_maze("0.1.#\n.#.#.\n2...3\n.#.#.\n....G\n", "<rooms>")
    ex = GridExecutor(maze, 4, rank={k: k for k in range(4)}, traffic="pibt")
    report = check_executor(ex, 4, rounds=300, seed=1, starts=dict(enumerate(maze.starts)))
    assert report.steps == 1200 and report.outcomes["MOVED"] > 0


def test_a_pushed_agent_counts_the_step_and_learns_nothing_from_it() -> None:
    agent = make_agent(0, (3, 3), (1, 1), PRESETS["default"], np.random.default_rng(0))
    policy = agent.policy().copy()
    agent.observe(0, Outcome.MOVED, (0, 1))  # asked LEFT, pushed UP
    assert agent.position == (0, 1) and agent.leg.steps == 1
    assert agent.leg.visits[1] == 1
    assert np.array_equal(agent.policy(), policy)


def test_four_robots_in_corridors_meet_in_fewer_deadlocks_with_pushes() -> None:
    maze = load_maze(REPO / "mazes" / "corridors.maze")
    deadlocks, decisions = {}, {}
    for mode in ("reservations", "pibt"):
        runs = [run_fleet(maze, 4, PRESETS["default"], 6, seed=s, traffic=mode) for s in range(8)]
        assert not any(any(r.unfinished) for r in runs)
        deadlocks[mode] = sum(leg.deadlocks for r in runs for legs in r.legs for leg in legs)
        decisions[mode] = sum(leg.decisions for r in runs for legs in r.legs for leg in legs[2:])
    assert deadlocks["pibt"] <= 0.5 * deadlocks["reservations"], deadlocks
    # The decisions of legs 3-6 are even since the default sweeps to convergence under the
    # freespace assumption (DESIGN §3: 4,756 with pushes, 4,736 without; under the default
    # before it 4,638 and 4,779): what pushes still buy here is the deadlocks.
    assert decisions["pibt"] <= 1.01 * decisions["reservations"], decisions


def _one_request_rounds(ages: Mapping[int, int]) -> list[dict[int, Verdict]]:
    """Face to face in a corridor, one request a round as central's step service answers
    them: robot 0 asks for robot 1's cell, then robot 1 for robot 0's, then robot 0 again."""
    traffic = make_traffic("pibt", floor(CORRIDOR))
    assert isinstance(traffic, Traffic)
    traffic.age = dict(ages)
    cells = {0: (1, 3), 1: (1, 4)}
    out = []
    for agent, target in ((0, (1, 4)), (1, (1, 3)), (0, (1, 4))):
        got = arbitrate([Request(agent, cells[agent], target)], cells, traffic=traffic)
        v = got[agent]
        if v.granted:
            cells[agent] = target if v.to is None else v.to
        out.append(got)
    return out


def test_a_robot_waiting_for_a_cell_pushes_its_robot_when_that_one_asks_to_move() -> None:
    first, second, third = _one_request_rounds({0: 9, 1: 2})
    assert not first[0].granted and first[0].reason == BlockReason.ROBOT_AHEAD
    # Robot 1 asks for robot 0's cell; robot 0, older, waits for robot 1's: 1 is pushed back.
    assert second == {1: Verdict(1, True, to=(1, 5))}
    assert third == {0: Verdict(0, True)}  # the cell it waited for is free now


def test_a_younger_waiting_robot_pushes_nobody_and_the_older_one_gets_the_way() -> None:
    first, second, third = _one_request_rounds({0: 2, 1: 9})
    assert not first[0].granted and not second[1].granted  # robot 0 is younger: no push
    # Robot 1, older, now waits for robot 0's cell: robot 0's next request pushes it back.
    assert third == {0: Verdict(0, True, to=(1, 2))}


def test_a_waiting_robot_is_forgotten_once_it_asks_for_something_else() -> None:
    traffic = make_traffic("pibt", floor(CORRIDOR))
    assert isinstance(traffic, Traffic)
    cells = {0: (1, 3), 1: (1, 4)}
    arbitrate([Request(0, cells[0], (1, 4))], cells, traffic=traffic)
    assert traffic.waiting == {0: (1, 4)}
    arbitrate([Request(0, cells[0], (1, 2))], cells, traffic=traffic)
    assert traffic.waiting == {}


def test_central_grid_executor_pushes_with_one_request_a_round() -> None:
    maze = parse_maze(".#######G\n...SS....\n.#######.\n", name="corridor")
    ex = GridExecutor(maze, 2, rank={0: 0, 1: 1}, traffic="pibt")
    assert ex.traffic is not None and ex.cells == {0: (1, 3), 1: (1, 4)}
    ex.traffic.age = {0: 50, 1: 0}
    ex.submit(0, Action.RIGHT, 1)  # into robot 1's cell: blocked, robot 0 waits for it
    assert ex.advance(0.0)[0].outcome == Outcome.BLOCKED
    ex.submit(1, Action.LEFT, 1)  # robot 1 asks for robot 0's cell: pushed back instead
    pushed = ex.advance(0.0)[0]
    assert pushed.outcome == Outcome.MOVED and pushed.cell == (1, 5)
    ex.submit(0, Action.RIGHT, 2)
    assert ex.advance(0.0)[0].cell == (1, 4)

"""Conflict arbitration of simultaneous step requests (DESIGN §6, seed1 §2.4).

Central sees every robot's position, the requests of a round and the moves still in flight, and
answers each request: granted, or blocked with a reason. A deadlock is two or more robots asking
for the same cell, or two robots face to face asking for each other's cell; a robot standing in
the target cell blocks too (the onboard sensor would see it).

With a priority order (``rank``, lower first), the conflict has a winner who need not make way:
for the same target the best-ranked robot keeps its request, in a swap both are blocked but only
the lower-ranked one must yield. Without ranks (the paper's rule) every robot in a conflict is
blocked and must yield. With corridor reservations (:class:`fleet.core.traffic.Traffic`) an
entry into a one-cell corridor against the traffic inside it is refused first (``RESERVED``),
and in a swap at a corridor's entrance the robot leaving the corridor has the way: the one
entering must yield (``SWAP``), the one leaving waits for it (``RESERVED``). Pure code: used by
the in-process simulator and by central alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from fleet.core.grid import Cell
from fleet.core.learner import BlockReason
from fleet.core.traffic import Traffic


@dataclass(frozen=True)
class Request:
    agent: int
    cell: Cell
    target: Cell


@dataclass(frozen=True)
class Verdict:
    agent: int
    granted: bool
    reason: BlockReason | None = None
    must_yield: bool = True


def _outranks(rank: Mapping[int, int] | None, a: int, b: int) -> bool:
    return rank is not None and (rank.get(a, a), a) < (rank.get(b, b), b)


def arbitrate(requests: Sequence[Request], positions: Mapping[int, Cell],
              rank: Mapping[int, int] | None = None,
              in_flight: Mapping[int, Cell] | None = None,
              allow_follow: bool = True, traffic: Traffic | None = None) -> dict[int, Verdict]:
    """Decide every request of one round.

    ``positions`` holds every robot on the floor (requesting or not); ``in_flight`` maps a robot
    to the cell it is still moving into (reserved). With ``allow_follow`` a robot may enter a cell
    that its occupant leaves in the same round (a chain); cycles are never granted. With
    ``traffic`` the corridor reservations are checked first and updated from the verdicts (the
    robots on the floor are ``positions``, a moving one counted in the cell it moves into).
    """
    in_flight = in_flight or {}
    verdicts: dict[int, Verdict] = {}
    by_agent = {r.agent: r for r in requests}
    if len(by_agent) != len(requests):
        raise ValueError("at most one request per agent and round")
    for r in requests:
        if positions.get(r.agent, r.cell) != r.cell:
            raise ValueError(f"agent {r.agent} requests from {r.cell} but stands at "
                             f"{positions[r.agent]}")
    at_cell: dict[Cell, int] = {}
    for agent, cell in positions.items():
        at_cell.setdefault(cell, agent)

    def block(agent: int, reason: BlockReason, must_yield: bool = True) -> None:
        verdicts[agent] = Verdict(agent, False, reason, must_yield)

    if traffic is not None:
        # Entries into a corridor against its traffic: refused before anything else.
        traffic.sync({a: in_flight.get(a, c) for a, c in positions.items()})
        for agent in traffic.refusals(requests, positions):
            if agent in traffic.make_way:
                # It waits to enter while standing in the way out of a robot inside, coming
                # out (not a swap of this round): it makes way, before they meet.
                block(agent, BlockReason.RESERVED, must_yield=True)
            else:
                block(agent, BlockReason.RESERVED, must_yield=False)
        traffic.make_way -= by_agent.keys()
    # Swaps: face to face, each asking for the other's cell.
    for r in requests:
        other = at_cell.get(r.target)
        if (r.agent in verdicts or other is None or other == r.agent
                or other not in by_agent):
            continue
        if by_agent[other].target == r.cell:
            leaving = None if traffic is None else _leaving(traffic, r)
            if leaving is None:  # no corridor entrance between them: the ranks decide
                block(r.agent, BlockReason.SWAP, must_yield=not _outranks(rank, r.agent, other))
            elif leaving:  # the way out is being cleared: it waits, no conflict of its own
                block(r.agent, BlockReason.RESERVED, must_yield=False)
            else:  # it stands in the way out of the corridor: it makes way
                block(r.agent, BlockReason.SWAP, must_yield=True)
    # Same target: without ranks all are blocked; with ranks the best-ranked one goes on.
    groups: dict[Cell, list[int]] = {}
    for r in requests:
        if r.agent not in verdicts:
            groups.setdefault(r.target, []).append(r.agent)
    for target, agents in groups.items():
        reserved = [a for a, c in in_flight.items() if c == target and a not in by_agent]
        if reserved:
            for a in agents:
                block(a, BlockReason.SAME_TARGET)
            continue
        if len(agents) < 2:
            continue
        if rank is None:
            for a in agents:
                block(a, BlockReason.SAME_TARGET)
            continue
        best = min(agents, key=lambda a: (rank.get(a, a), a))
        for a in agents:
            if a != best:
                block(a, BlockReason.SAME_TARGET)
    # The rest: granted into an empty cell, or behind an occupant that leaves this round.
    pending = [r for r in requests if r.agent not in verdicts]
    granted: set[int] = set()
    changed = True
    while changed:
        changed = False
        for r in pending:
            if r.agent in granted:
                continue
            occupant = at_cell.get(r.target)
            if occupant is None or occupant == r.agent:
                granted.add(r.agent)
                changed = True
            elif allow_follow and occupant in granted:
                granted.add(r.agent)
                changed = True
    for r in pending:
        if r.agent in granted:
            verdicts[r.agent] = Verdict(r.agent, True)
        else:
            occupant = at_cell.get(r.target, r.agent)
            if traffic is not None and occupant != r.agent and _leaving(traffic, r):
                # A robot on the way out of a corridor: it has the way; the one standing in
                # it is told to make way at its next request, and this one waits.
                traffic.make_way.add(occupant)
                block(r.agent, BlockReason.RESERVED, must_yield=False)
                continue
            block(r.agent, BlockReason.ROBOT_AHEAD,
                  must_yield=not _outranks(rank, r.agent, occupant))
    if traffic is not None:
        traffic.record(requests, verdicts)
    return verdicts


def _leaving(traffic: Traffic, r: Request) -> bool | None:
    """In a swap at a corridor's entrance: True when ``r`` leaves the corridor (it has the way),
    False when it enters it (it makes way), None when the swap is not at an entrance."""
    here, there = traffic.segment_of(r.cell), traffic.segment_of(r.target)
    if here is not None and there is None:
        return True
    if here is None and there is not None:
        return False
    return None

"""Conflict arbitration of simultaneous step requests (DESIGN §6, Zwaan §2.4).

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
from dataclasses import dataclass, field

from fleet.core.grid import Cell
from fleet.core.learner import BlockReason
from fleet.core.pibt import PushRound, note_waits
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
    #: Granted into this cell instead of the target asked for: pushed aside (``pibt``).
    to: Cell | None = None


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

    The steps, in this order, each deciding only the requests still open: entries against a
    corridor's traffic, swaps, several robots for one target, then the rest (granted, or
    blocked by the robot ahead); with ``traffic.push`` (``pibt``, and ``allow_follow``) a
    robot in the way of a blocked one of higher priority is pushed aside
    (:mod:`fleet.core.pibt`).
    """
    decide = _Round(requests, positions, rank, in_flight or {}, traffic)
    if traffic is not None:
        decide.refuse_against_traffic(traffic)
    decide.block_swaps()
    decide.block_same_targets()
    decide.grant_the_rest(allow_follow)
    if traffic is not None and traffic.push and allow_follow and not in_flight:
        decide.push_aside(traffic)
        note_waits(traffic, requests, decide.verdicts, positions)
    if traffic is not None:
        traffic.record(requests, decide.verdicts)
    return decide.verdicts


@dataclass
class _Round:
    """The requests of one round being decided: who stands where, and the verdicts so far."""

    requests: Sequence[Request]
    positions: Mapping[int, Cell]
    rank: Mapping[int, int] | None
    in_flight: Mapping[int, Cell]
    traffic: Traffic | None
    verdicts: dict[int, Verdict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.by_agent = {r.agent: r for r in self.requests}
        if len(self.by_agent) != len(self.requests):
            raise ValueError("at most one request per agent and round")
        for r in self.requests:
            if self.positions.get(r.agent, r.cell) != r.cell:
                raise ValueError(f"agent {r.agent} requests from {r.cell} but stands at "
                                 f"{self.positions[r.agent]}")
        self.at_cell: dict[Cell, int] = {}
        for agent, cell in self.positions.items():
            self.at_cell.setdefault(cell, agent)

    def block(self, agent: int, reason: BlockReason, must_yield: bool = True) -> None:
        self.verdicts[agent] = Verdict(agent, False, reason, must_yield)

    def refuse_against_traffic(self, traffic: Traffic) -> None:
        """Entries into a corridor against its traffic: refused before anything else."""
        traffic.sync({a: self.in_flight.get(a, c) for a, c in self.positions.items()})
        for agent in traffic.refusals(self.requests, self.positions):
            if agent in traffic.make_way:
                # It waits to enter while standing in the way out of a robot inside, coming
                # out (not a swap of this round): it makes way, before they meet.
                self.block(agent, BlockReason.RESERVED, must_yield=True)
            else:
                self.block(agent, BlockReason.RESERVED, must_yield=False)
        traffic.make_way -= self.by_agent.keys()

    def block_swaps(self) -> None:
        """Swaps: face to face, each asking for the other's cell."""
        for r in self.requests:
            other = self.at_cell.get(r.target)
            if (r.agent in self.verdicts or other is None or other == r.agent
                    or other not in self.by_agent):
                continue
            if self.by_agent[other].target == r.cell:
                leaving = None if self.traffic is None else _leaving(self.traffic, r)
                if leaving is None:  # no corridor entrance between them: the ranks decide
                    self.block(r.agent, BlockReason.SWAP,
                               must_yield=not _outranks(self.rank, r.agent, other))
                elif leaving:  # the way out is being cleared: it waits, no conflict of its own
                    self.block(r.agent, BlockReason.RESERVED, must_yield=False)
                else:  # it stands in the way out of the corridor: it makes way
                    self.block(r.agent, BlockReason.SWAP, must_yield=True)

    def block_same_targets(self) -> None:
        """Same target: without ranks all are blocked; with ranks the best-ranked one goes on.
        A target a robot is still moving into blocks every request for it."""
        groups: dict[Cell, list[int]] = {}
        for r in self.requests:
            if r.agent not in self.verdicts:
                groups.setdefault(r.target, []).append(r.agent)
        rank = self.rank
        for target, agents in groups.items():
            reserved = [a for a, c in self.in_flight.items()
                        if c == target and a not in self.by_agent]
            if reserved:
                for a in agents:
                    self.block(a, BlockReason.SAME_TARGET)
                continue
            if len(agents) < 2:
                continue
            if rank is None:
                for a in agents:
                    self.block(a, BlockReason.SAME_TARGET)
                continue
            best = min(agents, key=lambda a: (rank.get(a, a), a))
            for a in agents:
                if a != best:
                    self.block(a, BlockReason.SAME_TARGET)

    def grant_the_rest(self, allow_follow: bool) -> None:
        """The rest: granted into an empty cell, or behind an occupant that leaves this round."""
        pending = [r for r in self.requests if r.agent not in self.verdicts]
        granted = self._granted(pending, allow_follow)
        for r in pending:
            if r.agent in granted:
                self.verdicts[r.agent] = Verdict(r.agent, True)
                continue
            occupant = self.at_cell.get(r.target, r.agent)
            if (self.traffic is not None and occupant != r.agent
                    and _leaving(self.traffic, r)):
                # A robot on the way out of a corridor: it has the way; the one standing in
                # it is told to make way at its next request, and this one waits.
                self.traffic.make_way.add(occupant)
                self.block(r.agent, BlockReason.RESERVED, must_yield=False)
                continue
            self.block(r.agent, BlockReason.ROBOT_AHEAD,
                       must_yield=not _outranks(self.rank, r.agent, occupant))

    def push_aside(self, traffic: Traffic) -> None:
        """Blocked requests granted by pushing the robot in the way aside (fleet.core.pibt)."""
        for agent, cell in PushRound(self.requests, self.positions, self.verdicts,
                                     traffic).run().items():
            own = self.by_agent[agent].target
            self.verdicts[agent] = Verdict(agent, True, to=None if cell == own else cell)

    def _granted(self, pending: list[Request], allow_follow: bool) -> set[int]:
        """The pending requests into an empty cell, and (``allow_follow``) those behind one
        granted, until nothing changes: a cycle is never granted."""
        granted: set[int] = set()
        changed = True
        while changed:
            changed = False
            for r in pending:
                if r.agent in granted:
                    continue
                occupant = self.at_cell.get(r.target)
                if occupant is None or occupant == r.agent:
                    granted.add(r.agent)
                    changed = True
                elif allow_follow and occupant in granted:
                    granted.add(r.agent)
                    changed = True
        return granted


def _leaving(traffic: Traffic, r: Request) -> bool | None:
    """In a swap at a corridor's entrance: True when ``r`` leaves the corridor (it has the way),
    False when it enters it (it makes way), None when the swap is not at an entrance."""
    here, there = traffic.segment_of(r.cell), traffic.segment_of(r.target)
    if here is not None and there is None:
        return True
    if here is None and there is not None:
        return False
    return None

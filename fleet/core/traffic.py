"""Corridor reservations: conflicts in one-cell corridors settled before they happen (DESIGN §6).

Robots that meet face to face inside a one-cell corridor can only get out by one of them backing
all the way out. Central knows the floor, so it can stop the meeting from happening: it cuts the
free cells into **segments** (maximal chains of free cells with at most two free 4-neighbours;
the junctions, cells with three or four, belong to none) and keeps, per robot, the segment it is
in and the end it came in by. Then:

- a **dead end** (a segment with one open end) takes one robot at a time;
- a **through** segment (both ends open) takes new robots only from the end every robot inside
  it came in by: traffic in a corridor is one way, following is fine;
- a refused entry is ``BLOCKED``, ``RESERVED``, ``must_yield = false``: the robot waits (only
  entries are refused: a reservation cannot lock anybody in);
- **anti-starvation**: a robot refused ``patience`` times (without ``patience`` moves in
  between) closes the segment to new entries from the other end until it has entered;
- **turning points**: a robot turns round at the goal and, on its way back, at its own start
  (:meth:`Traffic.set_turns`); a segment holding the cell a robot inside will turn round at
  takes nobody else while it is there (it will come back the way it came);
- **make way**: a robot refused at a segment's mouth while a robot inside is at most
  :data:`MAKE_WAY_CELLS` cells from that end, coming out, is told to step aside
  (``RESERVED`` with ``must_yield``) before they meet;
- face to face at an entrance, the robot leaving has the way (the arbitration's swap rule):
  the one entering is answered ``SWAP`` and must yield, the one leaving ``RESERVED``.

:class:`Traffic` is one rule for every executor (grid, central, physical), consulted by
:func:`fleet.core.arbitration.arbitrate`. Pure code: no I/O, no clock."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, cast

import numpy as np

from fleet.core.grid import DELTAS, Cell
from fleet.core.learner import BlockReason, check_choice

TrafficMode = Literal["none", "reservations", "pibt"]
"""``none``: no reservations (the papers' rule); ``reservations``: :class:`Traffic`; ``pibt``:
the reservations, and a robot in the way pushed aside (:mod:`fleet.core.pibt`)."""
TRAFFIC_MODES: tuple[TrafficMode, ...] = ("none", "reservations", "pibt")
TrafficChoice = Literal["auto", "none", "reservations", "pibt"]
"""What a configuration asks for: a mode, or ``auto``, the preset's (:func:`resolve_traffic`)."""
TRAFFIC_CHOICES: tuple[TrafficChoice, ...] = ("auto", "none", "reservations", "pibt")
#: The presets whose recorded results were made without reservations, and keep them.
_PRESETS_WITHOUT = ("paper", "v1")


def resolve_traffic(choice: str, preset: str) -> TrafficMode:
    """The mode of ``choice`` for a fleet of ``preset``: ``auto`` is ``reservations`` with the
    default preset and ``none`` with ``paper`` and ``v1`` (the papers' rule)."""
    if choice == "auto":
        return "none" if preset in _PRESETS_WITHOUT else "reservations"
    return check_traffic(choice)


#: Refusals after which a waiting robot closes the segment's other end (:class:`Traffic`).
DEFAULT_PATIENCE = 8
#: A robot waiting at a corridor's mouth is told to make way when a robot inside is this many
#: cells from that end or fewer, coming out (:class:`Traffic`).
MAKE_WAY_CELLS = 1


def make_traffic(mode: TrafficMode, free: np.ndarray, patience: int = DEFAULT_PATIENCE,
                 goal: Cell | None = None,
                 starts: Mapping[int, Cell] | None = None) -> Traffic | None:
    """The :class:`Traffic` of ``mode`` over ``free`` (None for ``none``): every executor's."""
    if check_traffic(mode) == "none":
        return None
    return Traffic(free, patience, goal, starts, push=mode == "pibt")


_STEPS = tuple((int(r), int(c)) for r, c in DELTAS)


class Step(Protocol):
    """A requested step (:class:`fleet.core.arbitration.Request`)."""

    @property
    def agent(self) -> int: ...
    @property
    def cell(self) -> Cell: ...
    @property
    def target(self) -> Cell: ...


class Decision(Protocol):
    """The verdict on a step (:class:`fleet.core.arbitration.Verdict`)."""

    @property
    def granted(self) -> bool: ...
    @property
    def reason(self) -> BlockReason | None: ...
    @property
    def to(self) -> Cell | None: ...


def check_traffic(value: object) -> TrafficMode:
    """``value`` when it is a traffic mode, else ValueError naming the choices."""
    check_choice("traffic", value, TrafficMode)
    return cast(TrafficMode, value)


def check_traffic_choice(value: object) -> TrafficChoice:
    """``value`` when it is ``auto`` or a traffic mode, else ValueError naming the choices."""
    check_choice("traffic", value, TrafficChoice)
    return cast(TrafficChoice, value)


@dataclass(frozen=True)
class End:
    """One end of a segment: its cell in the segment and the free cells outside it through this
    end (none: the end is closed)."""

    cell: Cell
    outside: tuple[Cell, ...]

    @property
    def open(self) -> bool:
        return bool(self.outside)


@dataclass(frozen=True)
class Segment:
    """A maximal chain of free cells with at most two free 4-neighbours.

    ``cells`` run from end 0 to end 1. A closed loop (a ring of such cells with no junction) has
    no ends: nothing can enter it."""

    index: int
    cells: tuple[Cell, ...]
    ends: tuple[End, ...]

    @property
    def open_ends(self) -> int:
        return sum(e.open for e in self.ends)

    @property
    def dead_end(self) -> bool:
        """One open end: one robot at a time."""
        return self.open_ends == 1

    @property
    def through(self) -> bool:
        """Both ends open: one-way traffic."""
        return self.open_ends == 2


def _free_neighbours(free: np.ndarray, cell: Cell) -> list[Cell]:
    rows, cols = free.shape
    out = []
    for dr, dc in _STEPS:
        r, c = cell[0] + dr, cell[1] + dc
        if 0 <= r < rows and 0 <= c < cols and free[r, c]:
            out.append((r, c))
    return out


def corridor_segments(free: np.ndarray) -> tuple[Segment, ...]:
    """The segments of the free-cell map ``free[rows, cols]`` (bool), in reading order of their
    first cell; each chain runs from its end that comes first in reading order."""
    free = np.asarray(free, dtype=bool)
    if free.ndim != 2:
        raise ValueError(f"free must be a 2-D bool array, got shape {free.shape}")
    padded = np.pad(free, 1).astype(np.int8)
    degree = (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:])
    corridor = free & (degree <= 2)
    seen: set[Cell] = set()
    segments: list[Segment] = []
    for r0, c0 in zip(*np.nonzero(corridor), strict=True):
        start = (int(r0), int(c0))
        if start in seen:
            continue
        comp = {start}
        todo = [start]
        while todo:
            x = todo.pop()
            for y in _free_neighbours(free, x):
                if corridor[y] and y not in comp:
                    comp.add(y)
                    todo.append(y)
        seen |= comp

        def inner(x: Cell, comp: set[Cell] = comp) -> list[Cell]:
            return [y for y in _free_neighbours(free, x) if y in comp]

        ends_at = sorted(x for x in comp if len(inner(x)) < 2)
        first = ends_at[0] if ends_at else min(comp)
        order = [first]
        prev: Cell | None = None
        while len(order) < len(comp):
            nxt = [y for y in inner(order[-1]) if y != prev and y not in order[-2:]]
            if not nxt:
                break
            prev = order[-1]
            order.append(nxt[0])
        cells = tuple(order)
        index = len(segments)
        if not ends_at:  # a closed loop: no way in or out
            segments.append(Segment(index, cells, ()))
            continue
        head, tail = cells[0], cells[-1]
        if len(cells) == 1:
            out = _free_neighbours(free, head)  # not corridor cells: junctions
            ends = (End(head, tuple(out[:1])), End(head, tuple(out[1:2])))
        else:
            ends = (End(head, tuple(y for y in _free_neighbours(free, head) if y not in comp)),
                    End(tail, tuple(y for y in _free_neighbours(free, tail) if y not in comp)))
        segments.append(Segment(index, cells, ends))
    return tuple(segments)


@dataclass
class _Wait:
    """A robot refused an entry: where, how often, and its moves since the last refusal."""

    segment: int
    end: int
    refusals: int = 0
    moves: int = 0


class Traffic:
    """Corridor reservations over the free cells ``free[rows, cols]`` (module docstring).

    It keeps, per robot, the segment it is in and the end it entered by. ``None`` is "both
    ends": a robot placed inside (until it moves), or one that turned round against the others
    inside; it closes both ends of a through segment until it is out or in step again. The
    owner keeps it up to date: :meth:`sync` with where the robots stand (a robot not on the
    floor is forgotten), :meth:`record` with the verdicts of every round; :meth:`refusals` says
    which entries of a round are refused. :func:`fleet.core.arbitration.arbitrate` does all three.
    """

    def __init__(self, free: np.ndarray, patience: int = DEFAULT_PATIENCE,
                 goal: Cell | None = None, starts: Mapping[int, Cell] | None = None,
                 push: bool = False) -> None:
        if not 1 <= patience <= 1_000_000:
            raise ValueError(f"patience must be in 1..1000000, got {patience}")
        self.patience = int(patience)
        #: Where robots turn round (:meth:`set_turns`), and the robots on their way back to
        #: their start (the others head for the goal).
        self.goal: Cell | None = None
        self.starts: dict[int, Cell] = {}
        self.homeward: set[int] = set()
        #: Per robot on the floor inside a segment: (segment, entry end or None).
        self.inside: dict[int, tuple[int, int | None]] = {}
        self._waits: dict[int, _Wait] = {}
        #: Per segment closed at one end: the robot waiting at the other end.
        self.claims: dict[int, int] = {}
        #: Robots standing in a corridor's way out while a robot inside wants out through it:
        #: their next refused entry is answered "make way" (RESERVED with must_yield).
        self.make_way: set[int] = set()
        #: Pushes (``pibt``, :mod:`fleet.core.pibt`); per robot the rounds since it last stood on
        #: a turning point (its priority), and the occupied cell its last request was refused.
        self.push = bool(push)
        self.age: dict[int, int] = {}
        self.waiting: dict[int, Cell] = {}
        self.set_free(free)
        self.set_turns(goal, starts or {})

    # -- the floor -----------------------------------------------------------------------------
    def set_free(self, free: np.ndarray) -> None:
        """Use a new free-cell map (the vision changed): segments again, robots re-placed."""
        free = np.asarray(free, dtype=bool)
        self.free = free.copy()
        self.segments = corridor_segments(free)
        #: Distances over the floor to a cell, per cell asked for (:mod:`fleet.core.pibt`).
        self.distances: dict[Cell, np.ndarray] = {}
        self._where: dict[Cell, tuple[int, int]] = {
            c: (s.index, i) for s in self.segments for i, c in enumerate(s.cells)}
        self.inside.clear()
        self._waits.clear()
        self.claims.clear()

    def set_turns(self, goal: Cell | None, starts: Mapping[int, Cell]) -> None:
        """Where robots turn round: at the ``goal`` (None: not known), and robot ``k`` at
        ``starts[k]``, where its way back ends. A robot heads for the goal until it stands on
        it, then for its start (when it has one on record) until it stands on that."""
        self.goal = None if goal is None else (int(goal[0]), int(goal[1]))
        self.starts = {int(k): (int(c[0]), int(c[1])) for k, c in starts.items()}

    def heading(self, agent: int) -> Cell | None:
        """Where ``agent`` turns round next: the goal, or its start on its way back."""
        return self._turns_at(agent)

    def _turns_at(self, agent: int) -> Cell | None:
        return self.starts.get(agent) if agent in self.homeward else self.goal

    def _turn(self, agent: int, cell: Cell) -> bool:
        """Note that ``agent`` stands on ``cell``; True when it turns round there."""
        if agent in self.homeward:
            if cell == self.starts.get(agent):
                self.homeward.discard(agent)
                return True
        elif cell == self.goal and agent in self.starts:
            self.homeward.add(agent)
            return True
        return False

    def _turning(self, seg_index: int, but: int) -> bool:
        """Whether a robot inside ``seg_index`` (other than ``but``) turns round in it: it will
        come back the way it came, so a robot let in behind it would meet it face to face."""
        for a in self.occupants(seg_index):
            t = self._turns_at(a)
            if a != but and t is not None and self._where.get(t, (-1, 0))[0] == seg_index:
                return True
        return False

    def segment_of(self, cell: Cell) -> Segment | None:
        w = self._where.get((int(cell[0]), int(cell[1])))
        return None if w is None else self.segments[w[0]]

    def entry(self, cell: Cell, target: Cell) -> tuple[int, int | None] | None:
        """``(segment, end)`` when the step ``cell -> target`` enters a segment (``end`` None:
        not through an end, a map that does not match the floor), else None."""
        t = self._where.get(target)
        if t is None:
            return None
        c = self._where.get(cell)
        if c is not None and c[0] == t[0]:
            return None  # a step inside the segment
        seg = self.segments[t[0]]
        by_cell = [k for k, e in enumerate(seg.ends) if e.cell == target]
        for k in by_cell:
            if cell in seg.ends[k].outside:
                return seg.index, k
        return seg.index, by_cell[0] if len(by_cell) == 1 else None

    def sync(self, positions: Mapping[int, Cell]) -> None:
        """Where every robot on the floor stands (a robot moving: the cell it moves into).
        Robots not in ``positions`` are forgotten; one found in another segment than on record
        (placed, relocated) is inside it with its entry end unknown."""
        for agent in [a for a in self.inside if a not in positions]:
            del self.inside[agent]
        for agent in [a for a in self._waits if a not in positions]:
            self._forget_wait(agent)
        self.make_way &= set(positions)
        self.homeward &= set(positions)
        self.waiting = {a: c for a, c in self.waiting.items() if a in positions}
        self.age = {a: self.age.get(a, 0) + 1 for a in positions}
        for agent, cell in positions.items():
            cell = (int(cell[0]), int(cell[1]))
            turned = self._turn(agent, cell)
            if turned:
                self.age[agent] = 0
            w = self._where.get(cell)
            if w is None:
                self.inside.pop(agent, None)
            elif turned or self.inside.get(agent, (None, None))[0] != w[0]:
                # Placed, relocated, or turning round here: it may leave by either end.
                self.inside[agent] = (w[0], None)

    def _forget_wait(self, agent: int) -> None:
        w = self._waits.pop(agent, None)
        if w is not None and self.claims.get(w.segment) == agent:
            del self.claims[w.segment]

    def occupants(self, segment: int) -> dict[int, int | None]:
        """The robots inside ``segment`` and the end each entered by."""
        return {a: e for a, (s, e) in self.inside.items() if s == segment}

    # -- a round -------------------------------------------------------------------------------
    def refusals(self, requests: Sequence[Step], positions: Mapping[int, Cell]) -> list[int]:
        """The agents whose requests of this round enter a segment against its traffic (to be
        answered ``RESERVED``), in order.

        A robot inside a segment is never refused; a request that is one side of a face-to-face
        swap is left to the swap rule.
        """
        at_cell = {c: a for a, c in positions.items()}
        target_of = {r.agent: r.target for r in requests}
        entering: dict[int, list[tuple[int, int | None]]] = {}
        for r in requests:
            e = self.entry(r.cell, r.target)
            if e is None:
                continue
            other = at_cell.get(r.target)
            if other is not None and other != r.agent and target_of.get(other) == r.cell:
                continue  # face to face at the entrance: the swap rule decides
            entering.setdefault(e[0], []).append((r.agent, e[1]))
        refused: set[int] = set()
        for seg_index, group in entering.items():
            seg = self.segments[seg_index]
            inside = self.occupants(seg_index)
            admitted = []
            for agent, end in group:
                if self._admits(seg, end, inside, agent):
                    admitted.append((agent, end))
                else:
                    refused.add(agent)
                    if end is not None and self._coming_out(seg, end, inside, positions):
                        self.make_way.add(agent)
            ends = {end for _, end in admitted}
            if len(ends) > 1:  # an empty segment entered from both ends at once: one end goes
                first = self._first_end(seg_index, admitted)
                refused.update(a for a, end in admitted if end != first)
        return sorted(refused)

    def _admits(self, seg: Segment, end: int | None, inside: Mapping[int, int | None],
                agent: int) -> bool:
        if end is None:
            return not inside  # entering not through an end (the map is off): only when empty
        if seg.dead_end or self._turning(seg.index, agent):
            return not inside
        claimant = self.claims.get(seg.index)
        if claimant is not None and claimant != agent and self._waits[claimant].end != end:
            return False
        return all(e == end for e in inside.values())

    def admits(self, agent: int, cell: Cell, target: Cell) -> bool:
        """Whether the step ``cell -> target`` of ``agent`` goes with the traffic (no entry, or
        an entry :meth:`refusals` would let in were it alone)."""
        e = self.entry(cell, target)
        if e is None:
            return True
        return self._admits(self.segments[e[0]], e[1], self.occupants(e[0]), agent)

    def _coming_out(self, seg: Segment, end: int, inside: Mapping[int, int | None],
                    positions: Mapping[int, Cell]) -> bool:
        """Whether a robot inside ``seg`` is at most :data:`MAKE_WAY_CELLS` cells from ``end``
        and moving toward it (or its way unknown): it is about to come out there."""
        last = 0 if end == 0 else len(seg.cells) - 1
        for a, came_by in inside.items():
            cell = positions.get(a)
            w = None if cell is None else self._where.get((int(cell[0]), int(cell[1])))
            if came_by != end and w is not None and abs(w[1] - last) <= MAKE_WAY_CELLS:
                return True
        return False

    def _first_end(self, seg_index: int, admitted: Sequence[tuple[int, int | None]]) -> int | None:
        claimant = self.claims.get(seg_index)
        for a, end in admitted:
            if a == claimant:
                return end

        def waited(item: tuple[int, int | None]) -> tuple[int, int]:
            w = self._waits.get(item[0])
            n = w.refusals if w is not None and w.segment == seg_index else 0
            return (-n, item[0])
        return min(admitted, key=waited)[1]

    def record(self, requests: Iterable[Step], verdicts: Mapping[int, Decision]) -> None:
        """Update from the verdicts of a round: granted moves move robots in, through and out of
        segments; ``RESERVED`` refusals count toward closing the other end."""
        for r in requests:
            v = verdicts.get(r.agent)
            if v is None:
                continue
            if v.granted:
                self._moved(r.agent, r.cell, r.target if v.to is None else v.to)
            elif v.reason == BlockReason.RESERVED:
                e = self.entry(r.cell, r.target)
                if e is not None and e[1] is not None:
                    self._refused(r.agent, e[0], e[1])

    def _refused(self, agent: int, seg_index: int, end: int) -> None:
        w = self._waits.get(agent)
        if w is None or (w.segment, w.end) != (seg_index, end):
            self._forget_wait(agent)
            w = self._waits[agent] = _Wait(seg_index, end)
        w.refusals += 1
        w.moves = 0
        seg = self.segments[seg_index]
        if (seg.through and w.refusals >= self.patience
                and seg_index not in self.claims):
            self.claims[seg_index] = agent

    def _moved(self, agent: int, cell: Cell, target: Cell) -> None:
        entered = self.entry(cell, target)
        w = self._waits.get(agent)
        if w is not None:
            if entered is not None and entered[0] == w.segment:
                self._forget_wait(agent)  # in at last (or through the other end: done too)
            else:
                w.moves += 1
                if w.moves >= self.patience:  # gone elsewhere: it no longer waits
                    self._forget_wait(agent)
        t = self._where.get(target)
        if t is None:
            self.inside.pop(agent, None)
            return
        if entered is not None:
            self.inside[agent] = (entered[0], entered[1])
            return
        # A step along the segment (entry() is None: both cells are in it).
        seg_index, j = t
        i = self._where[cell][1]
        if not self.segments[seg_index].ends or i == j:
            self.inside[agent] = (seg_index, None)
            return
        came_by = 0 if j > i else 1  # toward end 1: as if it had come in by end 0
        others = [e for a, e in self.occupants(seg_index).items() if a != agent]
        if all(e in (came_by, None) for e in others):
            self.inside[agent] = (seg_index, came_by)  # with the traffic, or turned round alone
        else:
            # Against the traffic inside (it turned round behind others): the swap rule sees to
            # the meeting; meanwhile it counts as coming from both ends, so neither end lets a
            # robot in toward it or toward the others.
            self.inside[agent] = (seg_index, None)

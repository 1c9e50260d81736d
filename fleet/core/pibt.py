"""Priority inheritance: a robot in the way is pushed aside (DESIGN §6; Okumura et al., PIBT).

With ``traffic = "pibt"`` a round is first decided as with the corridor reservations
(:func:`fleet.core.arbitration.arbitrate`). Then every request still blocked by a robot that
stands in its target cell (a swap, a robot ahead, the way out of a corridor; not an entry
refused for the traffic inside) is taken again, best priority first.
When the robot in the way has a step of its own this round (it is blocked too) and a lower
priority, it is **pushed aside**: moved into a free neighbour cell other than the pusher's,
and the pusher moves into the cell it leaves. A robot in the way of the pushed one is pushed
in turn (priority inheritance, at most :data:`PUSH_DEPTH` deep) and a cell that cannot be
cleared is given up for the next (backtracking); a push that fails changes nothing.

A robot is never pushed into a corridor against its traffic
(:meth:`fleet.core.traffic.Traffic.admits`: never into an occupied dead end) nor deeper into a
dead end (it could only come out past the pusher). Of the cells left, best first: the one it
asked for itself; one off the pusher's shortest route ahead (:data:`ROUTE_CELLS` cells); the
one nearest by the maze to its own turning point; action order. Central knows the maze and
every robot's turning points (:meth:`~fleet.core.traffic.Traffic.set_turns`), so routes are
shortest paths over the floor (:func:`distance_map`).

Priority (PIBT's): the robot longest on its way since it last stood on a turning point
(:attr:`~fleet.core.traffic.Traffic.age`) first, then the lower id; so the robot pushed back
is never the one that has waited longest, and each gets its turn. (Measured on the tuning
mazes, BENCHMARKS "Traffic in tight quarters": letting a robot coming out of a corridor push
the one waiting to enter whatever their ages made two robots at a junction push each other
back and forth for ever; forbidding an entering robot to push left the oldest robot of a tree
maze yielding for ever; robots pushed deeper into a dead end never came out.)

A pushed robot is answered ``MOVED`` with the cell it was moved to (the step contract's move
into another neighbour than asked for: the agent relocates, learns nothing from it and counts
the step). Central answers each step on its own (one request a round), so a robot refused for
a cell a robot stands in **waits** for it (:func:`note_waits`) and, with no request of its own
that round, pushes the robot standing there when that one asks for the waiter's cell. The grid
executor pushes (in-process and central's); the physical executor, which never lets a robot
follow, keeps the reservations only. Pure code: no I/O, no clock.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence

import numpy as np

from fleet.core.grid import DELTAS, Cell
from fleet.core.learner import BlockReason
from fleet.core.traffic import Decision, Step, Traffic

#: How many robots deep one push may be handed on (priority inheritance).
PUSH_DEPTH = 4
#: The cells of a pusher's shortest route ahead that a pushed robot keeps off when it can.
ROUTE_CELLS = 4

_STEPS = tuple((int(r), int(c)) for r, c in DELTAS)
_FAR = 1 << 30


def distance_map(free: np.ndarray, source: Cell) -> np.ndarray:
    """Steps from every cell of ``free[rows, cols]`` to ``source`` over free cells (breadth
    first; -1: unreachable or not free)."""
    rows, cols = free.shape
    dist = np.full((rows, cols), -1, dtype=np.int64)
    if not (0 <= source[0] < rows and 0 <= source[1] < cols) or not free[source]:
        return dist
    dist[source] = 0
    todo = deque([source])
    while todo:
        r, c = todo.popleft()
        d = dist[r, c] + 1
        for dr, dc in _STEPS:
            y = (r + dr, c + dc)
            if 0 <= y[0] < rows and 0 <= y[1] < cols and free[y] and dist[y] < 0:
                dist[y] = d
                todo.append(y)
    return dist


def distance(traffic: Traffic, agent: int, cell: Cell) -> int:
    """Steps from ``cell`` to where ``agent`` turns round next (0 when that is not known)."""
    target = traffic.heading(agent)
    if target is None:
        return 0
    dist = traffic.distances.get(target)
    if dist is None:
        dist = traffic.distances[target] = distance_map(traffic.free, target)
    d = int(dist[cell]) if traffic.free[cell] else -1
    return d if d >= 0 else _FAR


def route(traffic: Traffic, agent: int, cell: Cell, n: int) -> list[Cell]:
    """``agent``'s shortest route ahead from ``cell``: up to ``n`` cells, ties in action
    order."""
    out: list[Cell] = []
    here = cell
    while len(out) < n:
        d = distance(traffic, agent, here)
        if d in (0, _FAR):
            break
        nxt = [y for y in _neighbours(traffic.free, here) if distance(traffic, agent, y) < d]
        if not nxt:
            break
        here = nxt[0]
        out.append(here)
    return out


def _neighbours(free: np.ndarray, cell: Cell) -> list[Cell]:
    rows, cols = free.shape
    out = []
    for dr, dc in _STEPS:
        y = (cell[0] + dr, cell[1] + dc)
        if 0 <= y[0] < rows and 0 <= y[1] < cols and free[y]:
            out.append(y)
    return out


#: The reasons a push may undo: blocked by a robot standing in the target cell (``RESERVED``
#: only where the robot steps out of a corridor, never a refused entry).
_PUSHABLE = (BlockReason.SWAP, BlockReason.ROBOT_AHEAD, BlockReason.RESERVED)


def note_waits(traffic: Traffic, requests: Sequence[Step], verdicts: Mapping[int, Decision],
               positions: Mapping[int, Cell]) -> None:
    """Remember, per requesting robot, the cell a robot stands in that its request was refused
    for (it waits to enter it, a pusher when the robot in it asks to move); any other verdict
    forgets it (and :meth:`Traffic.sync` forgets a robot off the floor)."""
    standing = set(positions.values())
    for r in requests:
        v = verdicts.get(r.agent)
        if v is not None and not v.granted and v.reason in _PUSHABLE and r.target in standing:
            traffic.waiting[r.agent] = r.target
        else:
            traffic.waiting.pop(r.agent, None)


class PushRound:
    """The pushes of one round, over the verdicts the arbitration has made (module docstring).

    :meth:`run` returns the moves it adds: per agent the cell it moves into (its own target: a
    blocked request granted; another cell: pushed aside).
    """

    def __init__(self, requests: Sequence[Step], positions: Mapping[int, Cell],
                 verdicts: Mapping[int, Decision], traffic: Traffic) -> None:
        self.traffic = traffic
        self.req = {r.agent: r for r in requests}
        self.pos = dict(positions)
        #: Where every robot on the floor is after the round as decided so far, and who.
        self.dest = {a: c for a, c in positions.items()}
        for r in requests:
            v = verdicts.get(r.agent)
            if v is not None and v.granted:
                self.dest[r.agent] = r.target
        self.owner = {c: a for a, c in self.dest.items()}
        #: Blocked requests a push may move (their robot is pushable).
        self.held = {r.agent for r in requests
                     if (v := verdicts.get(r.agent)) is not None and not v.granted}
        self.eligible = [r.agent for r in requests if r.agent in self.held
                         and self._pushable(verdicts[r.agent].reason, r)]
        #: Robots without a request this round that wait for a cell a robot stands in (their
        #: last request was refused for it: a step service answers one request a round).
        self.waiters = {a: c for a, c in traffic.waiting.items()
                        if a in self.pos and a not in self.req}
        #: The cell each pusher wants: its request's target, or the one it waits for.
        self.want = {**self.waiters, **{r.agent: r.target for r in requests}}
        self.moves: dict[int, Cell] = {}

    def _pushable(self, reason: BlockReason | None, r: Step) -> bool:
        """A request blocked by a robot in its target (a refused entry is blocked by nobody)."""
        return reason in _PUSHABLE and r.target in self.pos.values()

    def priority(self, agent: int) -> tuple[int, int]:
        return (self.traffic.age.get(agent, 0), -agent)

    def run(self) -> dict[int, Cell]:
        for x in sorted(self.eligible, key=self.priority, reverse=True):
            if x not in self.moves:
                self._enter(x, self.req[x].target, {self.pos[x]}, 0)
        for x in sorted(self.waiters, key=self.priority, reverse=True):
            self._clear(x, self.waiters[x])
        return self.moves

    def _clear(self, x: int, cell: Cell) -> bool:
        """Push the robot standing in ``cell`` aside for ``x``, which waits for it and has no
        request this round: ``x`` stays, its next request finds the cell free."""
        holder = self.owner.get(cell)
        if (holder is None or holder == x or holder not in self.held or holder in self.moves
                or self.pos[holder] != cell or self.req[holder].target != self.pos[x]
                or self.priority(holder) > self.priority(x)):
            return False  # only face to face: the robot in the way asks for the waiter's cell
        return self._push(holder, x, {self.pos[x], cell}, 1)

    def _enter(self, x: int, cell: Cell, chain: set[Cell], depth: int) -> bool:
        """Move ``x`` into ``cell``: free after the round, or its robot pushed out of it.
        Changes nothing when it fails."""
        holder = self.owner.get(cell)
        if holder is not None and holder != x:
            if (holder not in self.held or holder in self.moves or self.pos[holder] != cell
                    or depth >= PUSH_DEPTH or self.priority(holder) > self.priority(x)):
                return False
            if not self._push(holder, x, chain | {cell}, depth + 1):
                return False
        if self.owner.get(self.dest[x]) == x:
            del self.owner[self.dest[x]]
        self.dest[x] = cell
        self.owner[cell] = x
        self.moves[x] = cell
        return True

    def _push(self, y: int, pusher: int, chain: set[Cell], depth: int) -> bool:
        """Move ``y`` out of its cell into one not in ``chain`` (the cells of the robots
        pushing it): the best that can be cleared."""
        for cell in self._candidates(y, pusher, chain):
            if self._enter(y, cell, chain, depth):
                return True
        return False

    def _deeper(self, here: Cell, cell: Cell) -> bool:
        """Whether ``here -> cell`` goes deeper into a dead end (away from its open end)."""
        seg = self.traffic.segment_of(here)
        if seg is None or not seg.dead_end or cell not in seg.cells:
            return False
        mouth = 0 if seg.ends[0].open else len(seg.cells) - 1
        return abs(seg.cells.index(cell) - mouth) > abs(seg.cells.index(here) - mouth)

    def _candidates(self, y: int, pusher: int, chain: set[Cell]) -> list[Cell]:
        here = self.pos[y]
        ahead = set(route(self.traffic, pusher, self.want[pusher], ROUTE_CELLS))
        own = self.req[y].target
        cells = [c for c in _neighbours(self.traffic.free, here) if c not in chain
                 and self.traffic.admits(y, here, c) and not self._deeper(here, c)]

        def rank(c: Cell) -> tuple[int, int, int]:
            return (int(c != own), int(c in ahead), distance(self.traffic, y, c))
        return sorted(cells, key=rank)

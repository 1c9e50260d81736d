"""The part both learners share: world model, legs, escape rule, step loop, checkpoints.

:class:`AgentBase` is everything of a learning agent that is not its learning (DESIGN §3, §6):
the world model (per cell unknown, free or obstacle, and the goal once known), the legs and
their counters, the escape rule on conflicts (Zwaan §2.4), the step loop and the state dict of
a checkpoint. A learner (:class:`fleet.core.dyna_ac.DynaAgent`,
:class:`fleet.core.dyna_q.DynaQAgent`) adds its tables: how it chooses an action
(``_policy_action``), learns from a real step (``_learn``), plans (``plan``) and turns around
at the end of a leg (``_turn_around``).

The agent is driven from outside, one real step at a time, by whoever owns the world (the
in-process simulator or the agent process talking to central):

    action = agent.decide()          # -1: nothing to do this round (wait)
    messages = agent.observe(action, outcome, cell, is_goal, ...)   # publish these
    agent.plan()                     # the hypothetical steps that follow every real step

All randomness comes from the one ``numpy.random.Generator`` handed in, in a fixed order, so the
same seed gives the same agent in any process. Pure code: no I/O, no clock.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fleet.core.claims import ORIGIN_NONE, ORIGIN_OWN, ORIGIN_WALKED, TeamClaims
from fleet.core.grid import N_ACTIONS, OPPOSITE, Cell, CellState, Outcome, neighbour_table
from fleet.core.learner import (
    OUTWARD,
    RETURN,
    BlockReason,
    Discovery,
    DiscoveryKind,
    LearnerConfig,
    LegStats,
    Message,
    PolicyValue,
)
from fleet.core.trust import Trust

# Plain ints for the hot paths (IntEnum attribute access is slow in CPython 3.11).
_UNKNOWN, _FREE, _OCCUPIED = int(CellState.UNKNOWN), int(CellState.FREE), int(CellState.OCCUPIED)
_MOVED, _OBSTACLE, _BLOCKED = int(Outcome.MOVED), int(Outcome.OBSTACLE), int(Outcome.BLOCKED)
#: RESERVED answers in a row after which a robot stops waiting and steps aside (DESIGN §6).
RESERVED_PATIENCE = 16
#: How many teammate sightings a Dyna-AC agent remembers, to spread over the frontier (DESIGN
#: §5, :mod:`fleet.core.dyna_ac`): the length of its ``mates``, which :func:`upgrade_state`
#: gives a state written before them.
SPREAD_MEMORY = 6


class AgentBase(TeamClaims):
    """World model, legs, escape rule and bookkeeping shared by both learners."""

    def __init__(self, agent_id: int, shape: tuple[int, int], start: Cell,
                 config: LearnerConfig, rng: np.random.Generator) -> None:
        rows, cols = shape
        if rows < 1 or cols < 1:
            raise ValueError(f"grid shape must be positive, got {shape}")
        if not (0 <= start[0] < rows and 0 <= start[1] < cols):
            raise ValueError(f"start {start} is outside the {rows}x{cols} grid")
        self.agent_id = agent_id
        self.rows, self.cols = rows, cols
        self.n_cells = rows * cols
        self.config = config
        self.rng = rng
        self.nbr = neighbour_table(rows, cols)
        self.model = np.zeros(self.n_cells, dtype=np.int8)
        self.goal = -1
        self.start = self._flat(start)
        self.free_cells = np.zeros(self.n_cells, dtype=np.int64)
        self.slot = np.full(self.n_cells, -1, dtype=np.int64)
        self.origin = np.full(self.n_cells, ORIGIN_NONE, dtype=np.int16)
        self.goal_origin = ORIGIN_NONE
        #: Goal claims of teammates other than the one followed now (sender -> cell).
        self.goal_claims: dict[int, int] = {}
        self.trust = Trust()
        #: Own decisions so far (the clock of :attr:`trust`), and real steps so far.
        self.decisions_total = 0
        self.steps_total = 0
        #: Whether finished legs keep their ``visits`` (an agent process keeps none).
        self.keep_visits = True
        self.n_free = 0
        self._mark_free(self.start, ORIGIN_OWN)
        self.pos = self.start
        self.direction = OUTWARD
        self.legs_done = 0
        self.leg = self._new_leg()
        self.completed: list[LegStats] = []
        # Escape state (DESIGN §6): steps of the retreat left, the action that was blocked, the
        # last retreat step, conflicts in a row, and whether the step in flight is a retreat;
        # the last step of the policy (the way the robot came, for ``aside``).
        self.escape_left = 0
        self.escape_blocked = -1
        self.escape_last = -1
        self.last_move = -1
        self.conflicts = 0
        self.escape_pending = False
        #: The action that last hit an obstacle the model holds free (-1: none), see observe.
        self.bumped = -1
        #: RESERVED answers in a row (see _on_blocked).
        self.reserved_run = 0
        self.first_goal_snapshot: dict[str, np.ndarray] | None = None

    # -- geometry -------------------------------------------------------------------------------
    def _flat(self, cell: Cell) -> int:
        return int(cell[0]) * self.cols + int(cell[1])

    def cell_of(self, flat: int) -> Cell:
        return (flat // self.cols, flat % self.cols)

    @property
    def position(self) -> Cell:
        return self.cell_of(self.pos)

    @property
    def target(self) -> int:
        """Flat index of the rewarded cell of this leg (-1 while the goal is unknown)."""
        return self.goal if self.direction == OUTWARD else self.start

    @property
    def goal_cell(self) -> Cell | None:
        return None if self.goal < 0 else self.cell_of(self.goal)

    def _new_leg(self) -> LegStats:
        n = self.n_cells if self.keep_visits else 0
        return LegStats(leg=self.legs_done, direction=self.direction,
                        visits=np.zeros(n, dtype=np.int64))

    def drop_visits(self) -> None:
        """Keep no per-cell visit counts from now on (an agent process: its legs' counters go
        to its result file, and a rows x cols array per leg would grow without bound)."""
        self.keep_visits = False
        self.leg.visits = np.zeros(0, dtype=np.int64)
        for s in self.completed:
            s.visits = self.leg.visits

    # -- world model ----------------------------------------------------------------------------
    def _mark_free(self, flat: int, origin: int = ORIGIN_NONE) -> bool:
        if self.model[flat] != _UNKNOWN:
            if origin < ORIGIN_NONE and self.model[flat] == _FREE and (
                    origin == ORIGIN_WALKED or self.origin[flat] >= ORIGIN_NONE):
                self.origin[flat] = origin  # seen for itself: a fact now, no longer a claim
            return False  # known FREE already, or OCCUPIED: a free report never erases that
        self.model[flat] = _FREE
        self.origin[flat] = origin
        self.slot[flat] = self.n_free
        self.free_cells[self.n_free] = flat
        self.n_free += 1
        self._model_changed(flat)
        return True

    def _mark_occupied(self, flat: int, origin: int = ORIGIN_NONE) -> bool:
        if self.model[flat] != _UNKNOWN:
            return False
        self.model[flat] = _OCCUPIED
        self.origin[flat] = origin
        self._model_changed(flat)
        return True

    def _set_goal(self, flat: int, origin: int = ORIGIN_NONE) -> bool:
        if self.goal == flat:
            if origin == ORIGIN_OWN:
                self.goal_origin = ORIGIN_OWN  # a claim central has now confirmed
            return False
        if self.model[flat] == _OCCUPIED:
            return False
        self.goal = flat
        self.goal_origin = origin
        self._mark_free(flat, origin if origin >= 0 else ORIGIN_NONE)
        if self.direction == OUTWARD:
            self._target_changed()
        return True

    def _model_changed(self, flat: int) -> None:
        """A cell became known: the planner's hook (prioritized sweeping queues its neighbours)."""

    def _target_changed(self) -> None:
        """The rewarded cell of this leg changed (the goal found, or the robot turned around)."""

    def know_free(self, cell: Cell) -> bool:
        """Record ``cell`` as FREE in the world model (a known obstacle stays); True if news."""
        return self._mark_free(self._checked_flat(cell))

    def relocate(self, cell: Cell) -> None:
        """Stand on ``cell`` because the world's record says so (after a restart, or a move the
        camera measured elsewhere): the cell is known FREE, nothing is learned."""
        flat = self._checked_flat(cell)
        if self.model[flat] == _OCCUPIED and self.origin[flat] >= 0:
            self._caught(int(self.origin[flat]), "obstacle_contradicted")
        self._mark_free(flat, ORIGIN_OWN)
        self.pos = flat

    def world_model(self) -> np.ndarray:
        """``[rows, cols]`` of 0 unknown, 1 free, 2 obstacle."""
        return self.model.reshape(self.rows, self.cols).copy()

    def executable(self, flat: int | None = None) -> list[int]:
        x = self.pos if flat is None else flat
        return [a for a in range(N_ACTIONS)
                if self.nbr[x, a] >= 0 and self.model[self.nbr[x, a]] != CellState.OCCUPIED]

    def _checked_flat(self, cell: Cell) -> int:
        r, c = int(cell[0]), int(cell[1])
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise ValueError(f"cell {cell} is outside the {self.rows}x{self.cols} grid")
        return r * self.cols + c

    # -- escape rule (DESIGN §6) ------------------------------------------------------------------
    def _escape_action(self) -> int:
        cand = [a for a in self.executable() if a != self.escape_blocked]
        if self.escape_last >= 0:
            back = int(OPPOSITE[self.escape_last])  # retreat: never back along the retreat
        elif self.config.escape == "aside" and self.conflicts <= 1 and self.last_move >= 0:
            back = int(OPPOSITE[self.last_move])  # aside: first off the way it came
        else:
            back = -1
        if self.config.escape != "paper" and back in cand and len(cand) > 1:
            cand.remove(back)
        if not cand:
            return -1
        return cand[int(self.rng.random() * len(cand)) % len(cand)]

    def _on_blocked(self, action: int, reason: BlockReason, must_yield: bool) -> None:
        if reason == BlockReason.RESERVED:
            # Traffic ahead (DESIGN §6): wait, no conflict, no escape; but not for ever: after
            # RESERVED_PATIENCE refusals in a row (robots waiting on each other round a
            # junction) it steps aside like a robot that yields. Told to make way (must_yield:
            # it stands where a robot is about to come out of a corridor) it steps aside now.
            self.reserved_run += 1
            if self.config.escape == "paper" or (
                    self.reserved_run < RESERVED_PATIENCE and not must_yield):
                self.leg.robot_blocks += 1
                return
            self.reserved_run = 0
            must_yield = True  # counted below in robot_blocks, then the backoff walk
        if reason in (BlockReason.SAME_TARGET, BlockReason.SWAP):
            self.leg.deadlocks += 1
        else:
            self.leg.robot_blocks += 1
        if self.config.escape == "paper":
            self.escape_left = 1
            self.escape_blocked = action
            self.escape_last = -1
            return
        self.conflicts += 1
        if not must_yield and self.conflicts <= self.config.hold_conflicts:
            return  # the robot with priority keeps to its policy while the other makes way
        # Yield: the robot of lower priority at once; the one with priority too once it has
        # been held up ``hold_conflicts`` times in a row (the other robot may have no way out).
        window = 2 ** min(self.conflicts, self.config.backoff_max_exp)
        self.escape_left = 1 + int(self.rng.random() * window) % window
        self.escape_blocked = action
        self.escape_last = -1

    @property
    def escaping(self) -> bool:
        return self.escape_left > 0

    # -- the step loop --------------------------------------------------------------------------
    def decide(self) -> int:
        """The action of the next real step, or -1 to wait this round."""
        self.leg.decisions += 1
        self.decisions_total += 1
        if self.escape_left > 0:
            a = self._escape_action()
            self.escape_pending = True
            if a < 0:
                self.escape_left -= 1
                self.leg.waits += 1
                return -1
            return a
        self.escape_pending = False
        a = self._policy_action()
        if a < 0:
            self.leg.waits += 1
        return a

    def _policy_action(self) -> int:
        raise NotImplementedError

    def observe(self, action: int, outcome: Outcome, cell: Cell | None = None,
                is_goal: bool = False, reason: BlockReason = BlockReason.ROBOT_AHEAD,
                must_yield: bool = True) -> list[Message]:
        """Apply the world's answer to the real step ``action``; returns messages to publish.

        ``cell`` is the cell the robot is in after a ``moved`` (central's measurement); ``is_goal``
        whether that cell is the goal.
        """
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action must be in 0..3, got {action}")
        y = int(self.nbr[self.pos, action])
        if outcome == _OBSTACLE:
            return self._observe_obstacle(action, y)
        if outcome == _BLOCKED:
            if self.escape_pending:
                self.escape_left -= 1
            self._on_blocked(action, reason, must_yield)
            return []
        if outcome != _MOVED:
            raise ValueError(f"unknown outcome {outcome!r}")
        return self._observe_moved(action, y, cell, is_goal)

    def _observe_obstacle(self, action: int, y: int) -> list[Message]:
        """The sensor saw an obstacle in ``y`` (-1: the grid's edge); the robot did not move."""
        self.leg.obstacle_hits += 1
        if self.escape_pending:
            self.escape_left -= 1
            self.escape_blocked = action
        if y >= 0 and self.model[y] == _FREE and self.origin[y] >= 0:
            # A cell a teammate claimed free, never seen by this robot: its own sensor wins.
            self._caught(int(self.origin[y]), "free_contradicted")
        if y >= 0 and self._mark_occupied(y, ORIGIN_OWN):
            return [Discovery(self.cell_of(y), DiscoveryKind.OBSTACLE)]
        if y >= 0 and self.model[y] == _FREE:
            # The world says obstacle where the model knows a free cell (a robot that is not
            # where it believes, a sensor's mistake): the model keeps what it knows, and the
            # next decision avoids this action, so a greedy robot does not repeat it.
            self.bumped = action
        return []

    def _observe_moved(self, action: int, y: int, cell: Cell | None,
                       is_goal: bool) -> list[Message]:
        """The robot moved into ``y``, or into ``cell`` when central measured another one."""
        out: list[Message] = []
        x = self.pos
        if cell is not None:
            reported = self._checked_flat(cell)
            if reported != y:
                # Central measured another cell than the neighbour asked for, or pushed the
                # robot aside (DESIGN §6): trust it, relocate, learn nothing from this
                # transition; a move into a neighbour is a step of the leg.
                self.relocate(cell)
                if reported in self.nbr[x]:
                    self.leg.steps += 1
                    self.steps_total += 1
                    if self.keep_visits:
                        self.leg.visits[reported] += 1
                    if reported == self.target and (is_goal or reported != self.goal):
                        self._finish_leg()
                return out
        if y < 0:
            raise ValueError(f"action {action} leads off the grid from {self.position}")
        self._mark_free(y, ORIGIN_WALKED)
        if is_goal:
            if self.goal >= 0 and self.goal != y and self.goal_origin >= 0:
                self._caught(self.goal_origin, "goal_contradicted")
            if self._set_goal(y, ORIGIN_OWN) or self.config.repeat_goal:
                out.append(Discovery(self.cell_of(y), DiscoveryKind.GOAL))
        elif y == self.goal and self.goal_origin != ORIGIN_OWN:
            # A teammate's claim, and central says this is not the goal.
            self._caught(self.goal_origin, "goal_contradicted")
            if self.goal == y:  # a claim of no teammate named (or of one already caught)
                self._drop_goal_claim()
        self.bumped = -1
        self.reserved_run = 0
        self.leg.steps += 1
        self.steps_total += 1
        if self.keep_visits:
            self.leg.visits[y] += 1
        if self.escape_pending:
            self.leg.escapes += 1
            self.escape_left -= 1
            self.escape_blocked = -1
            self.escape_last = action
        else:
            self.conflicts = 0
            self.last_move = action
            msg = self._learn(x, action, y)
            if msg is not None:
                out.append(msg)
        self.pos = y
        if y == self.target and (is_goal or y != self.goal):
            self._finish_leg()  # a leg ends at the goal central confirms, or at the start
        return out

    def _learn(self, x: int, a: int, y: int) -> PolicyValue | None:
        raise NotImplementedError

    def _finish_leg(self) -> None:
        if self.direction == OUTWARD and self.first_goal_snapshot is None:
            self.first_goal_snapshot = {"model": self.world_model(), "w": self.policy().copy(),
                                        "E": self.evaluation().copy()}
        self.leg.finished = True
        if not self.keep_visits:
            self.leg.visits = np.zeros(0, dtype=np.int64)
        self.completed.append(self.leg)
        self.legs_done += 1
        self.escape_left = 0
        self.conflicts = 0
        if self.config.symmetric:
            self._turn_around()
            self.direction = RETURN if self.direction == OUTWARD else OUTWARD
        else:
            self.pos = self.start  # put back on the start by hand, as Weiser did
        self.leg = self._new_leg()
        self._target_changed()

    def _turn_around(self) -> None:
        pass

    def plan(self) -> int:
        raise NotImplementedError

    def policy(self) -> np.ndarray:
        raise NotImplementedError

    def evaluation(self) -> np.ndarray:
        raise NotImplementedError

    def receive_value(self, cell: Cell, action: int, value: float, sender: int = -1) -> bool:
        raise NotImplementedError

    # -- checkpoints ----------------------------------------------------------------------------
    _STATE_ARRAYS: tuple[str, ...] = ("model", "free_cells", "slot", "origin")
    _STATE_SCALARS: tuple[str, ...] = ("goal", "start", "n_free", "pos", "direction", "legs_done",
                                       "escape_left", "escape_blocked", "escape_last",
                                       "conflicts", "bumped", "reserved_run", "last_move",
                                       "goal_origin", "decisions_total", "steps_total")

    def state_dict(self, history: bool = True) -> dict[str, Any]:
        """Everything needed to continue exactly where this agent is (tables, model, rng);
        ``history``: with the finished legs' records too (an agent process keeps those in its
        result file instead, :mod:`fleet.agent.leg_log`)."""
        state: dict[str, Any] = {k: getattr(self, k).copy() for k in self._STATE_ARRAYS}
        state.update({k: int(getattr(self, k)) for k in self._STATE_SCALARS})
        state["rng"] = self.rng.bit_generator.state
        state["leg"] = self.leg.state()
        state["completed"] = [s.state() for s in self.completed] if history else []
        state["trust"] = self.trust.state()
        state["goal_claims"] = [[k, v] for k, v in sorted(self.goal_claims.items())]
        state["shape"] = [self.rows, self.cols]
        state["agent_id"] = self.agent_id
        state["config"] = self.config.to_dict()
        if self.first_goal_snapshot is not None:  # Zwaan Fig. 5 survives a resume
            state["first_goal"] = {k: v.copy() for k, v in self.first_goal_snapshot.items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = upgrade_state(state)
        if list(state["shape"]) != [self.rows, self.cols]:
            raise ValueError(f"checkpoint is for a {state['shape']} grid, not "
                             f"{self.rows}x{self.cols}")
        for k in self._STATE_ARRAYS:
            getattr(self, k)[...] = np.asarray(state[k])
        for k in self._STATE_SCALARS:
            setattr(self, k, int(state[k]))
        self.rng.bit_generator.state = state["rng"]
        self.leg = LegStats.from_state(state["leg"])
        self.completed = [LegStats.from_state(d) for d in state["completed"]]
        self.keep_visits = self.leg.visits.size == self.n_cells
        self.trust.load(state.get("trust"))
        self.goal_claims = {int(k): int(v) for k, v in state.get("goal_claims", [])
                            if 0 <= int(v) < self.n_cells}
        first = state.get("first_goal")
        self.first_goal_snapshot = (None if first is None else
                                    {k: np.asarray(v).copy() for k, v in first.items()})


def upgrade_state(state: dict[str, Any]) -> dict[str, Any]:
    """A learner state written before separate directions and prioritized sweeping (one policy
    ``w``, no queue), or before the ``aside`` escape (no ``last_move``: the way the robot came is
    unknown), in today's layout; any other state unchanged."""
    if not isinstance(state.get("model"), np.ndarray):
        return state
    state = dict(state)
    state.setdefault("last_move", -1)
    if "origin" not in state:  # written before origins were kept: nothing known of them
        state["origin"] = np.full(state["model"].shape[0], ORIGIN_NONE, dtype=np.int16)
        state.setdefault("goal_origin", ORIGIN_NONE)
    state.setdefault("decisions_total", 0)
    if "steps_total" not in state:  # the real steps of its legs
        legs = [*state.get("completed", []), state.get("leg", {})]
        state["steps_total"] = sum(int(d.get("steps", 0)) for d in legs if isinstance(d, dict))
    if "prio" in state:
        return state
    state["prio"] = np.zeros(state["model"].shape[0])
    state.setdefault("bumped", -1)
    state.setdefault("reserved_run", 0)
    w = state.pop("w", None)
    if isinstance(w, np.ndarray) and "W" not in state:
        W = np.zeros((2, *w.shape), dtype=w.dtype)
        W[0] = w
        state["W"] = W
        state["started"] = np.zeros(2, dtype=np.int64)
        state["mates"] = np.full(SPREAD_MEMORY, -1, dtype=np.int64)
        state["return_ready"] = 0
    return state


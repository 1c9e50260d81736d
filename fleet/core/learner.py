"""What a learning agent is made of and reports: its configuration, presets and records.

:class:`LearnerConfig` holds the parameters of one agent's learner (the papers' values and
dynafleet's remedies, DESIGN §3); :data:`PRESETS` names the two configurations users compare
(``paper``: the algorithm exactly as the papers write it; ``default``: dynafleet's). A leg's
counters are a :class:`LegStats`; what an agent tells the fleet after a real step is a
:class:`Discovery` or a :class:`PolicyValue` (DESIGN §5); why central refused a move is a
:class:`BlockReason` (DESIGN §6). The learning agents themselves are in
:mod:`fleet.core.agents`. Pure code: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from enum import IntEnum
from typing import Any, Literal, get_args

import numpy as np

from fleet.core.grid import N_ACTIONS, Cell

OUTWARD, RETURN = 0, 1
#: The backups a converging sweep (``converge``) may make after one real step: a bound that
#: keeps a step finite, far above what a 1000x1000 maze needs.
CONVERGE_BUDGET = 100_000_000


class BlockReason(IntEnum):
    """Why central answered ``blocked`` (DESIGN §6)."""

    SAME_TARGET = 0  # two or more robots asked for the same cell: a deadlock
    SWAP = 1  # two robots face to face asked for each other's cell: a deadlock
    ROBOT_AHEAD = 2  # another robot stands in the target cell (the onboard sensor sees it)
    RESERVED = 3  # the target enters a corridor another robot is travelling the other way: wait


class DiscoveryKind(IntEnum):
    OBSTACLE = 0
    GOAL = 1


@dataclass(frozen=True)
class Discovery:
    """An obstacle or the goal found by a real step (published to the fleet)."""

    cell: Cell
    kind: DiscoveryKind


@dataclass(frozen=True)
class PolicyValue:
    """The policy value of a real transition, in the outward frame (see DESIGN §5)."""

    cell: Cell
    action: int
    value: float


Message = Discovery | PolicyValue


LearnerKind = Literal["dyna-ac", "dyna-q", "freespace"]
Merge = Literal["mirrored", "literal"]
Actor = Literal["paper", "bounded"]
Escape = Literal["paper", "retreat", "aside"]
Preset = Literal["default", "paper", "v1"]
Planner = Literal["uniform", "prioritized"]
Exploration = Literal["none", "optimistic"]
Execution = Literal["boltzmann", "greedy"]
Directions = Literal["transform", "separate"]
UnknownDistance = Literal["manhattan", "freespace"]


def check_choice(name: str, value: Any, kind: Any) -> None:
    """ValueError naming ``value`` unless it is one of the ``Literal`` ``kind``'s choices."""
    choices = get_args(kind)
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(str, choices))}, got {value!r}")


@dataclass(frozen=True)
class LearnerConfig:
    """Parameters of one agent's learner. Paper values from Zwaan §4 unless said otherwise."""

    learner: LearnerKind = "dyna-ac"
    """``dyna-ac`` (the papers), ``dyna-q`` (Sutton & Barto's tabular baseline) or ``freespace``
    (the classical planner under the freespace assumption: no learning but the world model)."""
    alpha: float = 4.0
    """Policy learning rate (Zwaan: 4)."""
    beta: float = 0.1
    """Evaluation learning rate (Zwaan: 0.1)."""
    gamma: float = 0.9
    """Discount (Zwaan: 0.9)."""
    planning: int = 100
    """Hypothetical steps after every real step (Zwaan: 100, Weiser: 50); with ``converge``
    prioritized sweeps run to convergence and this is not their budget."""
    symmetric: bool = True
    """Walk back to the start learning (Zwaan §2.2); off: put back on the start after a leg."""
    merge: Merge = "mirrored"
    """``mirrored``: exchange policy values in the outward frame (DESIGN §5); ``literal``: as is."""
    share_free: bool = True
    """Record both cells of a received transition as FREE in the receiver's world model."""
    repeat_goal: bool = True
    """Announce the goal to the teammates at every arrival there, not only the first, so a
    teammate whose first announcement was lost learns it later (DESIGN §5); off: once."""
    actor: Actor = "bounded"
    """``paper``: ``w += alpha*delta`` unbounded; ``bounded``: policy values kept in
    ``[-w_max, w_max]`` so every executable action keeps a probability of at least
    ``exp(-2 w_max) / 4`` (see :func:`min_action_probability`)."""
    w_max: float = 3.0
    """Bound on policy values with ``actor='bounded'``."""
    escape: Escape = "aside"
    """``paper``: one uniformly random step after any conflict; ``retreat``: the robot of lower
    priority yields and retreats on a non-backtracking random walk for a random number of steps
    drawn from a window that doubles with every repeated conflict (binary exponential backoff);
    ``aside``: ``retreat`` whose first step after a first conflict avoids the cell the robot came
    from when it has another way (a side branch: the robot it meets is most likely going where
    it came from)."""
    hold_conflicts: int = 2
    """With ``retreat`` or ``aside``: a robot with priority yields too after this many conflicts
    in a row."""
    backoff_max_exp: int = 6
    """The retreat window is at most ``2**backoff_max_exp`` steps."""
    epsilon: float = 0.1
    """Dyna-Q exploration rate."""
    q_alpha: float = 0.5
    """Dyna-Q step size."""
    planner: Planner = "prioritized"
    """``uniform``: each hypothetical step from a random known cell with the policy's action (the
    papers); ``prioritized``: prioritized sweeping, the cells whose value would change most first,
    their predecessors from the world model (DESIGN §3)."""
    exploration: Exploration = "optimistic"
    """``none``: unknown cells are worth nothing until seen (the papers); ``optimistic``: planning
    values an unknown cell as if the unknown were free (Dyna-AC), so the robot heads for what it
    has not seen (DESIGN §3)."""
    optimistic_legs: int = 1_000_000
    """With ``optimistic``: the outward legs among the first this many value unknown cells
    optimistically (default: every one); later legs and every return count ``unknown_cost``
    more steps for them."""
    unknown_cost: float = 0.0
    """With ``optimistic``, on the other legs: an unknown cell is assumed free but costs this
    many extra steps (a shortcut through the unknown is tried only when it would save more);
    0 (default): the freespace assumption on every leg, as D* Lite; ``inf``: those legs keep
    to the known cells."""
    unknown_distance: UnknownDistance = "freespace"
    """With ``optimistic``, once the target is known: the distance an unknown cell is valued by
    (``gamma ** distance``). ``manhattan``: to the target, an upper bound that ignores the known
    obstacles; ``freespace``: breadth-first over the cells not known to be obstacles (the
    freespace assumption of D* Lite), so an unknown cell behind known walls is worth what the
    way around them is, and an unknown cell that cannot reach the target nothing."""
    execution: Execution = "greedy"
    """``boltzmann``: real steps drawn from the policy (the papers); ``greedy``: the action of
    highest planned value, ties by the policy, then at random (Dyna-Q: epsilon 0)."""
    directions: Directions = "transform"
    """With ``symmetric``: ``transform``, one policy transformed at each end (Zwaan §2.2);
    ``separate``: outward and return policies kept apart, the return one started by the transform
    of the outward one at the first goal (DESIGN §4)."""
    theta: float = 1e-6
    """Prioritized sweeping: a cell is queued when its value would change by more than this."""
    converge: bool = True
    """With ``prioritized`` (Dyna-AC): sweep until no value would change by more than ``theta``
    after every real step (at most 10^8 backups, `CONVERGE_BUDGET`), so the greedy route is
    the shortest path on the world model; off: at most ``planning`` backups."""
    relative_theta: bool = True
    """Prioritized sweeping: ``theta`` (and the greedy choice's tie tolerance) relative to the
    cell's value, so values far from the target (``gamma ** d``, 1e-6 at 131 steps) are swept
    as exactly as near ones; off: absolute."""

    def __post_init__(self) -> None:
        for name, kind in (("learner", LearnerKind), ("merge", Merge), ("actor", Actor),
                           ("escape", Escape), ("planner", Planner),
                           ("exploration", Exploration), ("execution", Execution),
                           ("directions", Directions), ("unknown_distance", UnknownDistance)):
            check_choice(name, getattr(self, name), kind)
        for name in ("alpha", "beta", "q_alpha", "w_max", "theta"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")
        if not 0 <= self.planning <= 1_000_000:
            raise ValueError(f"planning must be in 0..1000000, got {self.planning}")
        if not (self.unknown_cost >= 0):
            raise ValueError(f"unknown_cost must be >= 0 (inf: never), got {self.unknown_cost}")
        if not 0 <= self.optimistic_legs <= 1_000_000:
            raise ValueError(f"optimistic_legs must be in 0..1000000, got {self.optimistic_legs}")
        if not 0 <= self.hold_conflicts <= 1000:
            raise ValueError(f"hold_conflicts must be in 0..1000, got {self.hold_conflicts}")
        if not 0 <= self.backoff_max_exp <= 16:
            raise ValueError(f"backoff_max_exp must be in 0..16, got {self.backoff_max_exp}")

    def with_(self, **changes: Any) -> LearnerConfig:
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: ``paper``: the algorithm exactly as the papers write it. ``default``: dynafleet's measured
#: improvements (README, "What the paper algorithm gets wrong" and "Fewer real steps").
#: ``v1``: the default before prioritized sweeping, optimistic exploration and greedy execution:
#: the papers' planning with the bounded actor, mirrored merge and retreat.
PRESETS: dict[Preset, LearnerConfig] = {
    "paper": LearnerConfig(actor="paper", escape="paper", merge="literal", share_free=False,
                           planner="uniform", exploration="none", execution="boltzmann",
                           directions="transform", repeat_goal=False),
    "default": LearnerConfig(),
    "v1": LearnerConfig(planner="uniform", exploration="none", execution="boltzmann",
                        directions="transform", escape="retreat", repeat_goal=False),
}


def min_action_probability(w_max: float) -> float:
    """Lower bound of any executable action's Boltzmann probability with ``|w| <= w_max``."""
    return float(np.exp(-2.0 * w_max) / N_ACTIONS)


@dataclass
class LegStats:
    """Counters of one leg (one trial of Weiser; half a trial of Zwaan)."""

    leg: int
    direction: int
    steps: int = 0
    decisions: int = 0
    obstacle_hits: int = 0
    escapes: int = 0
    deadlocks: int = 0
    robot_blocks: int = 0
    waits: int = 0
    planning_updates: int = 0
    values_merged: int = 0
    messages_sent: int = 0
    messages_lost: int = 0
    finished: bool = False
    visits: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def counts(self) -> dict[str, Any]:
        """The counters as plain values, without ``visits`` (an agent's result file)."""
        return {f.name: bool(v) if f.name == "finished" else int(v)
                for f in fields(self) if f.name != "visits" for v in (getattr(self, f.name),)}

    @classmethod
    def from_counts(cls, d: dict[str, Any]) -> LegStats:
        """The inverse of :meth:`counts` (unknown keys are ignored)."""
        names = {f.name for f in fields(cls)} - {"visits"}
        return cls(**{k: v for k, v in d.items() if k in names})

    def state(self) -> dict[str, Any]:
        """Everything, ``visits`` included (a checkpoint)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["visits"] = self.visits.copy()
        return d

    @classmethod
    def from_state(cls, d: dict[str, Any]) -> LegStats:
        d = dict(d)
        d["visits"] = np.asarray(d["visits"], dtype=np.int64).copy()
        return cls(**d)


def agent_rng(seed: int, run: int, agent: int) -> np.random.Generator:
    """The agent's generator: the same ``(seed, run, agent)`` gives the same stream anywhere."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(run, agent)))

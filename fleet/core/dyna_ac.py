"""Dyna-AC as the papers write it, with dynafleet's remedies (DESIGN §3-5, Weiser §2, Zwaan §2).

:class:`DynaAgent` keeps two evaluation tables ``E[leg, row, col]`` (outward, return) and a
policy ``w[row, col, action]`` (one per direction with ``directions='separate'``). It chooses by
Boltzmann over the executable actions (or greedily on the world model), applies the TD update
for real and hypothetical steps (uniform planning or prioritized sweeping, the numba loops of
:mod:`fleet.core.kernels`), transforms its policy at each end of a leg (symmetric learning,
Zwaan §2.2), merges other agents' policy values (Zwaan §2.3) and values unknown cells under the
freespace assumption (directed exploration, spread over the frontier away from teammates). The
world model, legs, escape rule, step loop and checkpoints are :class:`AgentBase`'s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fleet.core import exactmath, kernels
from fleet.core.agent_base import SPREAD_MEMORY, AgentBase
from fleet.core.claims import ORIGIN_NONE
from fleet.core.grid import N_ACTIONS, OPPOSITE, Cell, CellState
from fleet.core.learner import CONVERGE_BUDGET, OUTWARD, RETURN, LearnerConfig, PolicyValue
from fleet.core.symmetric import transform_policy

# Plain ints for the hot paths (IntEnum attribute access is slow in CPython 3.11).
_UNKNOWN, _FREE, _OCCUPIED = int(CellState.UNKNOWN), int(CellState.FREE), int(CellState.OCCUPIED)
_OPP = tuple(int(v) for v in OPPOSITE)
#: Spreading over the frontier (DESIGN §5): an unknown cell next to one of the last
#: SPREAD_MEMORY teammate sightings loses SPREAD_PENALTY (``exp(-distance / radius)`` of it).
SPREAD_PENALTY = 0.5
SPREAD_RADIUS = 4.0
#: Beyond this Manhattan distance a sighting lowers nothing (``SPREAD_PENALTY * exp(-41 / 4)``
#: would be below 2e-5): a sighting costs O(SPREAD_CUTOFF ** 2), never O(cells) (DESIGN §5).
SPREAD_CUTOFF = 40


#: The smallest scale of a relative threshold, for grids so large that the bound of
#: :func:`relative_floor` would be a subnormal number.
MIN_RELATIVE_FLOOR = 1e-290


def relative_floor(config: LearnerConfig, n_cells: int) -> float:
    """Below this a value counts as 0 to the relative threshold (``kernels.sweep_ac``'s
    ``floor``, DESIGN §3, the freespace rules). With no value source left (the goal unknown,
    every cell known: a teammate's goal message lost, its values kept) every value falls by
    the factor gamma a round toward 0, a relative change of ``1 - gamma`` for ever; without a
    floor the sweep ran until all reached the one subnormal ``gamma * E`` rounds back to, and
    the greedy robot, its policy frozen among equal values, walked beside the goal. A value
    worth a decision is at most ``n_cells`` steps from its source, a source is worth at least
    ``1 - SPREAD_PENALTY`` times ``gamma ** (n_cells + unknown_cost)`` (the target 1, an
    unknown cell under the freespace assumption, or while the goal is unknown): above this."""
    extra = config.unknown_cost if math.isfinite(config.unknown_cost) else 0.0
    bound = (1.0 - SPREAD_PENALTY) * exactmath.pow_pos(config.gamma, 2.0 * n_cells + extra)
    return max(bound, MIN_RELATIVE_FLOOR)


class DynaAgent(AgentBase):
    """Dyna-AC with symmetric and cooperative learning (Weiser §2, Zwaan §2)."""

    def __init__(self, agent_id: int, shape: tuple[int, int], start: Cell,
                 config: LearnerConfig, rng: np.random.Generator) -> None:
        n_cells = shape[0] * shape[1]
        self.E = np.zeros((2, n_cells))
        #: The policies ``W[direction, cell, action]``; with ``directions='transform'`` only
        #: ``W[0]`` is used (one policy, transformed at each end).
        self.W = np.zeros((2, n_cells, N_ACTIONS))
        #: Prioritized sweeping's queue: a cell's priority (0: not queued); kept between steps.
        self.prio = np.zeros(n_cells)
        #: Per direction, whether its evaluation was started for its known target (optimism).
        self.started = np.zeros(2, dtype=np.int64)
        self.return_ready = 0
        #: What stepping into each unknown cell is worth now (NaN: nothing is assumed).
        self.unknown = np.full(n_cells, np.nan)
        #: Where teammates were seen last (their messages' cells), while the goal is unknown.
        self.mates = np.full(SPREAD_MEMORY, -1, dtype=np.int64)
        #: Every cell's row and column (flat order), for the Manhattan distances.
        self._rows_cols = np.divmod(np.arange(n_cells), shape[1])
        # gamma ** d and exp(-d / SPREAD_RADIUS) for every Manhattan distance d, and
        # gamma ** unknown_cost: tables of exactmath, never numpy's dispatched power and exp,
        # so that the values, and what they decide, are the same bits on every CPU.
        reach = shape[0] + shape[1]
        self._gamma_pow = exactmath.power_table(config.gamma, reach)
        self._near_table = exactmath.exp_table(-1.0 / SPREAD_RADIUS, reach)
        self._near_table[SPREAD_CUTOFF + 1:] = 0.0
        self._unknown_factor = (exactmath.pow_pos(config.gamma, config.unknown_cost)
                                if math.isfinite(config.unknown_cost) else 0.0)
        self._actor = kernels.ACTOR_PAPER if config.actor == "paper" else kernels.ACTOR_BOUNDED
        self._separate = config.symmetric and config.directions == "separate"
        self._sweep = config.planner == "prioritized"
        self._optimistic = config.exploration == "optimistic"
        self._greedy = config.execution == "greedy"
        self._budget = max(config.planning, CONVERGE_BUDGET) if config.converge else config.planning
        self._bfs = config.unknown_distance == "freespace"
        self._floor = relative_floor(config, n_cells) if config.relative_theta else 0.0
        #: gamma ** d for every breadth-first distance (built at the first need).
        self._gamma_far = np.empty(0)
        super().__init__(agent_id, shape, start, config, rng)
        self.unknown = self.unknown_values()

    _STATE_ARRAYS = AgentBase._STATE_ARRAYS + ("E", "W", "prio", "started", "mates")
    _STATE_SCALARS = AgentBase._STATE_SCALARS + ("return_ready",)

    @property
    def optimistic(self) -> bool:
        """Whether unknown cells are valued optimistically now: on the outward legs among the
        first ``optimistic_legs`` (the first crossing, then a few tries of unknown shortcuts);
        a return, and every later leg, counts ``unknown_cost`` extra steps for them."""
        return (self._optimistic and self.direction == OUTWARD
                and self.legs_done < self.config.optimistic_legs)

    @property
    def w(self) -> np.ndarray:
        """The policy of this leg ``[cell, action]`` (a view)."""
        return self.W[self.direction if self._separate else 0]

    def _model_changed(self, flat: int) -> None:
        if self._bfs and self.model[flat] == _OCCUPIED and self.target >= 0:
            self._refresh_unknown()  # at once: a checkpoint holds no stale values
        if not self._sweep:
            return
        prio = self.prio
        prio[flat] = 1.0
        for a in range(N_ACTIONS):
            n = int(self.nbr[flat, a])
            if n >= 0:
                prio[n] = 1.0

    def _target_changed(self) -> None:
        self.unknown = self.unknown_values()
        target = self.target
        if target < 0:
            return
        d = self.direction
        if self._optimistic and not self.started[d]:
            # Start from the freespace bound gamma**(distance - 1) (breadth-first over the cells
            # not known blocked, or Manhattan): every sweep only lowers it where walls are
            # known, so the greedy robot follows the shortest optimistic path.
            free = self.free_cells[:self.n_free]
            if self._bfs:  # the breadth-first bound, 0 where no way is left
                dist = kernels.freespace_distances(self.model, self.nbr, target)[free]
                self.E[d, free] = np.where(dist > 0, self._far_powers()[np.maximum(dist - 1, 0)],
                                           0.0)
            else:
                self.E[d, free] = self._gamma_pow[np.maximum(self._manhattan(target)[free] - 1,
                                                             0)]
            self.E[d, target] = 0.0
            self.started[d] = 1
        if self._sweep:
            self.prio[self.free_cells[:self.n_free]] = 1.0

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.unknown = self.unknown_values()

    def _goal_dropped(self) -> None:
        # The outward evaluation was started for a goal that is none: start it again for the
        # next one (the freespace bound toward it).
        self.started[OUTWARD] = 0

    def unknown_values(self) -> np.ndarray:
        """What stepping into each unknown cell is worth under the freespace assumption:
        ``gamma ** manhattan(cell, target)`` (an upper bound) while :attr:`optimistic`, or 1
        while the target is unknown (any unknown cell may be the goal), lowered near teammates
        (:meth:`_seen_teammate`); on the other legs ``unknown_cost`` extra steps are counted
        (``gamma ** (manhattan + unknown_cost)``); NaN (nothing assumed) without the option."""
        extra = 0.0 if self.optimistic else self.config.unknown_cost
        if not self._optimistic or not math.isfinite(extra) or (
                self.target < 0 and not self.optimistic):
            return np.full(self.n_cells, np.nan)
        if self.target < 0:
            mates = [int(t) for t in self.mates if 0 <= t < self.n_cells]
            if not mates:
                return np.ones(self.n_cells)
            return self._spread(np.arange(self.n_cells), mates)
        if self._bfs:
            powers = self._freespace_powers()
        else:
            powers = self._gamma_pow[self._manhattan(self.target)]
        return powers if self.optimistic else powers * self._unknown_factor

    def _freespace_powers(self) -> np.ndarray:
        """``gamma ** d`` for every cell ``d`` breadth-first steps from the target over the cells
        not known to be obstacles; 0 where none leads there."""
        dist = kernels.freespace_distances(self.model, self.nbr, self.target)
        self._cut_off(dist)
        return np.where(dist >= 0, self._far_powers()[np.maximum(dist, 0)], 0.0)

    def _cut_off(self, dist: np.ndarray) -> None:
        """Known FREE cells with no way to the target (``dist`` -1) are worth 0: their value
        exactly, which backups would only approach by a factor gamma ** 2 a round (two such
        cells keep each other up), so a converging sweep would run for thousands of rounds."""
        free = self.free_cells[:self.n_free]
        E = self.E[self.direction]
        cut = free[(dist[free] < 0) & (E[free] != 0.0)]
        if cut.size:
            E[cut] = 0.0
            if self._sweep:
                self.prio[cut] = 1.0

    def _far_powers(self) -> np.ndarray:
        """``gamma ** d`` for every breadth-first distance ``d`` (0..cells), built once."""
        if self._gamma_far.shape[0] == 0:
            self._gamma_far = exactmath.power_table(self.config.gamma, self.n_cells + 1)
        return self._gamma_far

    def _refresh_unknown(self) -> None:
        """After an obstacle became known: value the unknown cells again and queue the known
        FREE cells next to those whose value changed (the way around a new wall is longer)."""
        old = self.unknown
        self.unknown = self.unknown_values()
        if not self._sweep:
            return
        changed = np.flatnonzero((self.model == _UNKNOWN) & (self.unknown != old)
                                 & ~(np.isnan(self.unknown) & np.isnan(old)))
        if changed.size:
            nb = self.nbr[changed].ravel()
            nb = nb[nb >= 0]
            self.prio[nb[self.model[nb] == _FREE]] = 1.0

    def _manhattan(self, cell: int) -> np.ndarray:
        """The Manhattan distance of every cell to ``cell`` (flat indices)."""
        rows, cols = self._rows_cols
        return np.abs(rows - cell // self.cols) + np.abs(cols - cell % self.cols)

    def _policy_action(self) -> int:
        x = self.pos
        if self._greedy and self.bumped >= 0:
            # After a contradicted step: any other executable action, uniformly.
            acts = [a for a in self.executable() if a != self.bumped]
            self.bumped = -1
            u = self.rng.random()
            return acts[int(u * len(acts)) % len(acts)] if acts else -1
        if self._greedy:
            c = self.config
            return int(kernels.greedy_choice(self.E[self.direction], self.w[x], self.nbr[x],
                                             self.model, self.target, c.gamma, self.unknown,
                                             self.rng.random(), c.relative_theta))
        return int(kernels.boltzmann_choice(self.w[x], self.nbr[x], self.model,
                                            self.rng.random()))

    def _learn(self, x: int, a: int, y: int) -> PolicyValue | None:
        c = self.config
        w = self.w
        delta = kernels.td_update(self.E[self.direction], w, x, a, y, self.target, c.alpha,
                                  c.beta, c.gamma, self._actor, c.w_max)
        if self._sweep:
            self.prio[x] = max(float(self.prio[x]), abs(float(delta)), 2.0 * c.theta)
        value = float(w[x, a])
        if c.merge == "mirrored" and self.direction == RETURN:
            return PolicyValue(self.cell_of(y), _OPP[a], value)
        return PolicyValue(self.cell_of(x), a, value)

    def plan(self) -> int:
        c = self.config
        if c.planning == 0:
            return 0
        target = self.target
        if self._sweep:
            n = int(kernels.sweep_ac(self.E[self.direction], self.w, self.model, self.nbr,
                                     self.unknown, target, self.prio, c.alpha, c.gamma,
                                     self._actor, c.w_max, self._budget, c.theta,
                                     c.relative_theta, self._floor))
            self.leg.planning_updates += n
            return n
        u = self.rng.random((c.planning, 2))
        slot = int(self.slot[target]) if target >= 0 else -1
        n = int(kernels.hypothetical_steps(self.E[self.direction], self.w, self.model, self.nbr,
                                           self.free_cells, self.n_free, target, slot, c.alpha,
                                           c.beta, c.gamma, self._actor, c.w_max, u))
        self.leg.planning_updates += n
        return n

    def _turn_around(self) -> None:
        occupied = (self.model == CellState.OCCUPIED).reshape(self.rows, self.cols)
        if not self._separate:
            self.w[...] = transform_policy(self.policy(), occupied).reshape(self.n_cells,
                                                                            N_ACTIONS)
        elif self.direction == OUTWARD and not self.return_ready:
            # The return policy starts as the transform of the way out; from then on each
            # direction keeps its own, so a return never undoes the way out (DESIGN §4).
            out = self.W[OUTWARD].reshape(self.rows, self.cols, N_ACTIONS)
            self.W[RETURN] = transform_policy(out, occupied).reshape(self.n_cells, N_ACTIONS)
            self.return_ready = 1

    def receive_value(self, cell: Cell, action: int, value: float, sender: int = -1) -> bool:
        """Merge teammate ``sender``'s outward-frame policy value: ``w = (w + value) / 2``.

        Robustly (DESIGN §5.1): the sender is heard at a bounded rate and not while quarantined;
        a transition into or out of a cell the agent knows to be an obstacle is dropped (and
        quarantines the sender when the agent saw that obstacle itself); with the bounded
        actor the merged value stays in ``[-w_max, w_max]``, so one merge moves a value by at
        most ``2 w_max`` and the agent's next own update (``alpha * delta``) can win it back.
        """
        if not 0 <= int(action) < N_ACTIONS:
            raise ValueError(f"action must be in 0..3, got {action}")
        if not math.isfinite(value):
            raise ValueError(f"policy value must be finite, got {value}")
        x = self._checked_flat(cell)
        a = int(action)
        y = int(self.nbr[x, a])
        if y < 0:
            raise ValueError(f"action {a} leads off the grid from {cell}")
        if not self.trust.admit(sender, self.decisions_total):
            return False
        for z in (x, y):
            if self.model[z] == _OCCUPIED:
                if self.origin[z] < ORIGIN_NONE:
                    self._caught(sender, "value_contradicted")
                else:
                    self.trust.count("claim_conflict")
                return False
        if self.config.share_free:
            self._mark_free(x, sender)
            self._mark_free(y, sender)
        if self.target < 0 and self.optimistic:
            self._seen_teammate(y)
        if self._separate:
            # Each direction's policy in its own frame: the outward value as sent, the return
            # one mirrored (once the return policy exists).
            self._merge(self.W[OUTWARD], x, a, value)
            if self.return_ready:
                self._merge(self.W[RETURN], y, _OPP[a], value)
        else:
            if self.config.merge == "mirrored" and self.direction == RETURN:
                x, a = y, _OPP[a]
            self._merge(self.w, x, a, value)
        self.leg.values_merged += 1
        return True

    def _spread(self, cells: np.ndarray, mates: list[int]) -> np.ndarray:
        """``1 - SPREAD_PENALTY * max_t exp(-manhattan(x, t) / SPREAD_RADIUS)`` over the
        sightings ``mates`` (0 beyond SPREAD_CUTOFF) for the flat ``cells``."""
        if not mates:
            return np.ones(cells.shape[0])
        # The table falls with the distance, so the max over the sightings is the table at the
        # nearest one: one lookup per cell, whatever the number of sightings (the same bytes).
        d = kernels.nearest_sighting(np.asarray(cells, dtype=np.int64),
                                     np.asarray(mates, dtype=np.int64), self.cols)
        return np.asarray(1.0 - SPREAD_PENALTY * self._near_table[d])

    def _seen_teammate(self, cell: int) -> None:
        """A teammate is near ``cell``: unknown cells near it are worth less to this robot, so
        the fleet spreads over the frontier instead of following each other (DESIGN §5). Only
        the values near the new sighting and the one forgotten change: O(SPREAD_CUTOFF ** 2)."""
        gone = int(self.mates[0])
        self.mates[:-1] = self.mates[1:]
        self.mates[-1] = cell
        mates = [int(t) for t in self.mates if 0 <= t < self.n_cells]
        for around in sorted({cell, gone} - {-1}):
            if not 0 <= around < self.n_cells:
                continue
            r, c, cut = around // self.cols, around % self.cols, SPREAD_CUTOFF
            rows = np.arange(max(r - cut, 0), min(r + cut + 1, self.rows))
            cols = np.arange(max(c - cut, 0), min(c + cut + 1, self.cols))
            box = np.add.outer(rows * self.cols, cols).ravel()
            new = self._spread(box, mates)
            changed = box[(np.abs(new - self.unknown[box]) > 1e-3) & (self.model[box] == _UNKNOWN)]
            self.unknown[box] = new
            if self._sweep and changed.size:
                nb = self.nbr[changed].ravel()
                nb = nb[nb >= 0]
                self.prio[nb[self.model[nb] == _FREE]] = 1.0

    def _merge(self, w: np.ndarray, x: int, a: int, value: float) -> None:
        v = (float(w[x, a]) + float(value)) / 2.0
        if self._actor == kernels.ACTOR_BOUNDED:
            w_max = self.config.w_max
            v = w_max if v > w_max else -w_max if v < -w_max else v
        w[x, a] = v

    def policy(self) -> np.ndarray:
        """``w[row, col, action]`` (a view)."""
        return self.w.reshape(self.rows, self.cols, N_ACTIONS)

    def evaluation(self) -> np.ndarray:
        """``E[leg, row, col]`` (a view)."""
        return self.E.reshape(2, self.rows, self.cols)


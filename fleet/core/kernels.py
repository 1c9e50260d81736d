"""Compiled inner loops of the learners: Boltzmann choice, the TD update and hypothetical steps.

Every function here is pure (arrays in, arrays modified in place, no I/O, no clock) and consumes
randomness only as pre-drawn uniforms in ``[0, 1)``, so the same uniforms give the same result
compiled with numba or run as plain Python (``fn.py_func``). That is what makes the learner
deterministic across processes and lets the benchmark compare both on identical work.

Layouts: cells are flat indices ``row * cols + col``; ``nbr[cell, a]`` is the neighbour by action
``a`` or -1 off the grid; ``model[cell]`` holds :class:`fleet.core.grid.CellState` values;
``E`` is one evaluation table ``[cells]``; ``w`` is the policy ``[cells, 4]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

UNKNOWN = 0
FREE = 1
OCCUPIED = 2

#: Actor updates (DESIGN §3 and dynafleet's variant, see fleet.core.learner for the reasoning).
ACTOR_PAPER = 0  # w[x,a] += alpha * delta                       (seed2 §2.3 step 9)
ACTOR_BOUNDED = 1  # w[x,a] += alpha * delta, then w[x,a] kept in [-w_max, w_max]


@njit(cache=True)
def boltzmann_choice(w_row: np.ndarray, nbr_row: np.ndarray, model: np.ndarray,
                     u: float) -> int:
    """Sample an action with P(a) = exp(w[a]) / sum exp(w[j]) over the executable actions.

    An action is executable when its neighbour is on the grid and not known OCCUPIED (seed2 §2.3
    step 5). Returns -1 when no action is executable. ``u`` is one uniform in [0, 1).
    """
    m = -math.inf
    for a in range(4):
        n = nbr_row[a]
        if n >= 0 and model[n] != OCCUPIED and w_row[a] > m:
            m = w_row[a]
    if m == -math.inf:
        return -1
    total = 0.0
    p = np.zeros(4)
    for a in range(4):
        n = nbr_row[a]
        if n >= 0 and model[n] != OCCUPIED:
            p[a] = math.exp(w_row[a] - m)
            total += p[a]
    thresh = u * total
    acc = 0.0
    last = -1
    for a in range(4):
        if p[a] > 0.0:
            acc += p[a]
            last = a
            if thresh < acc:
                return a
    return last


@njit(cache=True)
def td_update(E: np.ndarray, w: np.ndarray, x: int, a: int, y: int, target: int,
              alpha: float, beta: float, gamma: float, actor: int, w_max: float) -> float:
    """One learning update for ``x --a--> y`` (DESIGN §3); returns the TD error ``e' - e``."""
    r = 1.0 if y == target else 0.0
    e = E[x]
    e2 = r + gamma * E[y]
    delta = e2 - e
    E[x] = e + beta * delta
    v = w[x, a] + alpha * delta
    if actor == ACTOR_BOUNDED:
        if v > w_max:
            v = w_max
        elif v < -w_max:
            v = -w_max
    w[x, a] = v
    return delta


@njit(cache=True)
def hypothetical_steps(E: np.ndarray, w: np.ndarray, model: np.ndarray, nbr: np.ndarray,
                       free_cells: np.ndarray, n_free: int, target: int, target_slot: int,
                       alpha: float, beta: float, gamma: float, actor: int, w_max: float,
                       u: np.ndarray) -> int:
    """``len(u)`` hypothetical steps on the world model; returns how many updated the tables.

    Each step takes two uniforms ``u[k, 0:2]``: a known FREE cell other than the target, chosen
    uniformly (``target_slot`` is the target's index in ``free_cells`` or -1), then an action from
    the policy. The update is applied only when the model predicts the next cell (known FREE).
    """
    n_choices = n_free - 1 if target_slot >= 0 else n_free
    if n_choices <= 0:
        return 0
    applied = 0
    for k in range(u.shape[0]):
        i = int(u[k, 0] * n_choices)
        if i >= n_choices:
            i = n_choices - 1
        if target_slot >= 0 and i >= target_slot:
            i += 1
        x = free_cells[i]
        a = boltzmann_choice(w[x], nbr[x], model, u[k, 1])
        if a < 0:
            continue
        y = nbr[x, a]
        if model[y] != FREE:
            continue
        td_update(E, w, x, a, y, target, alpha, beta, gamma, actor, w_max)
        applied += 1
    return applied


@njit(cache=True)
def q_planning_steps(Q: np.ndarray, pairs: np.ndarray, n_pairs: int, next_cell: np.ndarray,
                     target: int, alpha: float, gamma: float, u: np.ndarray) -> int:
    """Dyna-Q planning (Sutton & Barto §8.2): replay ``len(u)`` random observed ``(x, a)``.

    ``pairs[i] = x * 4 + a`` lists observed pairs; ``next_cell[x, a]`` is the modelled successor.
    """
    if n_pairs <= 0:
        return 0
    for k in range(u.shape[0]):
        i = int(u[k] * n_pairs)
        if i >= n_pairs:
            i = n_pairs - 1
        xa = pairs[i]
        x = xa // 4
        a = xa - 4 * x
        y = next_cell[x, a]
        if y == target:
            tgt = 1.0
        else:
            best = Q[y, 0]
            for b in range(1, 4):
                if Q[y, b] > best:
                    best = Q[y, b]
            tgt = gamma * best
        Q[x, a] += alpha * (tgt - Q[x, a])
    return u.shape[0]

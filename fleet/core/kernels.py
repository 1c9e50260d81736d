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

from fleet.core import exactmath

UNKNOWN = 0
FREE = 1
OCCUPIED = 2

#: Actor updates (DESIGN §3 and dynafleet's variant, see fleet.core.learner for the reasoning).
ACTOR_PAPER = 0  # w[x,a] += alpha * delta                       (Weiser §2.3 step 9)
ACTOR_BOUNDED = 1  # w[x,a] += alpha * delta, then w[x,a] kept in [-w_max, w_max]


@njit(cache=True)
def boltzmann_choice(w_row: np.ndarray, nbr_row: np.ndarray, model: np.ndarray,
                     u: float) -> int:
    """Sample an action with P(a) = exp(w[a]) / sum exp(w[j]) over the executable actions.

    An action is executable when its neighbour is on the grid and not known OCCUPIED (Weiser §2.3
    step 5). Returns -1 when no action is executable. ``u`` is one uniform in [0, 1). ``exp`` is
    :func:`fleet.core.exactmath.exp`, not the C library's, so the draw is the same on every CPU.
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
            p[a] = exactmath.exp(w_row[a] - m)  # the same bits on every CPU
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


# -- prioritized sweeping (Moore & Atkeson 1993; Sutton & Barto §8.4), DESIGN §3 -----------------

@njit(cache=True)
def entry_value(E: np.ndarray, model: np.ndarray, y: int, target: int, gamma: float,
                unknown: np.ndarray) -> float:
    """The value of stepping into ``y`` (on the grid) for the leg's target: the reward 1 for the
    target, ``gamma * E[y]`` for a known FREE cell, NaN (no backup) for a known obstacle, and
    ``unknown[y]`` for an UNKNOWN cell: NaN when nothing is assumed of the unknown (the papers),
    an optimistic value under the freespace assumption otherwise (see
    :meth:`fleet.core.dyna_ac.DynaAgent.unknown_values`), which directs the robot toward what it
    has not seen.
    """
    if y == target:
        return 1.0
    s = model[y]
    if s == FREE:
        return gamma * E[y]
    if s == OCCUPIED:
        return math.nan
    return unknown[y]


@njit(cache=True)
def freespace_distances(model: np.ndarray, nbr: np.ndarray, target: int) -> np.ndarray:
    """Breadth-first distance of every cell to ``target`` over the cells not known to be
    obstacles (the freespace assumption: unknown cells are free); -1 where there is no way.
    Integers only: the same on every CPU."""
    n = model.shape[0]
    dist = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    dist[target] = 0
    queue[0] = target
    head, tail = 0, 1
    while head < tail:
        x = queue[head]
        head += 1
        d = dist[x] + 1
        for a in range(4):
            y = nbr[x, a]
            if y >= 0 and dist[y] < 0 and model[y] != OCCUPIED:
                dist[y] = d
                queue[tail] = y
                tail += 1
    return dist


@njit(cache=True)
def _heap_push(hp: np.ndarray, hc: np.ndarray, size: int, p: float, c: int) -> int:
    i = size
    hp[i] = p
    hc[i] = c
    while i > 0:
        parent = (i - 1) >> 1
        if hp[parent] >= hp[i]:
            break
        hp[parent], hp[i] = hp[i], hp[parent]
        hc[parent], hc[i] = hc[i], hc[parent]
        i = parent
    return size + 1


@njit(cache=True)
def _heap_room(hp: np.ndarray, hc: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The heap with room for one more push: the same arrays, or copies of twice the size."""
    if size < hp.shape[0]:
        return hp, hc
    hp2 = np.empty(2 * hp.shape[0])
    hc2 = np.empty(2 * hc.shape[0], dtype=np.int64)
    hp2[:size] = hp[:size]
    hc2[:size] = hc[:size]
    return hp2, hc2


@njit(cache=True)
def _heap_pop(hp: np.ndarray, hc: np.ndarray, size: int) -> int:
    """Remove the top (read it first from ``hp[0], hc[0]``); returns the new size."""
    size -= 1
    hp[0] = hp[size]
    hc[0] = hc[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        j = left
        if left + 1 < size and hp[left + 1] > hp[left]:
            j = left + 1
        if hp[i] >= hp[j]:
            break
        hp[i], hp[j] = hp[j], hp[i]
        hc[i], hc[j] = hc[j], hc[i]
        i = j
    return size


@njit(cache=True)
def _heap_of(prio: np.ndarray, theta: float, budget: int, model: np.ndarray,
             target: int) -> tuple[np.ndarray, np.ndarray, int]:
    """A max-heap of the cells queued in ``prio`` (above ``theta``), with room for the pushes of
    ``min(budget, cells)`` backups (:func:`_heap_room` doubles it when a sweep needs more, so no
    push is ever dropped, whatever the budget). With a ``model`` (non-empty) only known FREE
    cells other than ``target`` are queued; the others are taken off the queue."""
    n = prio.shape[0]
    cap = n + 4 * min(budget, n) + 8
    hp = np.empty(cap)
    hc = np.empty(cap, dtype=np.int64)
    size = 0
    for c in range(n):
        if prio[c] > theta:
            if model.shape[0] == 0 or (model[c] == FREE and c != target):
                size = _heap_push(hp, hc, size, prio[c], c)
            else:
                prio[c] = 0.0
    return hp, hc, size


@njit(cache=True)
def sweep_ac(E: np.ndarray, w: np.ndarray, model: np.ndarray, nbr: np.ndarray,
             unknown: np.ndarray, target: int, prio: np.ndarray, alpha: float, gamma: float,
             actor: int, w_max: float, budget: int, theta: float,
             relative: bool = False, floor: float = 0.0) -> int:
    """Prioritized sweeping for Dyna-AC: at most ``budget`` backups; returns how many were made.

    ``prio[cell]`` holds the cells waiting for a backup (> ``theta``) and persists between calls.
    The cell of highest priority is taken first; its backup, on the world model, computes the value
    ``q[a]`` of every executable action (:func:`entry_value`), moves each policy value by the
    actor's rule ``w[x, a] += alpha * (q[a] - E[x])`` and sets ``E[x] = max q`` (a full backup:
    the model is deterministic). When ``E[x]`` changed by more than ``theta``, its predecessors
    (known FREE neighbours) are queued with priority ``gamma * change``. With ``relative``,
    ``change`` is relative to the larger of the old and new value (``gamma ** d`` falls below any
    fixed ``theta`` far from the target: 1e-6 at 131 steps with gamma 0.9, so an absolute
    threshold leaves the values there unfinished), or to ``floor`` when both are below it
    (values falling to 0: :func:`fleet.core.dyna_ac.relative_floor`).
    """
    hp, hc, size = _heap_of(prio, theta, budget, model, target)
    done = 0
    q = np.empty(4)
    while size > 0 and done < budget:
        p = hp[0]
        x = hc[0]
        size = _heap_pop(hp, hc, size)
        if p != prio[x]:
            continue  # stale: queued again with another priority, or done already
        prio[x] = 0.0
        best = -math.inf
        for a in range(4):
            q[a] = math.nan
            y = nbr[x, a]
            if y < 0:
                continue
            v = entry_value(E, model, y, target, gamma, unknown)
            q[a] = v
            if not math.isnan(v) and v > best:
                best = v
        if best == -math.inf:
            continue
        done += 1
        e = E[x]
        for a in range(4):
            if not math.isnan(q[a]):
                v = w[x, a] + alpha * (q[a] - e)
                if actor == ACTOR_BOUNDED:
                    if v > w_max:
                        v = w_max
                    elif v < -w_max:
                        v = -w_max
                w[x, a] = v
        E[x] = best
        change = abs(best - e)
        if relative:
            scale = max(best, e, floor)
            change = change / scale if scale > 0.0 else 0.0
        if change <= theta:
            continue
        hp, hc, size = _queue_predecessors(hp, hc, size, prio, nbr, model, target, x,
                                           gamma * change)
    return done


@njit(cache=True)
def _queue_predecessors(hp: np.ndarray, hc: np.ndarray, size: int, prio: np.ndarray,
                        nbr: np.ndarray, model: np.ndarray, target: int, x: int,
                        pr: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Queue the known FREE neighbours of ``x`` (its predecessors: the model is symmetric) other
    than ``target`` with priority ``pr``, where that raises theirs; the heap, grown if need be."""
    for a in range(4):
        pc = nbr[x, a]
        if pc >= 0 and pc != target and model[pc] == FREE and pr > prio[pc]:
            prio[pc] = pr
            hp, hc = _heap_room(hp, hc, size)
            size = _heap_push(hp, hc, size, pr, pc)
    return hp, hc, size


@njit(cache=True)
def sweep_q(Q: np.ndarray, next_cell: np.ndarray, nbr: np.ndarray, opposite: np.ndarray,
            target: int, prio: np.ndarray, gamma: float, budget: int, theta: float) -> int:
    """Prioritized sweeping for Dyna-Q (Sutton & Barto §8.4) on the observed transitions.

    A backup of cell ``x`` sets ``Q[x, a] = 1`` for a transition into the target, else
    ``gamma * max Q[y]``, for every observed ``(x, a) -> y``; predecessors of ``x`` (observed
    transitions into it) are queued by ``gamma * change``. Returns the number of backups.
    """
    hp, hc, size = _heap_of(prio, theta, budget, np.empty(0, dtype=np.int8), -1)
    done = 0
    while size > 0 and done < budget:
        p = hp[0]
        x = hc[0]
        size = _heap_pop(hp, hc, size)
        if p != prio[x]:
            continue
        prio[x] = 0.0
        change = 0.0
        any_edge = False
        for a in range(4):
            y = next_cell[x, a]
            if y < 0:
                continue
            any_edge = True
            if y == target:
                tgt = 1.0
            else:
                tgt = Q[y, 0]
                for b in range(1, 4):
                    if Q[y, b] > tgt:
                        tgt = Q[y, b]
                tgt *= gamma
            d = abs(tgt - Q[x, a])
            if d > change:
                change = d
            Q[x, a] = tgt
        if not any_edge:
            continue
        done += 1
        if change <= theta:
            continue
        pr = gamma * change
        for b in range(4):
            pc = nbr[x, b]
            if pc >= 0 and next_cell[pc, opposite[b]] == x and pr > prio[pc]:
                prio[pc] = pr
                hp, hc = _heap_room(hp, hc, size)
                size = _heap_push(hp, hc, size, pr, pc)
    return done


@njit(cache=True)
def greedy_choice(E: np.ndarray, w_row: np.ndarray, nbr_row: np.ndarray, model: np.ndarray,
                  target: int, gamma: float, unknown: np.ndarray, u: float,
                  relative: bool = False) -> int:
    """The executable action of highest :func:`entry_value` (NaN counts 0); ties (within 1e-12,
    of the best value with ``relative``) go to the higher policy value, then uniformly by
    ``u``. -1 if none."""
    v = np.full(4, -math.inf)
    best = -math.inf
    for a in range(4):
        y = nbr_row[a]
        if y >= 0 and model[y] != OCCUPIED:
            x = entry_value(E, model, y, target, gamma, unknown)
            v[a] = 0.0 if math.isnan(x) else x
            best = max(best, v[a])
    if best == -math.inf:
        return -1
    low = best - (1e-12 * best if relative else 1e-12)
    tie = -math.inf
    for a in range(4):
        if v[a] >= low:
            tie = max(tie, w_row[a])
    count = 0
    for a in range(4):
        if v[a] >= low and w_row[a] >= tie - 1e-12:
            count += 1
    k = min(int(u * count), count - 1)
    for a in range(4):
        if v[a] >= low and w_row[a] >= tie - 1e-12:
            if k == 0:
                return a
            k -= 1
    return -1


@njit(cache=True)
def nearest_sighting(cells: np.ndarray, mates: np.ndarray, cols: int) -> np.ndarray:
    """For each flat cell of ``cells``, the Manhattan distance to the nearest of the flat cells
    ``mates`` (at least one); integers only, so the same on every CPU."""
    m = mates.shape[0]
    mr = np.empty(m, dtype=np.int64)
    mc = np.empty(m, dtype=np.int64)
    for j in range(m):
        mr[j], mc[j] = mates[j] // cols, mates[j] % cols
    out = np.empty(cells.shape[0], dtype=np.int64)
    for i in range(cells.shape[0]):
        r, c = cells[i] // cols, cells[i] % cols
        best = abs(r - mr[0]) + abs(c - mc[0])
        for j in range(1, m):
            d = abs(r - mr[j]) + abs(c - mc[j])
            if d < best:
                best = d
        out[i] = best
    return out

"""Grid conventions shared by every dynafleet process (DESIGN §2).

Cells are ``(row, col)`` with row 0 at the top; arrays are indexed ``[row, col]`` and policies
``[row, col, action]``. Pure code: no I/O, no clock.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Action(IntEnum):
    """The four moves, in the order of DESIGN §2 (the last axis of every policy array)."""

    LEFT = 0
    RIGHT = 1
    UP = 2
    DOWN = 3


class CellState(IntEnum):
    """What a world model knows of a cell. Off-grid counts as OCCUPIED."""

    UNKNOWN = 0
    FREE = 1
    OCCUPIED = 2


class Outcome(IntEnum):
    """The answer of the world (central) to a real step."""

    MOVED = 0
    OBSTACLE = 1
    BLOCKED = 2


N_ACTIONS = 4
#: ``DELTAS[a] = (d_row, d_col)`` of action ``a``.
DELTAS = np.array([[0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int64)
#: ``OPPOSITE[a]`` is the action that undoes ``a``.
OPPOSITE = np.array([1, 0, 3, 2], dtype=np.int64)
ACTION_NAMES = ("LEFT", "RIGHT", "UP", "DOWN")

Cell = tuple[int, int]


_DELTA_TUPLES = tuple((int(r), int(c)) for r, c in DELTAS)


def step_cell(cell: Cell, action: int) -> Cell:
    """The cell reached from ``cell`` by ``action`` (possibly off the grid)."""
    dr, dc = _DELTA_TUPLES[action]
    return (cell[0] + dr, cell[1] + dc)


def on_grid(cell: Cell, rows: int, cols: int) -> bool:
    return 0 <= cell[0] < rows and 0 <= cell[1] < cols


def neighbour_table(rows: int, cols: int) -> np.ndarray:
    """``nbr[flat, a]``: flat index of the neighbour of cell ``flat`` by action ``a``, or -1."""
    nbr = np.full((rows * cols, N_ACTIONS), -1, dtype=np.int64)
    for r in range(rows):
        for c in range(cols):
            for a in range(N_ACTIONS):
                nr, nc = r + DELTAS[a, 0], c + DELTAS[a, 1]
                if 0 <= nr < rows and 0 <= nc < cols:
                    nbr[r * cols + c, a] = nr * cols + nc
    return nbr


def action_between(x: Cell, y: Cell) -> int:
    """The action leading from ``x`` to its neighbour ``y``; ValueError when not adjacent."""
    d = (y[0] - x[0], y[1] - x[1])
    for a in range(N_ACTIONS):
        if (int(DELTAS[a, 0]), int(DELTAS[a, 1])) == d:
            return a
    raise ValueError(f"cells {x} and {y} are not neighbours")

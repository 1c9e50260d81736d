"""Teammate sightings lower nearby unknown cells (DESIGN §5): the nearest sighting decides.

The table ``exp(-d / SPREAD_RADIUS)`` falls with the distance, so the maximum over the sightings
is the table at the nearest one; :func:`fleet.core.kernels.nearest_sighting` finds it in one pass
and must give exactly what the maximum over every sighting gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from fleet.core import kernels
from fleet.core.agents import SPREAD_PENALTY, make_agent
from fleet.core.learner import PRESETS, agent_rng


def _by_every_sighting(cells: np.ndarray, mates: list[int], cols: int,
                       table: np.ndarray) -> np.ndarray:
    near = np.zeros(cells.shape[0])
    for t in mates:
        d = np.abs(cells // cols - t // cols) + np.abs(cells % cols - t % cols)
        near = np.maximum(near, table[d])
    return np.asarray(1.0 - SPREAD_PENALTY * near)


@pytest.mark.parametrize("compiled", [True, False])
def test_nearest_sighting_is_the_brute_force_minimum(compiled: bool) -> None:
    fn = kernels.nearest_sighting if compiled else kernels.nearest_sighting.py_func
    rng = np.random.default_rng(7)
    for _ in range(50):
        cols = int(rng.integers(1, 30))
        n = cols * int(rng.integers(1, 30))
        cells = rng.integers(0, n, int(rng.integers(1, 200))).astype(np.int64)
        mates = rng.integers(0, n, int(rng.integers(1, 8))).astype(np.int64)
        want = np.min([np.abs(cells // cols - t // cols) + np.abs(cells % cols - t % cols)
                       for t in mates], axis=0)
        assert np.array_equal(fn(cells, mates, cols), want)


def test_an_agents_spread_is_the_max_over_its_sightings_bit_for_bit() -> None:
    a = make_agent(0, (23, 31), (0, 0), PRESETS["default"], agent_rng(0, 0, 0))
    rng = np.random.default_rng(3)
    cells = np.arange(a.n_cells, dtype=np.int64)
    assert np.array_equal(a._spread(cells, []), np.ones(a.n_cells))
    for k in range(1, 7):
        mates = [int(x) for x in rng.integers(0, a.n_cells, k)]
        got = a._spread(cells, mates)
        want = _by_every_sighting(cells, mates, a.cols, a._near_table)
        assert got.tobytes() == want.tobytes()

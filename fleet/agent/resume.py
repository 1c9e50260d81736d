"""What an agent checkpoint must hold to be resumed from (DESIGN §12).

:func:`check_state` validates a checkpoint's state whole before anything of it is used: the
agent's id, its seq, and the learner's state loaded into a fresh learner of the checkpoint's own
grid, array by array with exact shapes and types (no broadcasting), every value finite, cell
states and indices in range, the position on the grid and not on a known obstacle, the
generator's state accepted, the leg records rebuilt. :func:`checked_learner` returns that
learner. No non-finite value reaches a table from a file.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from fleet.agent.config import AgentConfig
from fleet.core.agents import Agent, make_agent, upgrade_state
from fleet.core.learner import LearnerConfig, agent_rng
from fleet.store.checkpoint import load_checkpoint
from fleet.wire import messages as m

_FLOAT_TABLES = ("E", "W", "w", "Q", "prio")


def _int(v: Any, what: str, low: int, high: int) -> int:
    if type(v) is not int or not low <= v <= high:
        raise ValueError(f"{what} must be a whole number in {low}..{high}, got {v!r}")
    return v


def checked_learner(state: Mapping[str, Any], agent_id: int, config: LearnerConfig) -> Agent:
    """A learner restored from ``state`` once every part of it is checked; ValueError naming
    the first thing wrong."""
    _check_header(state, agent_id)
    ls = state.get("learner")
    if not isinstance(ls, dict):
        raise ValueError("learner must be a map")
    rows, cols = _grid_shape(ls.get("shape"))
    n = rows * cols
    ls = upgrade_state(ls)
    start = _int(ls.get("start"), "learner.start", 0, n - 1)
    learner = make_agent(agent_id, (rows, cols), (start // cols, start % cols), config,
                         agent_rng(0, 0, agent_id))
    _check_tables(ls, learner)
    _check_scalars(ls, learner, cols, n)
    _check_legs(ls, n)
    try:
        learner.load_state_dict(dict(ls))
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"learner state: {exc}") from None
    return learner


def _check_header(state: Mapping[str, Any], agent_id: int) -> None:
    _int(state.get("agent_id"), "agent_id", 0, m.MAX_AGENTS - 1)
    if state["agent_id"] != agent_id:
        raise ValueError(f"it is agent {state['agent_id']}'s, not agent {agent_id}'s")
    _int(state.get("seq"), "seq", 0, m.MAX_SEQ)
    for name in ("counters", "rejections"):
        d = state.get(name)
        if not isinstance(d, dict) or not all(isinstance(k, str) and type(v) is int
                                              for k, v in d.items()):
            raise ValueError(f"{name} must map names to whole numbers")


def _grid_shape(shape: Any) -> tuple[int, int]:
    if (not isinstance(shape, list) or len(shape) != 2
            or not all(type(n) is int and 1 <= n <= m.MAX_SIDE for n in shape)):
        raise ValueError(f"learner.shape must be [rows, cols] within 1..{m.MAX_SIDE}")
    return shape[0], shape[1]


def _check_tables(ls: Mapping[str, Any], learner: Agent) -> None:
    """Every state array of this learner's type, shape and dtype; tables finite; a model of
    0, 1 and 2 only."""
    for k in learner._STATE_ARRAYS:
        want = getattr(learner, k)
        got = ls.get(k)
        if not isinstance(got, np.ndarray) or got.shape != want.shape or got.dtype != want.dtype:
            desc = (f"{got.dtype}{list(got.shape)}" if isinstance(got, np.ndarray)
                    else type(got).__name__)
            raise ValueError(f"learner.{k} must be {want.dtype}{list(want.shape)}, got {desc}")
        if k in _FLOAT_TABLES and not np.isfinite(got).all():
            raise ValueError(f"learner.{k} holds non-finite values")
    if not np.isin(ls["model"], (0, 1, 2)).all():
        raise ValueError("learner.model holds values other than 0, 1, 2")


def _check_scalars(ls: Mapping[str, Any], learner: Agent, cols: int, n: int) -> None:
    for k in learner._STATE_SCALARS:
        _int(ls.get(k), f"learner.{k}", -(1 << 62), 1 << 62)
    pos = _int(ls["pos"], "learner.pos", 0, n - 1)
    if ls["model"][pos] == 2:
        raise ValueError(f"learner.pos {(pos // cols, pos % cols)} is a known obstacle")
    _int(ls["goal"], "learner.goal", -1, n - 1)
    _int(ls["direction"], "learner.direction", 0, 1)
    _int(ls["n_free"], "learner.n_free", 0, n)
    _int(ls["legs_done"], "learner.legs_done", 0, 1 << 40)


def _check_legs(ls: Mapping[str, Any], n: int) -> None:
    """Leg records with visits of this grid (or none: an agent process keeps none); the
    first-goal snapshot of finite tables."""
    if not isinstance(ls.get("leg"), dict) or not isinstance(ls.get("completed"), list):
        raise ValueError("learner.leg and learner.completed must be leg records")
    for leg in [ls["leg"], *ls["completed"]]:
        visits = leg.get("visits") if isinstance(leg, dict) else None
        if not isinstance(visits, np.ndarray) or visits.size not in (0, n):
            raise ValueError("a leg record without visits of this grid")
    first = ls.get("first_goal")
    if first is None:
        return
    if not isinstance(first, dict):
        raise ValueError("learner.first_goal must be a map of tables")
    for k, v in first.items():
        if not isinstance(v, np.ndarray) or v.size > 4 * n or (
                v.dtype.kind == "f" and not np.isfinite(v).all()):
            raise ValueError(f"learner.first_goal.{k} is not a finite table of this grid")


def check_state(state: Mapping[str, Any], agent_id: int, config: LearnerConfig) -> None:
    """Raise ValueError unless ``state`` can be resumed from (see :func:`checked_learner`)."""
    checked_learner(state, agent_id, config)


def check_tables_finite(learner: Agent) -> None:
    """Raise ValueError when a table of ``learner`` holds a non-finite value (never written)."""
    for k in _FLOAT_TABLES:
        t = getattr(learner, k, None)
        if t is not None and not np.isfinite(t).all():
            raise ValueError(f"learner.{k} holds non-finite values")


def read_resume_state(config: AgentConfig) -> dict[str, Any] | None:
    """The checkpoint state ``config`` resumes from (None when not resuming), validated whole;
    a bad generation falls back to the previous one with a warning; none usable raises
    :class:`fleet.store.checkpoint.CheckpointError` (one line, exit 2)."""
    if not config.resume:
        return None
    assert config.checkpoint is not None
    k = config.agent_id
    ckpt, used = load_checkpoint(
        config.checkpoint, check=lambda st: check_state(st, k, config.learner),
        warn=lambda text: print(f"agent {k}: {text}", file=sys.stderr, flush=True))
    print(f"agent {k}: resuming from {used} (seq {ckpt['seq']})", flush=True)
    return ckpt

"""A conformance check for step executors, in the spirit of Gymnasium's ``check_env``.

:func:`check_executor` drives any :class:`fleet.core.driver.StepExecutor` through seeded random
walks and raises :class:`ExecutorError` naming the first rule it breaks (the rules are listed on
the protocol). A new executor (a real robot, another simulator) passes it before it meets the
driver. Pure code: the executor brings its own time.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fleet.core.driver import StepExecutor, StepResult
from fleet.core.grid import Cell, Outcome, step_cell


class ExecutorError(AssertionError):
    """An executor broke a rule of the step contract."""


@dataclass
class ExecutorReport:
    """What :func:`check_executor` saw."""

    steps: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    sim_time_s: float = 0.0
    cells: dict[int, Cell] = field(default_factory=dict)


def check_executor(executor: StepExecutor, agents: int, *, rounds: int = 10, seed: int = 0,
                   starts: Mapping[int, Cell] | None = None, step_s: float = 0.1,
                   max_advances: int = 10_000) -> ExecutorReport:
    """Walk ``agents`` robots for ``rounds`` rounds of random actions and check every answer.

    ``starts`` (where each robot stands, when known) lets the check verify that an ``OBSTACLE``
    or ``BLOCKED`` robot stays put and a ``MOVED`` one lands in a neighbour of its cell.
    """
    if agents < 1:
        raise ValueError(f"agents must be at least 1, got {agents}")
    rng = np.random.default_rng(seed)
    report = ExecutorReport(cells=dict(starts or {}))
    t = executor.sim_time_s
    if executor.advance(0.0):
        raise ExecutorError("advance(0.0) answered steps nobody submitted")
    for bad in (-1.0, float("nan")):
        try:
            executor.advance(bad)
        except ValueError:
            pass
        else:
            raise ExecutorError(f"advance({bad}) was accepted: time cannot go that way")
    try:
        executor.submit(0, 7, 1)
    except ValueError:
        pass
    else:
        raise ExecutorError("submit accepted action 7 (actions are 0..3)")
    seq = [0] * agents
    for _ in range(rounds):
        pending: dict[int, tuple[int, int]] = {}
        for k in range(agents):
            seq[k] += 1
            a = int(rng.integers(4))
            executor.submit(k, a, seq[k])
            pending[k] = (seq[k], a)
        try:
            executor.submit(0, 0, seq[0] + 1)
        except ValueError:
            pass
        else:
            raise ExecutorError("a second step of agent 0 was accepted while one is in flight")
        advances = 0
        while pending:
            got = executor.advance(0.0) or executor.advance(step_s)
            advances += 1
            now = executor.sim_time_s
            if now < t:
                raise ExecutorError(f"time went backwards: {t} -> {now}")
            t = now
            for r in got:
                _check_result(r, pending, report)
            if advances > max_advances:
                raise ExecutorError(f"steps {sorted(pending)} were never answered")
    report.sim_time_s = t
    return report


def _check_result(r: StepResult, pending: dict[int, tuple[int, int]],
                  report: ExecutorReport) -> None:
    if r.agent not in pending or pending[r.agent][0] != r.seq:
        raise ExecutorError(f"an answer to a step not in flight: agent {r.agent} seq {r.seq}")
    _, action = pending.pop(r.agent)
    if not isinstance(r.outcome, Outcome):
        raise ExecutorError(f"outcome {r.outcome!r} is not an Outcome")
    report.steps += 1
    report.outcomes[r.outcome.name] += 1
    before = report.cells.get(r.agent)
    if before is not None and not r.refused:
        if r.outcome == Outcome.MOVED:
            if r.cell != step_cell(before, action) and r.cell != before:
                raise ExecutorError(f"agent {r.agent} moved from {before} by action {action} "
                                    f"to {r.cell}, not a neighbour")
        elif r.cell != before:
            raise ExecutorError(f"agent {r.agent}'s {r.outcome.name} answer moved it from "
                                f"{before} to {r.cell}")
    report.cells[r.agent] = r.cell

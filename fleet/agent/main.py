"""``dynafleet agent``: one robot agent as its own process over Zenoh (DESIGN §1, §3-6, §10).

:class:`AgentConfig` is everything the process needs (the maze is not part of it: the agent asks
central); :func:`main` opens the zenoh session and runs an :class:`fleet.agent.node.AgentNode`
until the trials are done or SIGTERM/SIGINT, with a checkpoint and the result file at the end.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleet.agent.node import EXIT_STOPPED, AgentNode
from fleet.core.learner import PRESETS, LearnerConfig
from fleet.wire import messages as m
from fleet.wire.session import (
    CLOSE_TIMEOUT_S,
    LossSpec,
    client_config,
    exit_watchdog,
    stop_on_signals,
)


@dataclass(frozen=True)
class AgentConfig:
    """Everything one agent process needs (the maze is not part of it)."""

    agent_id: int
    trials: int
    """Legs to complete (one leg = one trial of seed2, half a trial of seed1)."""
    fleet: str = "dynafleet"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_config: Path | None = None
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    seed: int = 0
    run: int = 0
    coop_loss: LossSpec = field(default_factory=LossSpec)
    """Loss, delay and duplication of the cooperation channels (discovery and value)."""
    step_loss: float = 0.0
    """Probability of losing a step request, and independently its reply."""
    checkpoint: Path | None = None
    checkpoint_every: int = 200
    """Real steps between checkpoints (0: only at leg ends and on SIGTERM)."""
    resume: bool = False
    result: Path | None = None
    """Where the final JSON (legs and counters) is written."""
    tables: Path | None = None
    """Where the final tables (``E``, ``w``, model, first-goal snapshot) are written, in the
    experiment's ``tables/*.npz`` format (for ``dynafleet plot``)."""
    max_decisions_per_leg: int = 100_000
    step_timeout_s: float = 1.0
    backoff_min_s: float = 0.001
    backoff_max_s: float = 0.2
    progress_period_s: float = 0.25
    view_period_s: float = 0.5
    """Seconds between publications of the tables for the live view (and one at every leg
    end and at the finish); 0: at leg ends and the finish only."""
    lease_ms: int = 2000

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if not 0 <= self.agent_id < m.MAX_AGENTS:
            raise ValueError(f"agent id must be in 0..{m.MAX_AGENTS - 1}, got {self.agent_id}")
        if self.trials < 1:
            raise ValueError(f"trials must be at least 1, got {self.trials}")
        if not 0.0 <= self.step_loss < 1.0:
            raise ValueError(f"step loss must be in [0, 1), got {self.step_loss}")
        if self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        if self.resume and self.checkpoint is None:
            raise ValueError("--resume needs a checkpoint file")


def main(config: AgentConfig, stop: threading.Event | None = None,
         install_signals: bool = True) -> int:
    """Run one agent until its trials are done or SIGTERM/SIGINT. Returns the exit code."""
    import zenoh

    stop = stop_on_signals(stop, install_signals)
    conf = client_config(list(config.connect), config.zenoh_config, config.lease_ms)
    code = EXIT_STOPPED
    with zenoh.open(conf) as session:
        node = AgentNode(config, session, stop)
        try:
            if node.join():
                code = node.run()
        finally:
            # Result and checkpoint are on disk: a close stuck on a broken link must not keep
            # the process alive (the supervisor waits for the exit code).
            if install_signals:
                exit_watchdog(code, CLOSE_TIMEOUT_S)
            node.close()
    return code


def learner_config(preset: str, planning: int | None = None, merge: str | None = None,
                   share_free: bool | None = None) -> LearnerConfig:
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    cfg = PRESETS[preset]
    changes: dict[str, Any] = {}
    if planning is not None:
        changes["planning"] = planning
    if merge is not None:
        changes["merge"] = merge
    if share_free is not None:
        changes["share_free"] = share_free
    return cfg.with_(**changes) if changes else cfg


def cli_main(argv: list[str]) -> int:
    from fleet.options import (
        Parser,
        UsageError,
        non_negative_int,
        positive_float,
        positive_int,
        probability,
    )
    from fleet.wire.session import check_endpoint

    p = Parser(prog="dynafleet agent", description="One robot agent process.")
    p.add_argument("--id", type=non_negative_int, required=True, help="agent id K")
    p.add_argument("--trials", type=positive_int, required=True, help="legs to complete")
    p.add_argument("--fleet", default="dynafleet")
    p.add_argument("--router", action="append", default=None,
                   help="router endpoint (repeatable), default tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--planning", type=non_negative_int, default=None)
    p.add_argument("--merge", choices=["mirrored", "literal"], default=None)
    p.add_argument("--share-free", action="store_true", default=None)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--run", type=non_negative_int, default=0)
    p.add_argument("--loss", type=probability, default=0.0,
                   help="drop probability of the cooperation channels")
    p.add_argument("--delay", type=float, default=0.0, help="cooperation delay, seconds")
    p.add_argument("--duplicate", type=probability, default=0.0)
    p.add_argument("--step-loss", type=probability, default=0.0,
                   help="drop probability of step requests and of replies")
    p.add_argument("--checkpoint", default=None, help="checkpoint file")
    p.add_argument("--checkpoint-every", type=non_negative_int, default=200)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--result", default=None, help="final result JSON file")
    p.add_argument("--tables", default=None, help="final tables (.npz, for dynafleet plot)")
    p.add_argument("--max-decisions", type=positive_int, default=100_000)
    p.add_argument("--step-timeout", type=positive_float, default=1.0)
    a = p.parse_args(argv)
    try:
        config = AgentConfig(
            agent_id=a.id, trials=a.trials, fleet=a.fleet,
            connect=tuple(check_endpoint(e) for e in (a.router or ["tcp/127.0.0.1:7447"])),
            zenoh_config=Path(a.zenoh_config) if a.zenoh_config else None,
            learner=learner_config(a.preset, a.planning, a.merge, a.share_free),
            seed=a.seed, run=a.run,
            coop_loss=LossSpec(a.loss, a.delay, a.duplicate), step_loss=a.step_loss,
            checkpoint=Path(a.checkpoint) if a.checkpoint else None,
            checkpoint_every=a.checkpoint_every, resume=a.resume,
            result=Path(a.result) if a.result else None,
            tables=Path(a.tables) if a.tables else None, max_decisions_per_leg=a.max_decisions,
            step_timeout_s=a.step_timeout)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        return main(config)
    except ValueError as exc:  # an unusable checkpoint
        raise UsageError(str(exc)) from None

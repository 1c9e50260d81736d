"""Everything one agent process needs: :class:`AgentConfig` (DESIGN §10).

The maze is not part of it: the agent asks central. ``dynafleet agent`` derives its command-line
options from these fields, and ``dynafleet run`` writes one whole as JSON for each agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fleet.core.driver import DriveLimits
from fleet.core.learner import LearnerConfig
from fleet.wire import messages as m
from fleet.wire.session import LossSpec, NetConfig, check_endpoint

#: Seconds an agent waits for central's answer to one step query before it asks again (the
#: same seq: exactly once): central answers a grid step at once, and holds a physical one until
#: the robot has arrived, which takes seconds.
STEP_TIMEOUT_S = {"grid": 1.0, "physical": 5.0}


def step_timeout_for(executor: str) -> float:
    """The step query timeout for central's ``executor`` (grid or physical)."""
    return STEP_TIMEOUT_S[executor]


@dataclass(frozen=True)
class AgentConfig:
    """Everything one agent process needs (the maze is not part of it)."""

    agent_id: int
    """The agent's id K: it drives robot K and starts on start K of the maze."""
    trials: int
    """Legs to complete (one leg = one trial of Weiser, half a trial of Zwaan)."""
    net: NetConfig = field(default_factory=NetConfig)
    """The fleet's name and its routers."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """The learner's parameters (a preset with changes)."""
    seed: int = 0
    """Seed of the agent's generator (with run and id: the same stream in any process)."""
    run: int = 0
    """Run number, for independent runs with one seed."""
    coop_loss: LossSpec = field(default_factory=LossSpec)
    """Loss, delay and duplication of the cooperation channels (discovery and value)."""
    step_loss: float = 0.0
    """Probability of losing a step request, and independently its reply."""
    checkpoint: Path | None = None
    """Checkpoint file (tables, model, counters, seq, generator state)."""
    checkpoint_every: int = 200
    """Real steps between checkpoints (0: only at leg ends and on SIGTERM)."""
    resume: bool = False
    """Continue from the checkpoint."""
    result: Path | None = None
    """Where the final JSON (legs and counters) is written."""
    tables: Path | None = None
    """Where the final tables (E, w, model, first-goal snapshot) are written, in the
    experiment's tables/*.npz format (for dynafleet plot)."""
    limits: DriveLimits = field(default_factory=DriveLimits)
    """When a leg is given up as unfinished."""
    step_connect: tuple[str, ...] = ()
    """Central's own step endpoint (its --step-listen): the steps go there directly while it is
    connected, else through the router (DESIGN §8 "The direct step link")."""
    step_spin_us: int = 0
    """Wait for a step's reply awake for up to this long, microseconds, before sleeping (a
    sleeping thread is woken late; costs CPU while it waits: DESIGN §8)."""
    step_timeout_s: float = STEP_TIMEOUT_S["grid"]
    """Seconds to wait for central's answer to one step query (:data:`STEP_TIMEOUT_S`)."""
    backoff_min_s: float = 0.001
    """First pause before a retry, seconds (doubling up to backoff_max_s)."""
    backoff_max_s: float = 0.2
    """Longest pause between retries, seconds."""
    progress_period_s: float = 0.25
    """Seconds between progress messages."""
    view_period_s: float = 0.5
    """Seconds between publications of the tables for the live view (and one at every leg
    end and at the finish); 0: at leg ends and the finish only."""

    def __post_init__(self) -> None:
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
        if not self.learner.symmetric:
            raise ValueError("a distributed agent walks back to its start (symmetric learning); "
                             "being put back on the start by hand exists in dynafleet experiment "
                             "and in seed2's mode only")
        if not 0 <= self.step_spin_us <= 1_000_000:
            raise ValueError(f"step_spin_us must be in 0..1000000, got {self.step_spin_us}")
        for e in self.step_connect:
            check_endpoint(e)
        for name in ("step_timeout_s", "backoff_min_s", "backoff_max_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    @property
    def fleet(self) -> str:
        return self.net.fleet

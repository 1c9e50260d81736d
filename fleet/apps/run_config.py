"""One distributed run's configuration: :class:`RunConfig` (``dynafleet run``'s options).

It refers to the children's defaults (agent, central, world, network) instead of restating
them; :class:`fleet.apps.supervisor.Fleet` turns it into each child's whole configuration.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from central.config import CentralConfig, check_foxglove
from fleet.agent.config import AgentConfig
from fleet.core.driver import DriveLimits
from fleet.core.learner import PRESETS, LearnerConfig, LearnerKind, Preset
from fleet.core.traffic import TrafficChoice
from fleet.radio.serial_port import check_link
from fleet.wire import messages as m
from fleet.wire.session import (
    LossSpec,
    NetConfig,
    check_endpoint,
)
from simworld.process import WorldConfig

#: Legs an agent may be given (a run summary holds one row per leg and agent).
MAX_TRIALS = 1_000_000
#: The longest a run or a step query may be given, seconds (a week).
MAX_TIMEOUT_S = 7 * 86400.0
#: An agent's wait awake for a step's reply by default, microseconds (RunConfig.spin_us).
SPIN_US = 1000
#: How the agents' steps reach central (:attr:`RunConfig.step_link`).
StepLinkKind = Literal["direct", "router"]


@dataclass(frozen=True)
class RunConfig:
    """One distributed run on this machine."""

    maze: Path
    """Maze file (only central and the world read it)."""
    agents: int
    """Number of agent processes."""
    trials: int
    """Legs per agent (with symmetric learning: out and back count one each)."""
    out: Path
    """Output directory: results, logs, checkpoints, the journal, the children's configs."""
    executor: Literal["grid", "physical"] = "grid"
    """grid: steps answered from the maze; physical: the pybullet world through the camera."""
    loss: float = LossSpec.loss
    """Drop probability of the cooperation channels (discovery and value)."""
    delay_s: float = LossSpec.delay_s
    """Extra latency of every cooperation message, seconds."""
    duplicate: float = LossSpec.duplicate
    """Probability that a cooperation message is delivered twice."""
    step_loss: float = AgentConfig.step_loss
    """Drop probability of step requests and of their replies (exactly-once is kept)."""
    seed: int = AgentConfig.seed
    """Seed of the agents' generators (and of the world)."""
    run: int = AgentConfig.run
    """Run number, for independent runs with one seed."""
    preset: Preset = "default"
    """Learner preset: paper (the papers' algorithm) or default (dynafleet's)."""
    learner_kind: LearnerKind | None = None
    """The agents' learner: dyna-ac, dyna-q or freespace (default: the preset's)."""
    planning: int | None = None
    """Hypothetical steps per real step (default: the preset's)."""
    merge: Literal["mirrored", "literal"] | None = None
    """How received policy values are merged (default: the preset's)."""
    share_free: bool | None = None
    """Record a received transition's cells as FREE (default: the preset's)."""
    traffic: TrafficChoice = CentralConfig.traffic
    """Central's corridor reservations (DESIGN §6): none (the papers' rule), reservations,
    pibt (and pushes: central answers each step on its own, so the robot in the way of an
    older one that waits for its cell is pushed aside when it asks to move), or auto:
    reservations with the default preset, none with paper and v1."""
    step_link: StepLinkKind = "direct"
    """How the agents' steps reach central: direct (central also listens on a loopback port of
    its own and the steps go there, through the router while that is down: DESIGN §8) or
    router (every query through the router). --secure always uses the router."""
    step_spin_us: int | None = None
    """Agents wait for a step's reply awake for up to this long, microseconds, before they sleep
    (DESIGN §8); default: 1000 when the agents leave a core free (fewer agents than cores),
    else 0."""
    zenoh_config: Path | None = None
    """A zenoh JSON5 file every process merges (credentials, TLS, access control)."""
    router: str | None = None
    """Endpoint the embedded router listens on (default tcp/127.0.0.1:<free port>)."""
    external_router: bool = False
    """Connect to a running router at --router instead of embedding one."""
    fleet: str = "run"
    """Fleet name (the key prefix dynafleet/<fleet>/)."""
    checkpoint_every: int = AgentConfig.checkpoint_every
    """Real steps between an agent's checkpoints (0: only at leg ends and at exit)."""
    grace_s: float = CentralConfig.grace_s
    """A dead agent's cell is freed this long after its liveliness token went away."""
    max_decisions_per_leg: int = DriveLimits.max_decisions_per_leg
    """A leg that takes this many decisions is stopped and reported unfinished."""
    timeout_s: float | None = None
    """Stop the fleet after this many seconds (default: never)."""
    progress: bool = True
    """Show progress on the terminal."""
    json_progress: bool = False
    """Progress as JSON lines on stdout."""
    view: str | None = None
    """Serve a live web view of the fleet on HOST:PORT, e.g. 127.0.0.1:8080."""
    view_remote: bool = False
    """Allow --view on a non-loopback address."""
    lease_ms: int = NetConfig.lease_ms
    """Transport lease, ms: a hung process is declared gone after about this long."""
    image: str = WorldConfig.image
    """Physical executor: the world's camera image WxH."""
    camera_hz: float = WorldConfig.camera_hz
    """Physical executor: camera rate (simulated time)."""
    link: str = CentralConfig.link
    """Physical executor: ideal, radio (Zwaan's 1200 bit/s link) or serial:DEVICE[,baud] (its
    frames on a real serial line; then --world-radio is the robots' end of it)."""
    record: bool = False
    """Physical executor: also record the camera stream (camera/camera.mkv, frames.csv,
    camera.json), central's tracked poses (camera/poses.csv) and the commands sent
    (camera/commands.csv), and all of it with the maze, the steps, the agents' models and
    policies in one MCAP file (camera/run.mcap); dynafleet track replays either."""
    record_images: Literal["png", "jpeg"] = CentralConfig.record_images
    """Physical executor, with --record: the camera frames in camera/run.mcap as png (lossless:
    replays exactly) or jpeg (smaller)."""
    foxglove: str | None = None
    """Physical executor: serve the run's channels live to Foxglove on HOST:PORT (read-only),
    e.g. 127.0.0.1:8765."""
    foxglove_remote: bool = False
    """Allow --foxglove on a non-loopback address."""
    world_radio: str | None = WorldConfig.radio
    """Physical executor: serial:DEVICE[,baud], the world process as the robots' receivers."""
    cruise: float = CentralConfig.cruise_wheel_rad_s
    """Physical executor: cruise wheel speed, rad/s."""
    step_timeout_s: float | None = None
    """Agents' step query timeout (default: the agent's; 5 s with the physical executor)."""
    secure: bool = False
    """Every process with its own credential, access control per key and mutual TLS
    (generated into OUT/secure, DESIGN §14)."""
    max_restarts: int = 5
    """A child that dies is restarted (central from its journal, an agent from its checkpoint)
    at most this many times within restart_window_s; once more and the run stops (0: never)."""
    restart_window_s: float = 60.0
    """The window of max_restarts, seconds."""
    journal_sync: Literal["record", "group", "flush"] = CentralConfig.journal_sync
    """Central's journal: fdatasync every record (record), every 20 ms (group), or never
    (flush)."""

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if self.executor not in ("grid", "physical"):
            raise ValueError(f"executor {self.executor!r} is not available; use grid or "
                             f"physical")
        check_link(self.link)
        if not 1 <= self.agents <= m.MAX_AGENTS:
            raise ValueError(f"agents must be in 1..{m.MAX_AGENTS}, got {self.agents}")
        if not 1 <= self.trials <= MAX_TRIALS:
            raise ValueError(f"trials must be in 1..{MAX_TRIALS}, got {self.trials}")
        for name in ("seed", "run"):
            v = getattr(self, name)
            if not 0 <= v <= m.MAX_SEQ:
                raise ValueError(f"{name} must be a whole number >= 0, got {v}")
        for name in ("timeout_s", "step_timeout_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and 0.0 < v <= MAX_TIMEOUT_S):
                raise ValueError(f"{name} must be in (0, {MAX_TIMEOUT_S:g}] seconds, got {v}")
        self.learner()  # the learner's own checks (planning, merge, ...)
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if not 0.0 <= self.step_loss < 1.0:
            raise ValueError(f"step loss must be a probability in [0, 1), got {self.step_loss}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.step_link not in ("direct", "router"):
            raise ValueError(f"step_link must be direct or router, got {self.step_link!r}")
        if self.step_spin_us is not None and not 0 <= self.step_spin_us <= 1_000_000:
            raise ValueError(f"step_spin_us must be in 0..1000000, got {self.step_spin_us}")
        if self.external_router and self.router is None:
            raise ValueError("an external router needs --router ENDPOINT")
        if self.router is not None:
            check_endpoint(self.router)
        if self.secure and (self.zenoh_config is not None or self.external_router):
            raise ValueError("--secure makes every process's zenoh configuration itself; it "
                             "goes with neither --zenoh-config nor --external-router")
        if self.secure and self.router is not None and not self.router.startswith("tls/"):
            raise ValueError(f"--secure listens on TLS only: --router must be tls/HOST:PORT, "
                             f"got {self.router!r}")
        if self.foxglove is not None:
            check_foxglove(self.foxglove, self.foxglove_remote)
            if self.executor != "physical":
                raise ValueError("--foxglove serves a physical run's channels: it needs "
                                 "--executor physical")
        if not 0 <= self.max_restarts <= 1000:
            raise ValueError(f"max_restarts must be in 0..1000, got {self.max_restarts}")
        if not 1.0 <= self.restart_window_s <= 86400.0:
            raise ValueError(f"restart_window_s must be in [1, 86400], got "
                             f"{self.restart_window_s}")

    def resolved(self, cwd: Path | None = None) -> RunConfig:
        """This configuration with every path absolute, against ``cwd`` (default: the working
        directory): the children run elsewhere and must find the same files."""
        base = cwd or Path.cwd()
        zc = self.zenoh_config
        return replace(self, maze=(base / self.maze).resolve(), out=(base / self.out).resolve(),
                       zenoh_config=None if zc is None else (base / zc).resolve())

    def spin_us(self) -> int:
        """The agents' step_spin_us: the one given, else :data:`SPIN_US` when there are fewer
        agents than cores (a spinning agent then takes no core another process needs)."""
        if self.step_spin_us is not None:
            return self.step_spin_us
        return SPIN_US if self.agents < (os.cpu_count() or 1) else 0

    def learner(self) -> LearnerConfig:
        """The agents' learner: the preset with this run's changes."""
        changes = {k: v for k, v in (("planning", self.planning), ("merge", self.merge),
                                     ("share_free", self.share_free),
                                     ("learner", self.learner_kind)) if v is not None}
        return PRESETS[self.preset].with_(**changes)

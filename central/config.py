"""Everything one central process needs: :class:`CentralConfig` (DESIGN §10).

Light on purpose: ``dynafleet run`` and the supervisor build central's configuration without
loading the executor, OpenCV or zenoh.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from central import defaults
from fleet.core.learner import PRESETS, Preset
from fleet.core.traffic import TrafficChoice, TrafficMode, check_traffic_choice, resolve_traffic
from fleet.radio.serial_port import check_link
from fleet.store.journal import Sync
from fleet.wire.session import NetConfig, check_endpoint

Executor = Literal["grid", "physical"]


def check_foxglove(address: str, remote: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` of the Foxglove live server (port 0: any free one); a ValueError unless the
    host is a loopback address or ``remote`` allows another."""
    host, sep, port = address.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--foxglove {address!r}: give HOST:PORT, e.g. 127.0.0.1:8765")
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ValueError(f"--foxglove {address!r}: {host!r} is not an IP address") from None
    if not loopback and not remote:
        raise ValueError(f"--foxglove {address}: the live server binds to loopback only; add "
                         f"--foxglove-remote to serve {host}")
    return host, int(port)


@dataclass(frozen=True)
class CentralConfig:
    """Everything one central process needs."""

    maze: Path | None = None
    """Maze file of the grid executor (only central reads it); none for ``physical``."""
    net: NetConfig = field(default_factory=NetConfig)
    """The fleet's name and its routers."""
    preset: Preset = "default"
    """Learner preset of the fleet: its escape rule decides the arbitration ranks."""
    traffic: TrafficChoice = "auto"
    """Corridor reservations (DESIGN §6): none (the papers' rule: robots may meet face to face
    in a one-cell corridor), reservations (a corridor is entered only with its traffic), pibt
    (and a robot in the way of an older one that waits for its cell pushed aside when it asks to
    move: DESIGN §6 "Pushes"), or auto: reservations with the default preset, none with paper
    and v1."""
    agents: int | None = None
    """Fleet size; default: the number of starts in the maze."""
    journal: Path | None = None
    """Exactly-once journal; replayed at start when it exists (without one, a restarted
    central knows no agent and believes their checked claims)."""
    journal_sync: Sync = defaults.JOURNAL_SYNC
    """record: an answer leaves once its journal record is fdatasync-ed (survives a power cut;
    records arriving together share one sync); group: fdatasync-ed together every 20 ms (a power
    cut loses at most that); flush: handed to the operating system only (survives kill -9)."""
    grace_s: float = defaults.GRACE_S
    """A dead agent's cell is freed this long after its liveliness token went away."""
    executor: Executor = "grid"
    status_file: Path | None = None
    """Final status written here (JSON) at exit."""
    link: str = defaults.LINK
    """Physical executor: ideal, radio (Zwaan's 1200 bit/s model) or serial:DEVICE[,baud] (that
    model's frames written on a real serial line, docs/ROBOT_PROTOCOL.md)."""
    camera_hz: float | None = None
    """Physical executor: camera rate (default: the world's)."""
    cruise_wheel_rad_s: float = defaults.CRUISE_WHEEL_RAD_S
    """Physical executor: the controller's cruise wheel speed."""
    world_wait_s: float = defaults.WORLD_WAIT_S
    """Physical executor: how long to wait for the world process at start."""
    record: Path | None = None
    """Physical executor: write annotated camera frames and ``run.gif`` into this directory."""
    record_stream: bool = False
    """Physical executor, with --record: also the camera stream as a lossless video
    (camera.mkv, frames.csv, camera.json), the tracked poses (poses.csv) and the commands sent
    (commands.csv); dynafleet track replays it."""
    camera: str | None = None
    """Physical executor: frames from a camera device (/dev/video0), a video file or a folder of
    images instead of the world process (with --camera-setup)."""
    camera_setup: Path | None = None
    """The camera's setup (grid, robots, fiducials or corners, lens) as JSON; default: camera.json
    beside the video (what a recording writes)."""
    record_images: Literal["png", "jpeg"] = "png"
    """Physical executor, with --record-stream: the camera frames in run.mcap as png (lossless:
    replays exactly) or jpeg (smaller)."""
    record_run: Path | None = None
    """A run's configuration (dynafleet run's OUT/config/run.json) kept in run.mcap's metadata
    with the maze it names, so the recording alone rebuilds the run's results."""
    foxglove: str | None = None
    """Physical executor: serve the run's channels live to Foxglove on HOST:PORT (foxglove-sdk's
    WebSocket server, read-only), e.g. 127.0.0.1:8765."""
    foxglove_remote: bool = False
    """Allow --foxglove on a non-loopback address."""
    step_listen: str | None = None
    """An endpoint (tcp/HOST:PORT) where central also answers the agents' step, hello and leave
    queries itself, one hop shorter than through the router (DESIGN §8 "The direct step
    link"); an agent given it as --step-connect uses it and falls back to its router."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        check_traffic_choice(self.traffic)
        if self.executor not in ("grid", "physical"):
            raise ValueError(f"central's executor {self.executor!r} is not available here; "
                             f"use one of grid, physical")
        if self.journal_sync not in defaults.JOURNAL_SYNCS:
            raise ValueError(f"journal_sync must be record, group or flush, got "
                             f"{self.journal_sync!r}")
        if self.executor == "grid" and self.maze is None:
            raise ValueError("the grid executor needs --maze FILE")
        if self.executor == "physical" and self.agents is None:
            raise ValueError("the physical executor needs --agents N")
        check_link(self.link)
        defaults.check_cruise(self.cruise_wheel_rad_s)
        if self.foxglove is not None:
            check_foxglove(self.foxglove, self.foxglove_remote)
            if self.executor != "physical":
                raise ValueError("--foxglove serves a physical run's channels: it needs "
                                 "--executor physical")
        if self.record_images not in ("png", "jpeg"):
            raise ValueError(f"record_images must be png or jpeg, got {self.record_images!r}")
        if self.step_listen is not None:
            check_endpoint(self.step_listen)
        lo, hi = defaults.GRACE_RANGE_S
        if not lo <= self.grace_s <= hi:
            raise ValueError(f"grace_s must be in [{lo:g}, {hi:g}], got {self.grace_s}")

    @property
    def traffic_mode(self) -> TrafficMode:
        """The corridor rule in force (``auto`` resolved by the preset)."""
        return resolve_traffic(self.traffic, self.preset)

"""In-process closed loop: world + camera + central's physical layer (SPEC §7), for tests/benches.

The deployed system runs simworld and central as separate processes over zenoh; this harness
wires the same pieces together in one process, without transport, so that the physical layer can
be tested and measured deterministically: camera frames at ``camera_rate_hz`` of simulated time,
calibration from the first frame, :class:`~central.physical.tracking.Tracker`, one
:class:`~central.physical.control.HeadingPositionController` per robot, the
:class:`~central.physical.separation.SeparationGuard` and the
:class:`~central.physical.radio.RadioLink` whose deliveries are applied to the wheels at their
delivery times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from central.physical.calibration import GroundCalibration, calibrate
from central.physical.control import ControllerConfig, HeadingPositionController
from central.physical.radio import RadioLink
from central.physical.separation import SeparationGuard
from central.physical.tracking import Tracker, TrackResult
from simworld.geometry import Cell
from simworld.world import (
    CUE_HALF_WIDTH_M,
    PHYSICS_DT_S,
    PLATE_HEIGHT_M,
    ROBOT_DIAMETER_M,
    ROBOT_RADIUS_M,
    WHEEL_RADIUS_M,
    World,
    robot_hue_deg,
)


@dataclass
class LoopStats:
    """What happened during a closed-loop run."""

    frames: int = 0
    deliveries: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    min_distance_m: float = math.inf
    guard_stops: int = 0
    max_frames_lost: int = 0


class ClosedLoop:
    """Drive the robots of a :class:`World` to cell centers through camera, tracker and radio."""

    def __init__(self, world: World, camera_rate_hz: float = 30.0, ideal_link: bool = False,
                 loss_probability: float = 0.0, controller: ControllerConfig | None = None,
                 guard_margin_m: float | None = 0.04, seed: int = 0,
                 use_ground_truth: bool = False) -> None:
        if not (math.isfinite(camera_rate_hz) and camera_rate_hz > 0.0):
            raise ValueError(f"camera_rate_hz must be positive, got {camera_rate_hz}")
        self.world = world
        self.n = world.n_robots
        self.frame_period_s = 1.0 / camera_rate_hz
        self.use_ground_truth = use_ground_truth
        self.calibration: GroundCalibration = calibrate(
            world.render(), world.fiducials_ground(), intrinsics=world.camera.intrinsics)
        self.tracker = Tracker(self.calibration, [robot_hue_deg(k) for k in range(self.n)],
                               PLATE_HEIGHT_M, ROBOT_RADIUS_M,
                     CUE_HALF_WIDTH_M)
        self.controllers = [HeadingPositionController(controller) for _ in range(self.n)]
        self.link: RadioLink[tuple[float, float]] = RadioLink(
            self.n, loss_probability=loss_probability, rng=np.random.default_rng(seed),
            ideal=ideal_link)
        self.guard = (None if guard_margin_m is None else
                      SeparationGuard(ROBOT_DIAMETER_M + guard_margin_m, WHEEL_RADIUS_M))
        self.stats = LoopStats(deliveries=np.zeros(self.n, dtype=np.int64))
        self.last: TrackResult | None = None
        self.poses = np.zeros((self.n, 3))

    def set_target_cell(self, robot: int, cell: Cell) -> None:
        x, y = self.world.frame.cell_center(cell)
        self.controllers[robot].set_target(x, y)

    def arrived(self, robot: int) -> bool:
        return self.controllers[robot].arrived

    def _advance_to(self, t_s: float) -> None:
        """Step the physics to ``t_s``, applying radio deliveries at their own times."""
        for d in self.link.poll(t_s):
            dt = d.t_s - self.world.sim_time_s
            if dt >= PHYSICS_DT_S / 2.0:
                self.world.step(dt)
            self.world.set_wheel_speeds(d.robot, *d.command)
            self.stats.deliveries[d.robot] += 1
        dt = t_s - self.world.sim_time_s
        if dt >= PHYSICS_DT_S / 2.0:
            self.world.step(dt)

    def step_frame(self) -> np.ndarray:
        """One camera period: physics, then render + track + control; returns the poses used."""
        self._advance_to(self.world.sim_time_s + self.frame_period_s)
        t = self.world.sim_time_s
        truth = self.world.ground_truth()
        if self.n > 1:
            d = np.linalg.norm(truth[:, None, :2] - truth[None, :, :2], axis=2)
            d[np.diag_indices(self.n)] = np.inf
            self.stats.min_distance_m = min(self.stats.min_distance_m, float(d.min()))
        if self.use_ground_truth:
            poses = truth
        else:
            res = self.tracker.update(self.world.render())
            self.last = res
            poses = res.poses
            self.stats.max_frames_lost = max(self.stats.max_frames_lost,
                                             int(res.frames_lost.max()))
        self.poses = poses
        wheels = np.zeros((self.n, 2))
        for k, ctl in enumerate(self.controllers):
            cmd = ctl.update(poses[k], t)
            wheels[k] = (cmd.left_rad_s, cmd.right_rad_s)
        if self.guard is not None:
            wheels, stopped = self.guard.apply(poses, wheels)
            self.stats.guard_stops += int(stopped.sum())
        for k in range(self.n):
            if self.controllers[k].target is not None:
                self.link.send(k, (float(wheels[k, 0]), float(wheels[k, 1])), t)
        self.stats.frames += 1
        return poses

    def run_until_arrived(self, robots: list[int], timeout_s: float) -> bool:
        """Step frames until every robot in ``robots`` has arrived or ``timeout_s`` passes."""
        t_end = self.world.sim_time_s + timeout_s
        while self.world.sim_time_s < t_end:
            self.step_frame()
            if all(self.controllers[k].arrived for k in robots):
                return True
        return False

"""What central needs of a world: a camera to look through and wheels to drive (DESIGN §7).

Central never imports a simulator. It drives any world that offers this port: the world process
over zenoh (:class:`central.physical.zenoh_world.ZenohWorld`), an in-process pybullet world in
tests and benchmarks (:class:`simworld.world.World` has these members), and later a real camera
and radio. Times are simulated seconds of the world's clock, which central advances (lock-step);
``physics_dt_s`` is the world's time quantum: ``step`` rounds to whole multiples of it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from fleet.core.geometry import CameraInfo, GridFrame


class WorldPort(Protocol):
    """The members of a world that central's physical layer uses."""

    @property
    def n_robots(self) -> int: ...

    @property
    def grid_shape(self) -> tuple[int, int]: ...

    @property
    def frame(self) -> GridFrame: ...

    @property
    def camera(self) -> CameraInfo: ...

    @property
    def physics_dt_s(self) -> float: ...

    @property
    def sim_time_s(self) -> float: ...

    def fiducials_ground(self) -> np.ndarray:
        """Surveyed ground points ``(K, 2)`` of the fiducial discs, metres."""
        ...

    def render(self) -> np.ndarray:
        """The camera image ``(H, W, 3)`` uint8 now."""
        ...

    def step(self, dt_s: float) -> None:
        """Let ``dt_s`` of the world's time pass (rounded to whole ``physics_dt_s``)."""
        ...

    def set_wheel_speeds(self, robot: int, left_rad_s: float, right_rad_s: float) -> None: ...

    def lift(self, robot: int) -> None:
        """Take ``robot`` off the floor (its trials are done)."""
        ...

    def ground_truth(self) -> np.ndarray:
        """True poses ``(N, 3) [x_m, y_m, yaw_rad]``: statistics only, never a decision."""
        ...

"""Tracking 16 robots by color: accuracy at 320x240 and 640x480, real camera (SPEC §7, §3.3).

Robots random-walk (teleported each frame by up to 2 cm and 12 degrees, with a full random
heading every 10 frames) inside their own cells of ``two_robot.maze``; errors against ground truth.
The thresholds are what this tracker reaches (see bench/PHYSICAL_RESULTS.md); heading at 320x240
is the weak spot: a plate there is only about 9 px across.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from central.physical.calibration import calibrate
from central.physical.tracking import Tracker
from fleet.maze import load_maze
from simworld.camera_model import CameraModel
from simworld.geometry import wrap_angle
from simworld.world import CUE_HALF_WIDTH_M, PLATE_HEIGHT_M, ROBOT_RADIUS_M, World, robot_hue_deg

MAZES = Path(__file__).resolve().parent.parent / "mazes"
N = 16


def track_errors(size: tuple[int, int], real_camera: bool, frames: int,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Position errors (m), heading errors (rad) and the longest loss (frames)."""
    maze = load_maze(MAZES / "two_robot.maze")
    cm = CameraModel(rng=np.random.default_rng(seed)) if real_camera else None
    rng = np.random.default_rng(seed)
    with World(maze, N, image_size=size, camera_model=cm, seed=seed) as w:
        cal = calibrate(w.render(), w.fiducials_ground(), intrinsics=w.camera.intrinsics)
        tr = Tracker(cal, [robot_hue_deg(k) for k in range(N)], PLATE_HEIGHT_M, ROBOT_RADIUS_M,
                     CUE_HALF_WIDTH_M)
        home = w.ground_truth()[:, :2].copy()
        pose = w.ground_truth()
        pos_err: list[np.ndarray] = []
        yaw_err: list[np.ndarray] = []
        worst = 0
        for f in range(frames):
            step = rng.uniform(-0.02, 0.02, (N, 2))
            pose[:, :2] = np.clip(pose[:, :2] + step, home - 0.06, home + 0.06)
            pose[:, 2] = (rng.uniform(-np.pi, np.pi, N) if f % 10 == 0
                          else pose[:, 2] + rng.uniform(-0.2, 0.2, N))
            for k in range(N):
                w.set_pose(k, *pose[k])
            w.step(1.0 / 30.0)
            res = tr.update(w.render())
            gt = w.ground_truth()
            seen = ~res.lost
            pos_err.append(np.linalg.norm(res.poses[seen, :2] - gt[seen, :2], axis=1))
            yaw_err.append(np.abs(wrap_angle(res.poses[seen, 2] - gt[seen, 2])))
            worst = max(worst, int(res.frames_lost.max()))
            pose = gt
    return np.concatenate(pos_err), np.concatenate(yaw_err), worst


@pytest.mark.parametrize(
    "size, real_camera, pos_med_m, pos_p95_m, yaw_med_deg",
    [
        ((320, 240), False, 0.005, 0.010, 9.0),
        ((640, 480), False, 0.003, 0.006, 4.5),
        ((320, 240), True, 0.006, 0.012, 10.0),
        ((640, 480), True, 0.004, 0.008, 5.0),
    ],
)
def test_tracking_accuracy_16_robots(size, real_camera, pos_med_m, pos_p95_m,
                                     yaw_med_deg) -> None:
    pos, yaw, worst_loss = track_errors(size, real_camera, frames=30)
    assert len(pos) >= 0.95 * 30 * N  # nearly every robot seen in nearly every frame
    assert np.median(pos) < pos_med_m
    assert np.percentile(pos, 95) < pos_p95_m
    assert np.degrees(np.median(yaw)) < yaw_med_deg
    assert worst_loss <= 3


def test_tracker_flags_a_robot_that_disappears() -> None:
    maze = load_maze(MAZES / "two_robot.maze")
    with World(maze, 2, image_size=(320, 240)) as w:
        cal = calibrate(w.render(), w.fiducials_ground(), intrinsics=w.camera.intrinsics)
        tr = Tracker(cal, [robot_hue_deg(k) for k in range(2)], PLATE_HEIGHT_M, ROBOT_RADIUS_M,
                     CUE_HALF_WIDTH_M)
        first = tr.update(w.render())
        assert not first.lost.any() and (first.confidence > 0.5).all()
        w.set_pose(1, -5.0, -5.0, 0.0)  # far outside the camera's view
        w.step(1.0 / 30.0)
        res = tr.update(w.render())
        assert res.lost.tolist() == [False, True] and res.confidence[1] == 0.0
        assert np.allclose(res.poses[1], first.poses[1])  # last known pose kept
        w.set_pose(1, *w.frame.cell_center((4, 4)), 1.0)  # re-acquired by full search
        w.step(1.0 / 30.0)
        res = tr.update(w.render())
        assert not res.lost.any()
        assert np.linalg.norm(res.poses[1, :2] - w.frame.cell_center((4, 4))) < 0.01

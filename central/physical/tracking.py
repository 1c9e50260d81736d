"""Color tracking of every robot in the overhead camera image (SPEC §7, seed1 §3.3).

Each robot carries a flat top plate of its own hue with a white stripe (the heading cue) running
from the plate's center to its front rim. Per frame and per robot the :class:`Tracker`

1. thresholds the robot's hue (and a minimum saturation and brightness) in a window around the
   robot's last image position, falling back to a search of the whole image to re-acquire it;
2. takes the largest blob, rejects it if it touches the image border (the background beyond the
   floor is bright and its edges can look like anything), and fills its convex hull: the notched
   disc's hull is the whole plate;
3. maps the hull polygon to the ground at plate height (homography, then the height correction
   of :mod:`central.physical.calibration`) and takes the polygon's centroid as the position;
4. takes the pixels of the hull that are not plate colored (the cue) and points the heading from
   the plate center to their centroid, both mapped to the ground.

On the first frame the robots are found by a full search and their hues calibrated: the blobs'
measured hues are matched to the nominal palette by cyclic order (a color cast shifts hues but
keeps their order) and then followed slowly, so a real camera's cast and changing light are
absorbed. A robot not found is flagged ``lost`` and keeps its last pose with confidence 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from central.physical.calibration import GroundCalibration

#: OpenCV 8-bit hue runs 0..179 (degrees / 2).
HUE_UNITS = 180.0


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds of the color tracker (8-bit OpenCV HSV units unless the name says otherwise)."""

    #: Minimum saturation of a plate pixel (plates are fully saturated; white floor under a
    #: warm cast reads about 46, the pastel goal about 90-115).
    min_saturation: int = 140
    #: Minimum brightness of a plate pixel (noise makes dark pixels look saturated).
    min_value: int = 60
    #: Largest hue tolerance, OpenCV units (0..179); it also shrinks to stay below half the
    #: distance to the nearest other robot's hue.
    max_hue_tolerance: float = 6.0
    min_hue_tolerance: float = 2.5
    #: Half-size of the search window around the last position, in plate radii.
    window_radii: float = 3.0
    #: A blob smaller than this fraction of the expected plate area is not a plate.
    min_area_fraction: float = 0.3
    max_area_fraction: float = 2.5
    #: Weight of a new measurement in the running per-robot hue estimate.
    hue_update_rate: float = 0.05
    #: The cue must cover at least this fraction of the hull for a heading measurement.
    min_cue_fraction: float = 0.04


@dataclass(frozen=True)
class TrackResult:
    """One frame's estimates: ``poses (N, 3) [x_m, y_m, yaw_rad]`` on the ground."""

    poses: np.ndarray
    confidence: np.ndarray
    lost: np.ndarray
    frames_lost: np.ndarray
    image_px: np.ndarray


def hull_center_offset_m(plate_radius_m: float, cue_half_width_m: float) -> float:
    """How far the convex hull's centroid lies behind the plate center (toward the back).

    The cue stripe of half-width ``w`` reaches the rim at angles ``+-a``, ``sin a = w / R``;
    the hull of the remaining colored disc lacks the circular segment beyond the chord between
    those points (area ``R^2 (2a - sin 2a) / 2``, centroid ``4 R sin^3 a / (3 (2a - sin 2a))``
    from the center).
    """
    if cue_half_width_m <= 0.0:
        return 0.0
    r = plate_radius_m
    a = math.asin(cue_half_width_m / r)
    seg_area = r * r * (2 * a - math.sin(2 * a)) / 2.0
    seg_dist = 4.0 * r * math.sin(a) ** 3 / (3.0 * (2 * a - math.sin(2 * a)))
    return seg_area * seg_dist / (math.pi * r * r - seg_area)


def _circ_dist(h: np.ndarray, ref: float) -> np.ndarray:
    d = np.abs(h.astype(np.float32) - np.float32(ref)) % HUE_UNITS
    return np.minimum(d, HUE_UNITS - d)


def _circ_mean(h: np.ndarray) -> float:
    a = h.astype(np.float64) * (2.0 * math.pi / HUE_UNITS)
    m = math.atan2(float(np.sin(a).mean()), float(np.cos(a).mean()))
    return (m * HUE_UNITS / (2.0 * math.pi)) % HUE_UNITS


@dataclass
class _Blob:
    x0: int
    y0: int
    mask: np.ndarray  # bool, the blob's own pixels in the window
    area: int


class Tracker:
    """Tracks N robots by plate color; call :meth:`update` once per camera frame."""

    def __init__(self, calibration: GroundCalibration, hues_deg: Sequence[float],
                 plate_height_m: float, plate_radius_m: float,
                 cue_half_width_m: float = 0.0, config: TrackerConfig | None = None) -> None:
        if len(hues_deg) < 1:
            raise ValueError("hues_deg must name at least one robot hue")
        if not 0.0 <= plate_height_m < calibration.camera_height_m:
            raise ValueError(f"plate_height_m must be in [0, camera height), got "
                             f"{plate_height_m}")
        if not plate_radius_m > 0.0:
            raise ValueError(f"plate_radius_m must be positive, got {plate_radius_m}")
        self.cal = calibration
        self.config = config or TrackerConfig()
        self.n = len(hues_deg)
        self.nominal_hue = np.array([(h % 360.0) / 2.0 for h in hues_deg])
        self.hue = self.nominal_hue.copy()
        self.plate_height_m = float(plate_height_m)
        self.plate_radius_m = float(plate_radius_m)
        if not 0.0 <= cue_half_width_m < plate_radius_m:
            raise ValueError(f"cue_half_width_m must be in [0, plate_radius_m), got "
                             f"{cue_half_width_m}")
        self.hull_offset_m = hull_center_offset_m(plate_radius_m, cue_half_width_m)
        self._poses = np.zeros((self.n, 3))
        self._uv = np.zeros((self.n, 2))
        self._frames_lost = np.full(self.n, -1, dtype=np.int64)  # -1: never seen
        self._started = False
        self._tol = np.full(self.n, self.config.max_hue_tolerance)

    # ------------------------------------------------------------------ helpers

    def _plate_radius_px(self, uv: np.ndarray) -> np.ndarray:
        """Expected plate radius in pixels at image points ``(K, 2)``."""
        mpp = self.cal.metres_per_px(uv)
        scale = (self.cal.camera_height_m - self.plate_height_m) / self.cal.camera_height_m
        return np.asarray(self.plate_radius_m / (mpp * scale))

    def _update_tolerances(self) -> None:
        cfg = self.config
        for k in range(self.n):
            others = np.delete(self.hue, k)
            if others.size:
                gap = float(_circ_dist(others, float(self.hue[k])).min())
                self._tol[k] = min(cfg.max_hue_tolerance, max(cfg.min_hue_tolerance,
                                                              0.5 * gap - 0.5))

    def _color_mask(self, hsv: np.ndarray, hue: float, tol: float) -> np.ndarray:
        cfg = self.config
        return ((_circ_dist(hsv[:, :, 0], hue) <= tol) & (hsv[:, :, 1] >= cfg.min_saturation)
                & (hsv[:, :, 2] >= cfg.min_value))

    def _blobs(self, mask: np.ndarray, x0: int, y0: int,
               shape: tuple[int, int]) -> list[_Blob]:
        """Connected blobs of ``mask`` (a window at ``(x0, y0)``), border-touching ones dropped."""
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                               connectivity=8)
        h_img, w_img = shape
        out: list[_Blob] = []
        for i in range(1, n):
            x, y, bw, bh, area = (int(v) for v in stats[i])
            gx, gy = x0 + x, y0 + y
            if gx <= 0 or gy <= 0 or gx + bw >= w_img or gy + bh >= h_img:
                continue
            out.append(_Blob(x0 + x, y0 + y, labels[y:y + bh, x:x + bw] == i, area))
        return out

    def _plausible(self, blob: _Blob, r_px: float | None = None) -> bool:
        """Blob area within the configured range of the plate's expected image area."""
        cfg = self.config
        if r_px is None:
            h, w = blob.mask.shape
            r_px = float(self._plate_radius_px(np.array([[blob.x0 + w / 2.0,
                                                          blob.y0 + h / 2.0]]))[0])
        exp_area = math.pi * r_px**2
        return cfg.min_area_fraction * exp_area <= blob.area <= cfg.max_area_fraction * exp_area

    def _measure(self, blob: _Blob, hsv: np.ndarray, k: int,
                 r_px: float | None = None) -> tuple[np.ndarray, float, bool]:
        """Pose ``(3,)`` of robot ``k`` from its blob, a confidence, and whether yaw was seen."""
        m8 = blob.mask.astype(np.uint8)
        contours, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float32)
        hull = cv2.convexHull(pts).reshape(-1, 2)
        # Pixel-center coordinates in the full image (pixel [i, j] has center (j+.5, i+.5)).
        hull_uv = hull.astype(np.float64) + [blob.x0 + 0.5, blob.y0 + 0.5]
        hull_g = self.cal.to_ground(hull_uv, self.plate_height_m)
        mom = cv2.moments(hull_g.astype(np.float32).reshape(-1, 1, 2))
        if abs(mom["m00"]) < 1e-12:
            center_g = hull_g.mean(axis=0)
        else:
            center_g = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])
        filled = np.zeros_like(m8)
        cv2.fillConvexPoly(filled, hull.astype(np.int32), 1)
        hull_area = int(filled.sum())
        cue = (filled > 0) & ~blob.mask
        h, w = blob.mask.shape
        win = hsv[blob.y0:blob.y0 + h, blob.x0:blob.x0 + w]
        # Cue pixels are bright and unsaturated; this drops the colorless blur fringe at a rim.
        cue &= (win[:, :, 1] < self.config.min_saturation) & (win[:, :, 2] >= self.config.min_value)
        n_cue = int(cue.sum())
        if r_px is None:
            r_px = float(self._plate_radius_px(hull_uv.mean(axis=0)[None])[0])
        exp_area = math.pi * r_px**2
        conf = min(hull_area / exp_area, exp_area / max(hull_area, 1))
        yaw_seen = n_cue >= max(1, self.config.min_cue_fraction * hull_area)
        yaw = float(self._poses[k, 2])
        if yaw_seen:
            ys, xs = np.nonzero(cue)
            cue_uv = np.array([[blob.x0 + xs.mean() + 0.5, blob.y0 + ys.mean() + 0.5]])
            cue_g = self.cal.to_ground(cue_uv, self.plate_height_m)[0]
            d = cue_g - center_g
            yaw = math.atan2(float(d[1]), float(d[0]))
            # The hull lacks the rim segment across the cue's mouth: its centroid lies behind
            # the plate center by a known amount.
            center_g = center_g + self.hull_offset_m * np.array([math.cos(yaw), math.sin(yaw)])
        else:
            conf *= 0.5
        uv_c = self.cal.to_image(center_g[None], self.plate_height_m)[0]
        self._uv[k] = uv_c
        # Follow slow color changes (light, cast) with the blob's own hue.
        hues = win[:, :, 0][blob.mask]
        if hues.size:
            hm = _circ_mean(hues)
            d_h = ((hm - self.hue[k] + HUE_UNITS / 2.0) % HUE_UNITS) - HUE_UNITS / 2.0
            self.hue[k] = (self.hue[k] + self.config.hue_update_rate * d_h) % HUE_UNITS
        return np.array([center_g[0], center_g[1], yaw]), float(conf), yaw_seen

    # ------------------------------------------------------------------ first frame

    def _acquire_all(self, hsv: np.ndarray) -> None:
        """Full search for every robot with hue calibration (the first frame)."""
        cfg = self.config
        shape = (hsv.shape[0], hsv.shape[1])
        sat = (hsv[:, :, 1] >= cfg.min_saturation) & (hsv[:, :, 2] >= cfg.min_value)
        blobs = [b for b in self._blobs(sat, 0, 0, shape) if self._plausible(b)]
        hues = np.array([_circ_mean(hsv[b.y0:b.y0 + b.mask.shape[0],
                                        b.x0:b.x0 + b.mask.shape[1], 0][b.mask]) for b in blobs])
        assign: dict[int, int] = {}
        if len(blobs) == self.n and self.n > 1:
            # Cyclic order of hues is kept by a cast: try every shift, keep the closest.
            ob, on = np.argsort(hues), np.argsort(self.nominal_hue)
            best = math.inf
            for s in range(self.n):
                pairs = {int(on[i]): int(ob[(i + s) % self.n]) for i in range(self.n)}
                cost = sum(float(_circ_dist(np.array([hues[b]]), self.nominal_hue[r])[0]) ** 2
                           for r, b in pairs.items())
                if cost < best:
                    best, assign = cost, pairs
        else:
            taken: set[int] = set()
            pairs_d = sorted((float(_circ_dist(np.array([hues[b]]), self.nominal_hue[r])[0]), r, b)
                             for r in range(self.n) for b in range(len(blobs)))
            for d, r, b in pairs_d:
                if r in assign or b in taken or d > 2.0 * cfg.max_hue_tolerance:
                    continue
                assign[r] = b
                taken.add(b)
        for r, b in assign.items():
            self.hue[r] = hues[b]
        self._update_tolerances()
        for r, b in assign.items():
            pose, _, yaw_seen = self._measure(blobs[b], hsv, r)
            self._poses[r] = pose
            self._frames_lost[r] = 0

    # ------------------------------------------------------------------ per frame

    def _find(self, hsv: np.ndarray, k: int, full: bool, r_px: float) -> _Blob | None:
        shape = (hsv.shape[0], hsv.shape[1])
        if full:
            x0, y0, sub = 0, 0, hsv
        else:
            half = max(6, int(math.ceil(self.config.window_radii * r_px)))
            cu, cv_ = int(self._uv[k, 0]), int(self._uv[k, 1])
            x0, y0 = max(0, cu - half), max(0, cv_ - half)
            x1, y1 = min(shape[1], cu + half + 1), min(shape[0], cv_ + half + 1)
            if x1 <= x0 or y1 <= y0:
                return None
            sub = hsv[y0:y1, x0:x1]
        mask = self._color_mask(sub, float(self.hue[k]), float(self._tol[k]))
        blobs = [b for b in self._blobs(mask, x0, y0, shape)
                 if self._plausible(b, None if full else r_px)]
        if not blobs:
            return None
        return max(blobs, key=lambda b: b.area)

    def update(self, image_rgb: np.ndarray) -> TrackResult:
        """Track every robot in one ``(H, W, 3)`` uint8 RGB frame."""
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {image_rgb.shape} "
                             f"{image_rgb.dtype}")
        hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
        conf = np.zeros(self.n)
        if not self._started:
            self._acquire_all(hsv)
            self._started = True
            conf[self._frames_lost == 0] = 1.0
        else:
            radii = self._plate_radius_px(self._uv)
            for k in range(self.n):
                r_px: float | None = float(radii[k])
                blob = None
                if self._frames_lost[k] >= 0:
                    blob = self._find(hsv, k, full=False, r_px=float(radii[k]))
                if blob is None:
                    blob = self._find(hsv, k, full=True, r_px=float(radii[k]))
                    r_px = None
                if blob is None:
                    self._frames_lost[k] = max(1, self._frames_lost[k] + 1)
                    continue
                pose, c, _ = self._measure(blob, hsv, k, r_px)
                self._poses[k] = pose
                self._frames_lost[k] = 0
                conf[k] = c
        lost = self._frames_lost != 0
        conf[lost] = 0.0
        return TrackResult(poses=self._poses.copy(), confidence=conf, lost=lost,
                           frames_lost=np.maximum(self._frames_lost, 0),
                           image_px=self._uv.copy())

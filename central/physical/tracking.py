"""Color tracking of every robot in the overhead camera image (DESIGN §7, seed1 §3.3).

Each robot carries a flat top plate of its own hue with a white heading cue: the stripe of
half-width ``w`` from the plate's center to its front rim (:mod:`simworld.world`). Per frame and
per robot the :class:`Tracker`

1. thresholds the robot's hue (and a minimum saturation and brightness) in a window around the
   robot's last image position, falling back to a search of the whole image to re-acquire it,
   and takes the largest blob that does not touch the image border (the background beyond the
   floor is bright and its edges can look like anything);
2. fits the marker's known shape to the pixels around the blob at sub-pixel precision
   (:func:`fit_markers`, all robots in one batch): the pixel centers are mapped to the ground
   at plate height (homography, then the height correction of
   :mod:`central.physical.calibration`), where the plate is a true disc; for a candidate center
   and yaw each pixel's share of the plate-colored part (the disc without the cue) is modelled
   with one-pixel soft edges (:func:`marker_parts`), and the pixels' chroma (``max - min`` of
   R, G, B: high on the plate; low on the white cue, the floor, the grey chassis and black
   alike) is fitted by ``background + contrast * share`` in least squares.
   The fit starts from the best of a few yaws, each with the center that the blob's centroid
   implies, and refines yaw and center by Gauss-Newton steps. Whole-pixel steps of a
   thresholded cue's centroid do not limit the heading any more: every pixel on the marker's
   edges counts with its partial coverage.

On the first frame the robots are found by a full search and their hues calibrated: the blobs'
measured hues are matched to the nominal palette by cyclic order (a color cast shifts hues but
keeps their order) and then followed slowly, so a real camera's cast and changing light are
absorbed. A robot not found is flagged ``lost`` and keeps its last pose with confidence 0; a
robot whose marker fit fails keeps its last heading, with half the confidence.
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
    #: A blob smaller than this fraction of the expected plate-colored area is not a plate.
    min_area_fraction: float = 0.3
    max_area_fraction: float = 2.5
    #: Weight of a new measurement in the running per-robot hue estimate.
    hue_update_rate: float = 0.05
    #: Marker fit: pixels up to this far outside the plate's rim (image pixels) take part.
    fit_margin_px: float = 1.0
    #: Marker fit: width of the soft edge of the modelled coverage (image pixels).
    fit_edge_px: float = 1.0
    #: Marker fit: number of yaws of the coarse search, and Gauss-Newton iterations after it.
    fit_coarse_yaws: int = 8
    fit_iterations: int = 5
    #: Marker fit: also start from the best yaw turned by 90 degrees or more when it scores at
    #: least this share of the best.
    fit_second_start: float = 0.7


@dataclass(frozen=True)
class TrackResult:
    """One frame's estimates: ``poses (N, 3) [x_m, y_m, yaw_rad]`` on the ground."""

    poses: np.ndarray
    confidence: np.ndarray
    lost: np.ndarray
    frames_lost: np.ndarray
    image_px: np.ndarray


@dataclass(frozen=True)
class MarkerFit:
    """One marker's result of :func:`fit_markers` (lengths in the units of its points)."""

    yaw_rad: float
    center: np.ndarray
    #: ``b`` and ``a`` of ``obs = a + b * coverage``: the plate's contrast (positive when the
    #: fit makes sense) and the level of everything else.
    contrast: float
    background: float
    #: Root mean square residual of the observations.
    rms: float
    #: Positive contrast, finite, and the center moved less than a radius from its start.
    ok: bool


def cue_area(radius: float, half_width: float) -> float:
    """Area of the cue: the stripe ``x >= 0, |y| <= w`` inside the disc of radius ``R``."""
    w = min(max(half_width, 0.0), radius)
    r = radius
    return w * math.sqrt(max(r * r - w * w, 0.0)) + r * r * math.asin(w / r)


def plate_centroid_offset(radius: float, half_width: float) -> float:
    """How far behind the plate's center the centroid of its plate-colored part lies.

    The plate-colored part is the disc minus the cue stripe ``x >= 0, |y| <= w``, whose area is
    :func:`cue_area` and whose first moment along ``x`` is ``R^2 w - w^3 / 3``. For the
    half-disc cue (``w = R``) this is the half-disc's ``4 R / (3 pi)``.
    """
    w = min(max(half_width, 0.0), radius)
    if w == 0.0:
        return 0.0
    moment = radius * radius * w - w**3 / 3.0
    return moment / (math.pi * radius * radius - cue_area(radius, w))


def marker_parts(d: np.ndarray, yaw: np.ndarray, radius: float | np.ndarray,
                 half_width: float | np.ndarray, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Soft coverages ``(..., M)`` of points by the marker's plate-colored part and by its cue.

    ``d (..., M, 2)`` are the points relative to the candidate centers, ``yaw (...)`` the
    candidates' headings, ``radius`` and ``half_width`` scalars or arrays of ``yaw``'s shape.
    The cue is the stripe ``0 <= x``, ``|y| <= half_width`` (marker frame, ``x`` forward)
    inside the disc of ``radius``, the plate-colored part the rest of the disc. Every edge is a
    linear ramp of width ``edge`` (about one pixel: the share of a pixel that an edge crossing
    it covers goes from 0 to 1 over one pixel).
    """
    yaw = np.asarray(yaw, dtype=np.float64)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), yaw.shape)[..., None]
    w = np.broadcast_to(np.asarray(half_width, dtype=np.float64), yaw.shape)[..., None]
    inv = 1.0 / edge
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = d[..., 0] * c + d[..., 1] * s
    y = d[..., 1] * c - d[..., 0] * s
    disc = np.clip(0.5 + (r - np.hypot(d[..., 0], d[..., 1])) * inv, 0.0, 1.0)
    # A cue as wide as the plate is its whole front half: no side edges.
    w_side = np.where(w < r, w, np.inf)
    cue = (disc * np.clip(0.5 + x * inv, 0.0, 1.0)
           * np.clip(0.5 + (w_side - np.abs(y)) * inv, 0.0, 1.0))
    return np.asarray(disc - cue), np.asarray(cue)


def plate_coverage_gradient(d: np.ndarray, yaw: np.ndarray, radius: np.ndarray,
                            half_width: np.ndarray, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Plate-colored coverage ``(n, m)`` of :func:`marker_parts` and its derivatives.

    One candidate per marker: ``d (n, m, 2)`` are the points relative to the centers,
    ``yaw``, ``radius`` and ``half_width`` have shape ``(n,)``. The derivatives ``(n, 3, m)``
    are by the yaw and by the center's x and y (where a ramp is clipped, 0).
    """
    inv = 1.0 / edge
    r, w = radius[:, None], half_width[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    dx, dy = d[..., 0], d[..., 1]
    x = dx * c + dy * s
    y = dy * c - dx * s
    rho = np.maximum(np.hypot(dx, dy), 1e-9)

    def ramp(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The clipped ramp ``0.5 + u / edge`` and its slope."""
        v = 0.5 + u * inv
        return np.clip(v, 0.0, 1.0), np.where((v > 0.0) & (v < 1.0), inv, 0.0)

    disc, g_disc = ramp(r - rho)
    front, g_front = ramp(x)
    side, g_side = ramp(np.where(w < r, w, np.inf) - np.abs(y))
    g_side = -np.sign(y) * g_side  # d side / d y
    cue = front * side
    plate = disc * (1.0 - cue)
    # d plate = d disc (1 - cue) - disc (d front side + front d side), with
    # d disc = -g_disc d rho, d front = g_front d x, d side = g_side d y.
    k_rho = -g_disc * (1.0 - cue)
    k_x = -disc * g_front * side
    k_y = -disc * front * g_side
    # Yaw turns the marker frame: dx/dyaw = y, dy/dyaw = -x. Moving the center by (ex, ey)
    # moves the points by (-ex, -ey) relative to it.
    d_yaw = k_x * y - k_y * x
    d_cx = -k_rho * dx / rho - k_x * c + k_y * s
    d_cy = -k_rho * dy / rho - k_x * s - k_y * c
    return np.asarray(plate), np.stack((d_yaw, d_cx, d_cy), axis=1)


#: Largest Gauss-Newton step of :func:`fit_markers`: yaw (rad), center (units).
_MAX_STEP = np.array([0.3, 1.0, 1.0])


def fit_markers(points: np.ndarray, obs: np.ndarray, weights: np.ndarray, centroids: np.ndarray,
                radius: np.ndarray, half_width: np.ndarray, edge: float = 1.0,
                coarse_yaws: int = 8, iterations: int = 5,
                second_start: float = 0.7) -> list[MarkerFit]:
    """Center and yaw of each of ``n`` markers from its own observations, in one batch.

    Marker ``j`` is observed as ``obs[j] (m,)`` at ``points[j] (m, 2)`` where ``weights[j]`` is
    1 (0 for padding): high on its plate-colored part, low elsewhere (on the cue and the
    background alike). ``centroids[j]`` is where the plate-colored part's centroid was seen
    (e.g. its blob's), ``radius[j]`` and ``half_width[j]`` are the plate's radius and the cue's
    half-width. Use units of about one image pixel (``edge`` is a pixel's width in them).

    The model is ``obs = a + b * coverage`` (:func:`marker_parts`), ``a, b`` solved in least
    squares for any geometry. Each of ``coarse_yaws`` yaws is tried with the center the
    centroid implies (:func:`plate_centroid_offset`); Gauss-Newton iterations on
    ``(yaw, center)`` (with ``a, b`` projected out) start from the best one, and also from the
    best one at least 90 degrees away from it when that scores at least ``second_start`` times
    as well (a marker seen small can fit nearly as well turned around, and Gauss-Newton does
    not get across); the better end wins.
    """
    pts = np.asarray(points, dtype=np.float64)
    z = np.asarray(obs, dtype=np.float64)
    wt = np.asarray(weights, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 2 or z.shape != pts.shape[:2] or wt.shape != z.shape:
        raise ValueError(f"points must be (n, m, 2) with obs and weights (n, m), got "
                         f"{pts.shape}, {z.shape}, {wt.shape}")
    n = len(pts)
    if n == 0:
        return []
    r = np.asarray(radius, dtype=np.float64).reshape(n)
    hw = np.asarray(half_width, dtype=np.float64).reshape(n)
    if not (np.all(r > 0.0) and np.all(hw > 0.0) and edge > 0.0):
        raise ValueError("radius, half_width and edge must be positive")
    count = wt.sum(axis=1)
    if np.any(count < 6):
        raise ValueError("every marker needs at least 6 points of weight 1")
    if coarse_yaws < 4 or iterations < 0:
        raise ValueError(f"need coarse_yaws >= 4 and iterations >= 0, got {coarse_yaws}, "
                         f"{iterations}")

    def centered(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``a (k, ..., m)`` minus its mean over each marker's points, zero on padding."""
        w_ = wt[rows].reshape(len(rows), *([1] * (a.ndim - 2)), -1)
        mean = (a * w_).sum(axis=-1, keepdims=True) / count[rows].reshape(w_.shape[:-1] + (1,))
        return np.asarray((a - mean) * w_)

    every = np.arange(n)
    zc = centered(z, every)
    # Coarse search: the yaws, each with the center that the centroid implies.
    off = np.array([plate_centroid_offset(float(r[j]), float(hw[j])) for j in range(n)])
    yaws = np.linspace(-math.pi, math.pi, coarse_yaws, endpoint=False)
    centers = (np.asarray(centroids, dtype=np.float64).reshape(n, 1, 2)
               + off[:, None, None] * np.stack((np.cos(yaws), np.sin(yaws)), axis=1))
    cov = centered(marker_parts(pts[:, None] - centers[:, :, None],
                                np.broadcast_to(yaws, (n, coarse_yaws)), r[:, None],
                                hw[:, None], edge)[0], every)
    num = np.einsum("nkm,nm->nk", cov, zc)
    score = np.where(num > 0.0, num * num / (np.einsum("nkm,nkm->nk", cov, cov) + 1e-12), 0.0)
    best = np.argmax(score, axis=1)
    turn = np.abs((yaws[None, :] - yaws[best][:, None] + math.pi) % (2.0 * math.pi) - math.pi)
    other = np.argmax(np.where(turn >= math.pi / 2.0 - 1e-9, score, -1.0), axis=1)
    twice = score[every, other] >= second_start * score[every, best]
    rows = np.r_[every, every[twice]]  # the marker of each start
    first = np.r_[best, other[twice]]
    start = centers[rows, first]
    p = np.c_[yaws[first], start]
    ridge = 1e-6 * np.eye(3)
    for _ in range(iterations):
        plate, grad = plate_coverage_gradient(pts[rows] - p[:, None, 1:], p[:, 0], r[rows],
                                              hw[rows], edge)
        f = centered(plate, rows)
        var = np.maximum(np.einsum("km,km->k", f, f), 1e-9)
        b = np.einsum("km,km->k", f, zc[rows]) / var
        res = zc[rows] - b[:, None] * f
        jac = b[:, None, None] * centered(grad, rows)
        jac -= np.einsum("kim,km->ki", jac, f)[..., None] * (f / var[:, None])[:, None]
        jtj = np.einsum("kim,kjm->kij", jac, jac)
        jtj += ridge * (np.trace(jtj, axis1=1, axis2=2)[:, None, None] + 1e-12)
        step = np.linalg.solve(jtj, np.einsum("kim,km->ki", jac, res)[..., None])[..., 0]
        step = np.clip(step, -_MAX_STEP, _MAX_STEP)
        p = p + step
        if float(np.abs(step).max()) < 1e-4:
            break
    plate = marker_parts(pts[rows] - p[:, None, 1:], p[:, 0], r[rows], hw[rows], edge)[0]
    f = centered(plate, rows)
    var = np.maximum(np.einsum("km,km->k", f, f), 1e-9)
    num = np.einsum("km,km->k", f, zc[rows])
    explained = np.where(num > 0.0, num * num / var, 0.0)
    # The better end of each marker's starts (the first start unless the second beats it).
    pick = every.copy()
    second = np.arange(n, len(rows))
    better = explained[second] > explained[rows[second]]
    pick[rows[second[better]]] = second[better]
    p, start, plate, f = p[pick], start[pick], plate[pick], f[pick]
    b = num[pick] / var[pick]
    a = ((z - b[:, None] * plate) * wt).sum(axis=1) / count
    resid = zc - b[:, None] * f
    rms = np.sqrt(np.einsum("nm,nm->n", resid, resid) / count)
    moved = np.hypot(p[:, 1] - start[:, 0], p[:, 2] - start[:, 1])
    ok = (b > 0.0) & np.all(np.isfinite(p), axis=1) & (moved < r)
    yaw = (p[:, 0] + math.pi) % (2.0 * math.pi) - math.pi
    return [MarkerFit(yaw_rad=float(yaw[j]), center=p[j, 1:].copy(), contrast=float(b[j]),
                      background=float(a[j]), rms=float(rms[j]), ok=bool(ok[j]))
            for j in range(n)]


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
    """Tracks N robots by plate color; call :meth:`update` once per camera frame.

    ``cue_half_width_m`` is the half-width of the heading-cue stripe (up to the plate radius:
    then the cue is the plate's whole front half); 0 means no cue: positions only, headings
    are not measured.
    """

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
        if not 0.0 <= cue_half_width_m <= plate_radius_m:
            raise ValueError(f"cue_half_width_m must be in [0, plate_radius_m], got "
                             f"{cue_half_width_m}")
        self.cal = calibration
        self.config = config or TrackerConfig()
        self.n = len(hues_deg)
        self.nominal_hue = np.array([(h % 360.0) / 2.0 for h in hues_deg])
        self.hue = self.nominal_hue.copy()
        self.plate_height_m = float(plate_height_m)
        self.plate_radius_m = float(plate_radius_m)
        self.cue_half_width_m = float(cue_half_width_m)
        #: Share of the plate's disc that is plate colored (the rest is the cue).
        self.plate_fraction = 1.0 - cue_area(plate_radius_m, cue_half_width_m) / (
            math.pi * plate_radius_m**2)
        self._poses = np.zeros((self.n, 3))
        self._uv = np.zeros((self.n, 2))
        self._frames_lost = np.full(self.n, -1, dtype=np.int64)  # -1: never seen
        self._started = False
        self._tol = np.full(self.n, self.config.max_hue_tolerance)
        self._conf = np.zeros(self.n)
        self._centroid_offset_m = plate_centroid_offset(plate_radius_m, cue_half_width_m)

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
        """Blob area within the configured range of the plate-colored part's expected area."""
        cfg = self.config
        if r_px is None:
            h, w = blob.mask.shape
            r_px = float(self._plate_radius_px(np.array([[blob.x0 + w / 2.0,
                                                          blob.y0 + h / 2.0]]))[0])
        exp_area = self.plate_fraction * math.pi * r_px**2
        return cfg.min_area_fraction * exp_area <= blob.area <= cfg.max_area_fraction * exp_area

    def _measure(self, hsv: np.ndarray,
                 found: Sequence[tuple[int, _Blob, float | None]]) -> None:
        """Poses of the robots ``found`` as ``(k, blob, expected plate radius px or None)``.

        Sets each one's pose, image position, confidence and frames lost; the marker fits are
        done in one batch (:func:`fit_markers`).
        """
        if not found:
            return
        cfg = self.config
        ks = np.array([k for k, _, _ in found])
        n = len(ks)
        # The blob's centroid is the origin of the fit.
        uv0 = np.empty((n, 2))
        area = np.empty(n)
        for j, (k, blob, _) in enumerate(found):
            ys, xs = np.nonzero(blob.mask)
            uv0[j] = (blob.x0 + xs.mean() + 0.5, blob.y0 + ys.mean() + 0.5)
            area[j] = blob.area
            # Follow slow color changes (light, cast) with the blob's own hue.
            win = hsv[blob.y0:blob.y0 + blob.mask.shape[0], blob.x0:blob.x0 + blob.mask.shape[1]]
            hm = _circ_mean(win[:, :, 0][blob.mask])
            d_h = ((hm - self.hue[k] + HUE_UNITS / 2.0) % HUE_UNITS) - HUE_UNITS / 2.0
            self.hue[k] = (self.hue[k] + cfg.hue_update_rate * d_h) % HUE_UNITS
        r_px = np.array([np.nan if r is None else r for _, _, r in found], dtype=np.float64)
        unknown = np.isnan(r_px)
        if unknown.any():
            r_px[unknown] = self._plate_radius_px(uv0[unknown])
        origin = self.cal.to_ground(uv0, self.plate_height_m)
        unit = self.plate_radius_m / r_px  # metres per fit unit (about one image pixel)
        exp_area = self.plate_fraction * math.pi * r_px**2
        self._conf[ks] = np.minimum(area / exp_area, exp_area / np.maximum(area, 1.0))
        self._frames_lost[ks] = 0
        # Until a fit says better: the center lies ahead of the centroid along the last heading.
        yaw = self._poses[ks, 2]
        self._poses[ks, :2] = origin + self._centroid_offset_m * np.c_[np.cos(yaw), np.sin(yaw)]
        fitted = np.zeros(n, dtype=bool)
        if self.cue_half_width_m > 0.0:
            w_px = self.cue_half_width_m / unit
            reach = r_px + np.array([plate_centroid_offset(float(a), float(b))
                                     for a, b in zip(r_px, w_px, strict=True)]) + cfg.fit_margin_px
            half = int(math.ceil(float(reach.max()))) + 1
            h_img, w_img = hsv.shape[:2]
            grid = np.arange(-half, half + 1)
            cu, cv_ = uv0[:, 0].astype(np.int64), uv0[:, 1].astype(np.int64)
            xx, yy = np.broadcast_arrays(cu[:, None, None] + grid[None, None, :],
                                         cv_[:, None, None] + grid[None, :, None])
            inside = ((xx >= 0) & (xx < w_img) & (yy >= 0) & (yy < h_img)).reshape(n, -1)
            sub = hsv[np.clip(yy, 0, h_img - 1), np.clip(xx, 0, w_img - 1)].reshape(n, -1, 3)
            g = self.cal.to_ground(np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5],
                                   self.plate_height_m).reshape(n, -1, 2)
            pts = (g - origin[:, None]) / unit[:, None, None]
            dh = np.abs(sub[..., 0].astype(np.float32)
                        - self.hue[ks][:, None].astype(np.float32)) % HUE_UNITS
            # Pixels of another robot's plate (saturated, of another hue) take no part.
            other = ((sub[..., 1] >= cfg.min_saturation) & (sub[..., 2] >= cfg.min_value)
                     & (np.minimum(dh, HUE_UNITS - dh) > 2.0 * self._tol[ks][:, None]))
            near = ((pts[..., 0] ** 2 + pts[..., 1] ** 2 < (reach * reach)[:, None])
                    & inside & ~other)
            counts = near.sum(axis=1)
            use = counts >= 6
            if use.any():
                # Pack each robot's points to the front; keep as many columns as the most.
                order = np.argsort(~near[use], axis=1, kind="stable")[:, :int(counts.max())]
                pts_u = np.take_along_axis(pts[use], order[..., None], axis=1)
                wt_u = np.take_along_axis(near[use], order, axis=1).astype(np.float64)
                sub_u = np.take_along_axis(sub[use], order[..., None], axis=1)
                # Chroma, max - min of R, G, B: high on the plate, low on white, grey, black.
                chroma = sub_u[..., 1].astype(np.float64) * sub_u[..., 2] / 255.0
                fits = fit_markers(pts_u, chroma, wt_u, np.zeros((int(use.sum()), 2)),
                                   r_px[use], w_px[use], edge=cfg.fit_edge_px,
                                   coarse_yaws=cfg.fit_coarse_yaws, iterations=cfg.fit_iterations,
                                   second_start=cfg.fit_second_start)
                for i, fit in zip(np.flatnonzero(use), fits, strict=True):
                    if fit.ok:
                        self._poses[ks[i]] = (*(origin[i] + fit.center * unit[i]), fit.yaw_rad)
                        fitted[i] = True
        self._conf[ks[~fitted]] *= 0.5  # heading not measured: the last one is kept
        self._uv[ks] = self.cal.to_image(self._poses[ks, :2], self.plate_height_m)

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
        self._measure(hsv, [(r, blobs[b], None) for r, b in sorted(assign.items())])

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
        self._conf[:] = 0.0
        if not self._started:
            self._acquire_all(hsv)
            self._started = True
            self._conf[self._frames_lost == 0] = 1.0
        else:
            radii = self._plate_radius_px(self._uv)
            found: list[tuple[int, _Blob, float | None]] = []
            for k in range(self.n):
                blob = None
                if self._frames_lost[k] >= 0:
                    blob = self._find(hsv, k, full=False, r_px=float(radii[k]))
                    if blob is not None:
                        found.append((k, blob, float(radii[k])))
                        continue
                blob = self._find(hsv, k, full=True, r_px=float(radii[k]))
                if blob is None:
                    self._frames_lost[k] = max(1, self._frames_lost[k] + 1)
                else:
                    found.append((k, blob, None))
            self._measure(hsv, found)
        lost = self._frames_lost != 0
        conf = np.where(lost, 0.0, self._conf)
        return TrackResult(poses=self._poses.copy(), confidence=conf, lost=lost,
                           frames_lost=np.maximum(self._frames_lost, 0),
                           image_px=self._uv.copy())

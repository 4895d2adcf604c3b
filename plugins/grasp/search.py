"""The detection search space of thesis sec. 2.3 (parameters of the original code, FACTS.md).

Candidates: opening-axis angles 15..180 deg by 15 deg, centres on a 10 px grid inside the object's
padded bounding box, openings and jaw sizes 10..90 px by 10 with opening >= jaw, the opening within the
gripper's limits in metres (converted with the depth at the centre), and at least half of the rectangle
on the object. The object is found by background subtraction: pixels differing by more than 100 from
the background image, largest blob, bounding box padded by 20 px. Without a background image it is what
stands on the table: the table plane is fitted to the depth image by RANSAC (a plane seen by a pinhole
camera has an inverse depth linear in the pixel coordinates, so no intrinsics are needed), and the object
is the largest blob of pixels more than 1 cm nearer to the camera than that plane.

Coverage of each candidate is counted exactly on the mask rotated once per angle, with an integral
image: an oriented rectangle becomes an axis-aligned box there.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from dlrobo.errors import BadInputError

OFFLINE_SPAN = (0.0, 0.08)  # openings (m) searched offline (datasets, evaluation): the PR2's gripper, as in the thesis
ANGLES_DEG = tuple(range(15, 181, 15))
SIZES_PX = tuple(range(10, 91, 10))
STRIDE_PX = 10
BACKGROUND_THRESHOLD = 100
PADDING_PX = 20
MIN_OBJECT_FRACTION = 0.5
TABLE_INLIER_M = 0.005  # RANSAC: a pixel within 5 mm of the plane's depth lies on the table
ABOVE_TABLE_M = 0.01  # without a background, object pixels are this much nearer than the table


@dataclass(frozen=True)
class ObjectMask:
    mask: np.ndarray  # (H, W) bool, the largest blob that differs from the background
    box: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), padded and clipped to the image


def object_mask(
    rgb: np.ndarray, background: np.ndarray | None, depth_m: np.ndarray | None = None,
    background_depth_m: np.ndarray | None = None,
) -> ObjectMask:  # fmt: skip
    """Background subtraction, or without a background image what stands above the table plane. With the
    background's depth too (a robot's empty-table frame), a pixel also belongs to the object where it is
    more than ABOVE_TABLE_M nearer than the background, so an object the table's colour is still found."""
    h, w = rgb.shape[:2]
    if background is not None:
        if background.shape != rgb.shape:
            raise BadInputError(f"background {background.shape} does not match the image {rgb.shape}")
        absolute = cv2.absdiff(rgb, background).astype(np.uint16)  # exact |a - b|, 5x faster than int32 numpy
        diff = absolute[..., 0] + absolute[..., 1] + absolute[..., 2] > BACKGROUND_THRESHOLD  # not .sum(2): slow
        if depth_m is not None and background_depth_m is not None:
            if background_depth_m.shape != depth_m.shape:
                raise BadInputError(f"background depth {background_depth_m.shape} does not match {depth_m.shape}")
            with np.errstate(invalid="ignore"):
                diff |= depth_m < background_depth_m - ABOVE_TABLE_M  # NaN on either side: False
    elif depth_m is not None:
        valid = np.isfinite(depth_m) & (depth_m > 0)
        diff = valid & (depth_m < table_depth(depth_m) - ABOVE_TABLE_M)
    else:
        raise BadInputError("need a background image or a depth image to find the object")
    count, labels, stats, _ = cv2.connectedComponentsWithStats(diff.astype(np.uint8), connectivity=8)
    if count <= 1:
        raise BadInputError("no object found: nothing differs from the background")
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, bw, bh = (int(v) for v in stats[biggest, :4])
    box = (max(0, x - PADDING_PX), max(0, y - PADDING_PX), min(w, x + bw + PADDING_PX), min(h, y + bh + PADDING_PX))
    return ObjectMask(labels == biggest, box)


def table_depth(depth_m: np.ndarray, seed: int = 0) -> np.ndarray:
    """(H, W) depth of the dominant plane (the table) at every pixel, fitted by RANSAC to the valid depth:
    1 / z = a u + b v + c for a plane seen by a pinhole camera; the inlier band is 5 mm at the median depth."""
    from sklearn.linear_model import LinearRegression, RANSACRegressor  # noqa: PLC0415

    h, w = depth_m.shape
    v, u = np.mgrid[0:h:4, 0:w:4]
    z = depth_m[v, u]
    ok = np.isfinite(z) & (z > 0)
    if ok.sum() < 100:
        raise BadInputError("too few valid depth pixels to find the table plane; give a background image")
    uv = np.stack([u[ok], v[ok]], axis=1).astype(np.float64)
    z_med = float(np.median(z[ok]))
    ransac = RANSACRegressor(
        LinearRegression(), residual_threshold=TABLE_INLIER_M / z_med**2, max_trials=200, random_state=seed
    )
    ransac.fit(uv, 1.0 / z[ok])
    vv, uu = np.mgrid[0:h, 0:w]
    inverse = ransac.predict(np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)).reshape(h, w)
    with np.errstate(divide="ignore"):
        return np.where(inverse > 0, 1.0 / inverse, np.inf)


def _rotation(angle_rad: float, centre: tuple[float, float]) -> np.ndarray:
    """Affine map taking image coordinates to a frame whose x runs along the opening axis at `angle`."""
    return cv2.getRotationMatrix2D(centre, np.rad2deg(angle_rad), 1.0)


@numba.njit(cache=True)
def _admissible(integral, rx, ry, depth, sizes, focal_px, lo, hi):
    """(size, centre) indices, size-major, of the candidates at one angle whose opening fits the span
    [lo, hi] m at the centre's depth and whose rectangle (centre rx, ry in the rotated frame, where it is
    axis-aligned) is at least MIN_OBJECT_FRACTION on the object: counted on the rotated mask's integral
    image, the box's edges rounded half to even and clipped to the image."""
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    size_of = np.empty(len(sizes) * len(rx), np.int64)
    centre_of = np.empty_like(size_of)
    n = 0
    for s in range(len(sizes)):
        opening, jaw = sizes[s, 0], sizes[s, 1]
        for c in range(len(rx)):
            opening_m = opening * np.float64(depth[c]) / focal_px
            if not (opening_m >= lo and opening_m <= hi):
                continue
            ax0 = min(max(int(np.rint(rx[c] - opening / 2)), 0), w)
            ax1 = min(max(int(np.rint(rx[c] + opening / 2)), 0), w)
            ay0 = min(max(int(np.rint(ry[c] - jaw / 2)), 0), h)
            ay1 = min(max(int(np.rint(ry[c] + jaw / 2)), 0), h)
            inside = integral[ay1, ax1] - integral[ay0, ax1] - integral[ay1, ax0] + integral[ay0, ax0]
            if inside >= MIN_OBJECT_FRACTION * opening * jaw:
                size_of[n], centre_of[n] = s, c
                n += 1
    return size_of[:n], centre_of[:n]


def candidates(obj: ObjectMask, depth_m: np.ndarray, focal_px: float,
               span: tuple[float, float] = OFFLINE_SPAN) -> np.ndarray:  # fmt: skip
    """(K, 5) float32 rows (cx, cy, angle_rad, opening_px, jaw_px) of every admissible candidate. `span`:
    the (smallest, largest) opening in metres, a robot's gripper setting's (dlrobo_grasp.robot.settings_of)."""
    lo, hi = (float(v) for v in span)
    if not 0.0 <= lo < hi:
        raise BadInputError(f"a gripper span must be 0 <= smallest < largest opening, got {span}")
    x0, y0, x1, y1 = obj.box
    xs = np.arange(x0, x1, STRIDE_PX) + 0.5
    ys = np.arange(y0, y1, STRIDE_PX) + 0.5
    cx, cy = np.meshgrid(xs, ys)
    cx, cy = cx.ravel(), cy.ravel()
    depth = depth_m[cy.astype(int), cx.astype(int)]
    ok_depth = np.isfinite(depth) & (depth > 0)
    cx, cy, depth = cx[ok_depth], cy[ok_depth], depth[ok_depth]
    sizes = np.array([(o, j) for o in SIZES_PX for j in SIZES_PX if o >= j], dtype=np.float64)
    h, w = obj.mask.shape
    centre = (w / 2.0, h / 2.0)
    mask = obj.mask.astype(np.uint8)
    rows = []
    for angle_deg in ANGLES_DEG:
        angle = np.deg2rad(angle_deg) % np.pi
        m = _rotation(angle, centre)  # rotating by +angle maps the opening axis onto +x
        rotated = cv2.warpAffine(mask, m, (w, h), flags=cv2.INTER_NEAREST)
        integral = cv2.integral(rotated)  # (h + 1, w + 1) int32: at most h * w
        rx = m[0, 0] * cx + m[0, 1] * cy + m[0, 2]
        ry = m[1, 0] * cx + m[1, 1] * cy + m[1, 2]
        size_of, centre_of = _admissible(integral, rx, ry, depth, sizes, float(focal_px), lo, hi)
        n = len(size_of)
        if n:
            rows.append(
                np.stack([cx[centre_of], cy[centre_of], np.full(n, angle), sizes[size_of, 0], sizes[size_of, 1]], 1)
            )
    if not rows:
        raise BadInputError(f"no candidate rectangle fits the gripper span {lo:.3f}-{hi:.3f} m on this object")
    return np.concatenate(rows).astype(np.float32)

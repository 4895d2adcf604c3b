"""Rectangle features of thesis sec. 2.4: gripper-aligned 24x24 patches with 7 channels and masks.

A rectangle (centre c, opening axis at angle theta, opening o, jaw j) is seen through a sampling lattice
that is rotated with its opening axis and rescaled so that the longer side spans 24 lattice pixels:
lattice point (a, b) is the image point (a + 1/2) s e + (b + 1/2) s n, with s = max(o, j) / 24 pixels
per lattice pixel, e = (cos theta, sin theta), n = (-sin theta, cos theta). The patch is the 24x24
window of the lattice whose centre is nearest c (within s / 2), so every rectangle of one (theta, s)
shares one lattice: this is what lets `dlrobo_grasp.fast` compute a frame's candidates together with
the very same numbers as this per-rectangle definition. The aspect ratio is kept: the shorter side
spans round(24 * min / max) lattice pixels, centred, and the rest is masked (sec. 2.4.2).

Channels: Y/255, U/128, V/128 (YUV colour, bilinear), depth (mm, bilinear; masked where missing),
whitened per patch over its visible pixels with a minimum deviation of 10 mm (sec. 2.4.1), and the x,
y, z surface normals computed on the aligned lattice by central differences (masked where a neighbour
is missing). Depth outliers (flying pixels more than 40 mm from their 5x5 median) are removed once per
frame. Mask-based scaling (eqs. 2.4-2.5): each modality's inputs are multiplied by
Psi_r = 1 / (visible fraction of r), capped at 1 / 0.6 as in the original code.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dlrobo.errors import BadInputError
from dlrobo_grasp.rectangles import GraspRectangle

PATCH = 24
CHANNELS = ("depth", "Y", "U", "V", "normal_x", "normal_y", "normal_z")
MODALITY_OF_CHANNEL = np.array([0, 1, 1, 1, 2, 2, 2])  # depth, colour, normals
MODALITIES = ("depth", "colour", "normals")
MIN_DEPTH_STD_MM = 10.0
MIN_VISIBLE_FRACTION = 0.6
FLYING_PIXEL_MM = 40.0


@dataclass(frozen=True)
class RectangleFeatures:
    values: np.ndarray  # (7, 24, 24) float32, 0 where masked
    mask: np.ndarray  # (7, 24, 24) bool, True where the input is present

    def scaling(self) -> np.ndarray:
        """(7, 24, 24) psi of eqs. 2.4-2.5: 1 / max(visible fraction of the unit's modality, 0.6)."""
        psi = np.ones(self.mask.shape, np.float32)
        for r in range(len(MODALITIES)):
            channels = r == MODALITY_OF_CHANNEL
            fraction = float(self.mask[channels].mean())
            psi[channels] = 1.0 / max(fraction, MIN_VISIBLE_FRACTION)
        return psi

    def scaled(self) -> np.ndarray:
        """x' = psi * x, the network's input (eq. 2.5)."""
        return self.values * self.scaling()


@dataclass(frozen=True)
class Frame:
    """A frame made ready for sampling: YUV/(255, 128, 128) and depth in mm (NaN = none), float32."""

    yuv: np.ndarray  # (H, W, 3)
    depth_mm: np.ndarray  # (H, W)
    focal_px: float


def prepare_frame(rgb: np.ndarray, depth_m: np.ndarray, focal_px: float) -> Frame:
    yuv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV).astype(np.float32)
    yuv *= np.array([1 / 255, 1 / 128, 1 / 128], np.float32)
    depth = np.asarray(depth_m, np.float32) * 1000.0
    depth[~(depth > 0)] = np.nan  # also NaN
    median = cv2.medianBlur(np.nan_to_num(depth, nan=0.0), 5)
    depth[np.abs(depth - median) > FLYING_PIXEL_MM] = np.nan
    return Frame(yuv, depth, float(focal_px))


def lattice_step(opening: float, jaw: float) -> float:
    return max(opening, jaw) / PATCH


def lattice_centre(cx, cy, angle, step) -> tuple[np.ndarray, np.ndarray]:
    """Integer lattice indices (a_c, b_c) of the window centre nearest each rectangle centre."""
    ca, sa = np.cos(angle), np.sin(angle)
    a = np.rint((cx * ca + cy * sa) / step).astype(np.int64)
    b = np.rint((-cx * sa + cy * ca) / step).astype(np.int64)
    return a, b


def lattice_to_image(a, b, cos_a, sin_a, step) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap coordinates (float32, pixel centres at integers) of lattice coordinates a, b (lattice
    indices + 1/2, float64; the other arguments broadcast with them)."""
    map_x = (a * cos_a - b * sin_a) * step - 0.5
    map_y = (a * sin_a + b * cos_a) * step - 0.5
    return map_x.astype(np.float32), map_y.astype(np.float32)


def remap(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image, NaN outside it."""
    nan = (float("nan"),) * 4
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=nan)


def sample_lattice(frame: Frame, angle: float, step: float, a0: int, b0: int, width: int, height: int):
    """Lattice points a0..a0+width-1, b0..b0+height-1 of (angle, step): (yuv (h, w, 3), depth (h, w))."""
    a = np.arange(a0, a0 + width, dtype=np.float64) + 0.5
    b = np.arange(b0, b0 + height, dtype=np.float64) + 0.5
    map_x, map_y = lattice_to_image(a[None, :], b[:, None], np.cos(angle), np.sin(angle), step)
    return remap(frame.yuv, map_x, map_y), remap(frame.depth_mm, map_x, map_y)


def surface_normals(centre, left, right, up, down, mm_per_px) -> tuple[np.ndarray, np.ndarray]:
    """(3, ...) unit normals by central differences of lattice depths (mm; `left` is the depth one lattice
    pixel back along the opening axis, `up` one back across it) and their mask; x along the opening
    axis, z towards the camera; mm_per_px = step * centre depth / focal."""
    dzdu = (right - left) * 0.5
    dzdv = (down - up) * 0.5
    nx, ny = -dzdu / mm_per_px, -dzdv / mm_per_px
    norm = np.sqrt(nx * nx + ny * ny + 1.0)
    n = np.stack([nx / norm, ny / norm, 1.0 / norm])
    ok = np.isfinite(n).all(axis=0)
    return np.where(ok, n, 0.0).astype(np.float32), ok


def lattice_normals(depth: np.ndarray, step: float, focal_px: float) -> tuple[np.ndarray, np.ndarray]:
    """surface_normals of the inner (h-2, w-2) points of a lattice depth image (h, w) in mm."""
    centre = depth[1:-1, 1:-1]
    mm_per_px = np.float32(step / focal_px) * centre
    return surface_normals(centre, depth[1:-1, :-2], depth[1:-1, 2:], depth[:-2, 1:-1], depth[2:, 1:-1], mm_per_px)


def bands(openings: np.ndarray, jaws: np.ndarray) -> np.ndarray:
    """(K, 4) int rows (x0, w, y0, h): each rectangle's columns and rows inside its 24x24 patch (the aspect
    ratio kept, centred)."""
    o, j = np.asarray(openings, np.float64), np.asarray(jaws, np.float64)
    longest = np.maximum(o, j)
    w = np.maximum(1, np.rint(PATCH * o / longest)).astype(np.int64)
    h = np.maximum(1, np.rint(PATCH * j / longest)).astype(np.int64)
    return np.stack([(PATCH - w) // 2, w, (PATCH - h) // 2, h], axis=1)


def features_at(frame: Frame, cx: float, cy: float, angle: float, opening: float, jaw: float) -> RectangleFeatures:
    """The 7-channel masked 24x24 features of one rectangle (the per-rectangle reference definition)."""
    if opening < 1 or jaw < 1:
        raise BadInputError("a grasp rectangle must be at least one pixel in each direction")
    step = lattice_step(opening, jaw)
    a_c, b_c = lattice_centre(np.array([cx]), np.array([cy]), angle, step)
    half = PATCH // 2
    yuv, depth = sample_lattice(
        frame, angle, step, int(a_c[0]) - half - 1, int(b_c[0]) - half - 1, PATCH + 2, PATCH + 2
    )
    normals, normal_ok = lattice_normals(depth, step, frame.focal_px)
    yuv, depth = yuv[1:-1, 1:-1], depth[1:-1, 1:-1]
    x0, w, y0, h = (int(v) for v in bands([opening], [jaw])[0])
    in_band = np.zeros((PATCH, PATCH), bool)
    in_band[y0 : y0 + h, x0 : x0 + w] = True
    inside = np.isfinite(yuv).all(axis=2) & in_band
    valid = np.isfinite(depth) & inside
    values = np.zeros((7, PATCH, PATCH), np.float32)
    mask = np.zeros((7, PATCH, PATCH), bool)
    values[1:4] = np.where(inside, np.nan_to_num(yuv).transpose(2, 0, 1), 0.0)
    mask[1:4] = inside
    if valid.any():
        d = depth[valid].astype(np.float64)
        mean, std = d.mean(), max(float(d.std()), MIN_DEPTH_STD_MM)
        values[0] = np.where(valid, (np.nan_to_num(depth) - mean) / std, 0.0)
        mask[0] = valid
        normal_mask = normal_ok & valid
        values[4:7] = np.where(normal_mask, normals, 0.0)
        mask[4:7] = normal_mask
    return RectangleFeatures(values, mask)


def rectangle_features(
    rgb: np.ndarray, depth_m: np.ndarray, rect: GraspRectangle, focal_px: float, frame: Frame | None = None
) -> RectangleFeatures:
    """The features of one rectangle in an RGB-D frame (depth in metres, NaN = none)."""
    frame = frame if frame is not None else prepare_frame(rgb, depth_m, focal_px)
    cx, cy = rect.center
    return features_at(frame, float(cx), float(cy), rect.angle, rect.opening, rect.jaw)

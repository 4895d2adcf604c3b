"""Two-stage cascaded grasp detection (thesis sec. 2.3): the small network scores every candidate, the
large one re-ranks the top 100, and the best rectangle wins (eq. 2.1).

Inputs are normalised as the original code does (per-feature means dropped, each channel divided by the
standard deviation of all its features), masked inputs stay zero, then mask-based scaling gives
x' = psi * x. Both stages score through `dlrobo_grasp.fast` (a frame's candidates together); `featurize`
and `fast.score_reference` are the per-rectangle definition they are checked against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dlrobo.errors import BadInputError
from dlrobo_grasp.fast import score_two_stage
from dlrobo_grasp.features import MODALITY_OF_CHANNEL, PATCH, features_at, prepare_frame
from dlrobo_grasp.network import GraspNetwork
from dlrobo_grasp.rectangles import GraspRectangle

TOP_CANDIDATES = 100
UNIT_MODALITY = torch.tensor(np.repeat(MODALITY_OF_CHANNEL, PATCH * PATCH))


@dataclass(frozen=True)
class InputScaler:
    mean: np.ndarray  # (7 * 24 * 24,) per feature, over the cases where it is present
    channel_std: np.ndarray  # (7,)

    @classmethod
    def fit(cls, values: np.ndarray, masks: np.ndarray) -> InputScaler:
        """values, masks: (M, 7, 24, 24)."""
        present = masks.sum(axis=0)
        mean = np.where(present > 0, (values * masks).sum(axis=0) / np.maximum(present, 1), 0.0)
        centred = (values - mean) * masks
        std = np.array([np.sqrt((centred[:, c] ** 2).sum() / max(masks[:, c].sum(), 1)) for c in range(7)])
        return cls(mean.reshape(-1).astype(np.float32), np.maximum(std, 1e-6).astype(np.float32))

    def __call__(self, values: np.ndarray, masks: np.ndarray) -> np.ndarray:
        m = values.shape[0]
        x = (values.reshape(m, -1) - self.mean) * masks.reshape(m, -1)
        return (x.reshape(m, 7, -1) / self.channel_std[None, :, None]).reshape(m, -1).astype(np.float32)


def featurize(rgb: np.ndarray, depth_m: np.ndarray, rows: np.ndarray, focal_px: float):
    """(values, masks, psi), each (K, 7, 24, 24), of candidate rows (cx, cy, angle, opening, jaw)."""
    frame = prepare_frame(rgb, depth_m, focal_px)
    feats = [features_at(frame, *(float(v) for v in r)) for r in rows]
    return (
        np.stack([f.values for f in feats]),
        np.stack([f.mask for f in feats]),
        np.stack([f.scaling() for f in feats]),
    )


@dataclass(frozen=True)
class Detection:
    rectangle: GraspRectangle
    probability: float
    first_pass: np.ndarray  # small-network probability of every candidate
    reranked: np.ndarray  # indices of the candidates the large network re-scored
    second_pass: np.ndarray | None = None  # the large network's probability of each of them


def detect_two_stage(
    small: GraspNetwork,
    large: GraspNetwork,
    scaler: InputScaler,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    rows: np.ndarray,
    focal_px: float,
    top: int = TOP_CANDIDATES,
) -> Detection:
    if len(rows) == 0:
        raise BadInputError("no candidate rectangles to score")
    first, keep, second = score_two_stage(small, large, scaler, prepare_frame(rgb, depth_m, focal_px), rows, top)
    best = int(keep[int(np.argmax(second))])
    return Detection(GraspRectangle.from_center(*rows[best]), float(second.max()), first, keep, second)


def plate_score_maps(
    rows: np.ndarray, scores: np.ndarray, shape: tuple[int, int], radius_px: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 2.10: (left, right) (H, W) maps holding at each pixel the highest score of a candidate whose
    left (right) gripper plate is centred within `radius_px` of it, 0 where none is. The plates are the
    ends of the opening axis, c -/+ (opening / 2) e; "left" is the one with the smaller image x."""
    import cv2  # noqa: PLC0415

    rows = np.asarray(rows, np.float64)
    axis = np.stack([np.cos(rows[:, 2]), np.sin(rows[:, 2])], 1) * (rows[:, 3:4] / 2)
    ends = rows[:, None, :2] + np.array([-1.0, 1.0])[None, :, None] * axis[:, None, :]  # (K, 2 ends, xy)
    right_first = (ends[:, 0, 0] > ends[:, 1, 0]) | ((ends[:, 0, 0] == ends[:, 1, 0]) & (ends[:, 0, 1] > ends[:, 1, 1]))
    ends[right_first] = ends[right_first, ::-1]
    h, w = shape
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    maps = []
    for side in (0, 1):
        x, y = np.rint(ends[:, side, 0]).astype(int), np.rint(ends[:, side, 1]).astype(int)
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        peak = np.zeros((h, w), np.float32)
        np.maximum.at(peak, (y[inside], x[inside]), np.asarray(scores, np.float32)[inside])
        maps.append(cv2.dilate(peak, kernel))
    return maps[0], maps[1]

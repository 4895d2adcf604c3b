"""Grasp detectors as plug-ins: the entry-point group `dlrobo.grasp_detectors`.

A detector is a class with `load(path)` (its trained model; None: the one it ships) and
`detect(query) -> Ranked`. It gets what the thesis's search gets (the frame, the focal length, the
object's mask, and the search space's candidate rectangles, which already carry the gripper's opening
range) and returns rectangles best first, so `grasp run` falls through to the next one when the robot
cannot reach the first. First-party entries: `lenz2016` (the thesis's two-stage cascade) and
`grconvnet` (a generative residual network, `dlrobo_grasp.grconvnet`). A third-party package adds its
own under the same group and `--detector NAME` picks it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.plugins import load_extension
from dlrobo_grasp.rectangles import GraspRectangle

GROUP = "dlrobo.grasp_detectors"
DEFAULT = "lenz2016"
MODELS = Path(__file__).resolve().parent / "models"


@dataclass(frozen=True)
class GraspQuery:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) metres, NaN where missing
    focal_px: float
    rows: np.ndarray | None  # (K, 5) the search space's candidates (cx, cy, angle, opening, jaw), px
    mask: np.ndarray | None = None  # (H, W) bool: the object the search found
    span_m: tuple[float, float] | None = None  # the gripper's (smallest, largest) opening, where rows is None

    def opening_range(self) -> tuple[float, float]:
        """The smallest and largest opening (px) the gripper allows on this frame: the candidates' range, or
        without candidates the span at the object's median depth."""
        if self.rows is not None and len(self.rows):
            return float(self.rows[:, 3].min()), float(self.rows[:, 3].max())
        if self.span_m is None:
            raise BadInputError("a grasp query needs the search's candidates or the gripper's span")
        seen = self.depth[self.mask] if self.mask is not None and self.mask.any() else self.depth
        z = float(np.nanmedian(seen)) if np.isfinite(seen).any() else float("nan")
        if not np.isfinite(z) or z <= 0:
            raise BadInputError("no valid depth on the object to size the gripper's opening in pixels")
        return max(1.0, self.span_m[0] * self.focal_px / z), self.span_m[1] * self.focal_px / z


@dataclass(frozen=True)
class Ranked:
    rectangles: list[GraspRectangle]  # best first
    scores: np.ndarray  # each one's score (probability or quality), in [0, 1]
    detail: Any = None  # the detector's own account (the cascade's Detection, for its score map)

    @property
    def rectangle(self) -> GraspRectangle:
        return self.rectangles[0]

    @property
    def probability(self) -> float:
        return float(self.scores[0])


class GraspDetector(Protocol):
    name: ClassVar[str]
    model_path: Path

    @classmethod
    def load(cls, path: Path | None = None) -> GraspDetector: ...

    def detect(self, query: GraspQuery) -> Ranked: ...


def load_detector(name: str = DEFAULT, model: Path | None = None) -> GraspDetector:
    """The installed detector `name` with its model (None: the one it ships)."""
    cls = load_extension(GROUP, name, what="grasp detector")
    if not (isinstance(cls, type) and callable(getattr(cls, "load", None)) and callable(getattr(cls, "detect", None))):
        raise BadInputError(f"grasp detector {name!r} must name a class with load(path) and detect(query)")
    detector = cls.load(model)
    detector.name = name
    return detector


class Lenz2016:
    """The thesis's detector (sec. 2.3): the small network scores every candidate, the large one re-ranks
    the 100 best; the re-ranked candidates are the ranking."""

    name: ClassVar[str] = "lenz2016"

    def __init__(self, pair, path: Path) -> None:
        self.pair, self.model_path = pair, path

    @classmethod
    def load(cls, path: Path | None = None) -> Lenz2016:
        from dlrobo_grasp.training import DetectorPair  # noqa: PLC0415

        path = Path(path) if path is not None else MODELS / "detector.safetensors"
        return cls(DetectorPair.load(path), path)

    def detect(self, query: GraspQuery) -> Ranked:
        from dlrobo_grasp.detector import detect_two_stage  # noqa: PLC0415

        if query.rows is None:
            raise BadInputError("the cascade scores the search's candidate rectangles: the query has none")
        p = self.pair
        det = detect_two_stage(p.small, p.large, p.scaler, query.rgb, query.depth, query.rows, query.focal_px)
        order = np.argsort(-det.second_pass, kind="stable")
        rects = [GraspRectangle.from_center(*query.rows[int(det.reranked[k])]) for k in order]
        return Ranked(rects, det.second_pass[order], det)


class GRConvNetDetector:
    """A GR-ConvNet-class network (`dlrobo_grasp.grconvnet`): the quality map's peaks on the object,
    their angle and opening (clipped to the gripper's range) read off the other maps."""

    name: ClassVar[str] = "grconvnet"
    TOP = 5

    def __init__(self, model, path: Path) -> None:
        self.model, self.model_path = model, path

    @classmethod
    def load(cls, path: Path | None = None) -> GRConvNetDetector:
        from dlrobo_grasp.grconvnet import SHIPPED, GRModel  # noqa: PLC0415

        path = Path(path) if path is not None else SHIPPED
        return cls(GRModel.load(path), path)

    def detect(self, query: GraspQuery) -> Ranked:
        rects, scores = self.model.grasps(query.rgb, query.depth, query.mask, self.TOP, query.opening_range(),
                                          query.focal_px)  # fmt: skip
        return Ranked(rects, scores)

"""The Jacquard grasping dataset's file layout (Depierre et al. 2018), read and written beside Cornell's.

Per scene, in one folder per object as distributed (Samples/<object>/), with PREFIX = "<scene>_<object>":

    PREFIX_RGB.png             colour image
    PREFIX_perfect_depth.tiff  float depth in metres, rendered without noise
    PREFIX_stereo_depth.tiff   the same from a simulated stereo pair (read when the perfect one is absent)
    PREFIX_mask.png            the object's pixels (non-zero)
    PREFIX_grasps.txt          one grasp a line, "x;y;theta;opening;jaw": the centre in pixels, theta in
                               degrees counter-clockwise as seen in the image, the opening and the jaw
                               size in pixels (the field's loaders read the angle as -theta in image axes)

Jacquard labels positives only. A scan gives the same index as `dlrobo_grasp.cornell.scan` (objects by
folder), so training, detection and evaluation read either; lines that do not parse are skipped and
counted, never fatal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes
from dlrobo_grasp.rectangles import GraspRectangle

SUFFIX = "_grasps.txt"
DEPTHS = ("_perfect_depth.tiff", "_stereo_depth.tiff")


def read_grasps(path: str | Path) -> tuple[list[GraspRectangle], int]:
    """The rectangles of a grasps file and how many lines were skipped (malformed or not finite)."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"grasp file not found: {path}")
    rects, skipped = [], 0
    for line in path.read_text(errors="replace").splitlines():
        if not line.strip():
            continue
        try:
            x, y, theta, opening, jaw = (float(v) for v in line.strip().split(";"))
            if not all(np.isfinite([x, y, theta, opening, jaw])) or opening <= 0 or jaw <= 0:
                raise ValueError
        except ValueError:
            skipped += 1
            continue
        rects.append(GraspRectangle.from_center(x, y, np.deg2rad(-theta), opening, jaw))
    return rects, skipped


def write_grasps(path: str | Path, rectangles: list[GraspRectangle]) -> Path:
    lines = []
    for r in rectangles:
        theta = -np.rad2deg(r.angle)
        theta = (theta + 90.0) % 180.0 - 90.0  # (-90, 90]: a grasp is the same turned by 180 deg
        lines.append(f"{r.center[0]:.4f};{r.center[1]:.4f};{theta:.4f};{r.opening:.4f};{r.jaw:.4f}\n")
    return atomic_write_bytes(path, "".join(lines).encode())


def write_scene(folder: str | Path, prefix: str, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None,
                rectangles: list[GraspRectangle]) -> Path:  # fmt: skip
    """One scene's files (depth as the perfect depth; NaN stays NaN)."""
    import cv2  # noqa: PLC0415

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    ok_d, tiff = cv2.imencode(".tiff", depth_m.astype(np.float32))
    if not (ok and ok_d):
        raise BadInputError(f"could not encode scene {prefix}")
    atomic_write_bytes(folder / f"{prefix}_RGB.png", png.tobytes())
    atomic_write_bytes(folder / f"{prefix}_perfect_depth.tiff", tiff.tobytes())
    if mask is not None:
        atomic_write_bytes(
            folder / f"{prefix}_mask.png", cv2.imencode(".png", mask.astype(np.uint8) * 255)[1].tobytes()
        )
    return write_grasps(folder / f"{prefix}{SUFFIX}", rectangles)  # last: a scene is complete once it exists


def looks_like(root: str | Path) -> bool:
    return any(Path(root).rglob(f"*{SUFFIX}"))


def scan(root: str | Path):
    """A `dlrobo_grasp.cornell.CornellIndex` of every complete scene (colour, a depth and grasps) under
    `root`: numbered in path order, the object id the folder's, `cpos` the grasps file, no negatives."""
    from dlrobo_grasp.cornell import CornellImage, CornellIndex  # noqa: PLC0415

    root = Path(root)
    if not root.is_dir():
        raise BadInputError(f"not a directory: {root}")
    images, missing, objects = [], [], {}
    for grasps in sorted(root.rglob(f"*{SUFFIX}")):
        prefix = grasps.name[: -len(SUFFIX)]
        rgb = grasps.with_name(f"{prefix}_RGB.png")
        depth = next((grasps.with_name(prefix + d) for d in DEPTHS if grasps.with_name(prefix + d).is_file()), None)
        if not rgb.is_file() or depth is None:
            missing.append(grasps.name)
            continue
        object_id = objects.setdefault(grasps.parent.relative_to(root).as_posix(), len(objects))
        images.append(CornellImage(len(images), rgb, depth, grasps, grasps.with_name(f"{prefix}_no_negatives"),
                                   object_id))  # fmt: skip
    if not images:
        raise BadInputError(
            f"no Jacquard scenes (PREFIX_RGB.png, PREFIX_perfect_depth.tiff, PREFIX_grasps.txt) under {root}"
        )
    return CornellIndex(images, 0, missing)


def read_depth(path: str | Path) -> np.ndarray:
    """Depth in metres of a Jacquard TIFF, NaN where it is missing (zero or not finite)."""
    import cv2  # noqa: PLC0415

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise BadInputError(f"not a single-channel depth TIFF: {path}")
    depth = raw.astype(np.float32)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth

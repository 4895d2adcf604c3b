"""The Cornell grasping dataset's file formats, read and written (so that users can bring a real copy).

Per image NNNN (files may sit in sub-folders 01/ ... 10/ as distributed):

    pcdNNNNr.png      640x480 colour image
    pcdNNNN.txt       PCD v0.7 ASCII point cloud, FIELDS x y z rgb index; one line per pixel with a
                      return; index = row * 640 + col; coordinates in millimetres relative to the robot base
    pcdNNNNcpos.txt   positive grasp rectangles, 4 lines "x y" each (see dlrobo_grasp.rectangles)
    pcdNNNNcneg.txt   negative grasp rectangles
    pcdb_NNNN.png     background images, with backgroundMapping.txt: "image background" per line
    z.txt             per image: image number, object id, description (the object-wise split groups by id)

Rectangles with a NaN corner (a few real files have them) are skipped and counted, never fatal.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes
from dlrobo_grasp.rectangles import GraspRectangle

WIDTH, HEIGHT = 640, 480
CAMERA_FRAME_MARK = "# dlrobo: camera-frame points (x right, y down, z forward), millimetres"
PCD_HEADER = (
    "# .PCD v.7 - Point Cloud Data file format\n" + CAMERA_FRAME_MARK + "\n"
    "FIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n"
    "WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n"
)


@dataclass
class Rectangles:
    rectangles: list[GraspRectangle]
    skipped_nan: int = 0


def read_rectangles(path: str | Path) -> Rectangles:
    """Rectangles of a cpos/cneg file (or of a Jacquard grasps file); NaN corners skip their rectangle (counted)."""
    path = Path(path)
    if path.name.endswith("_grasps.txt"):
        from dlrobo_grasp import jacquard  # noqa: PLC0415

        return Rectangles(*jacquard.read_grasps(path))
    if not path.is_file():
        raise BadInputError(f"rectangle file not found: {path}")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            if len(parts) != 2:
                raise ValueError
            rows.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise BadInputError(f"{path}:{n}: expected 'x y', got {line.strip()[:40]!r}") from None
    if len(rows) % 4:
        raise BadInputError(f"{path}: {len(rows)} corner lines is not a whole number of rectangles (4 each)")
    out = Rectangles([])
    for k in range(0, len(rows), 4):
        corners = np.array(rows[k : k + 4])
        if not np.all(np.isfinite(corners)):
            out.skipped_nan += 1
            continue
        out.rectangles.append(GraspRectangle(corners))
    return out


def write_rectangles(path: str | Path, rectangles: list[GraspRectangle]) -> Path:
    text = "".join(f"{x:.4f} {y:.4f}\n" for r in rectangles for x, y in r.corners)  # see `as_written`
    return atomic_write_bytes(path, text.encode())


def as_written(rect: GraspRectangle) -> GraspRectangle:
    """The rectangle exactly as `write_rectangles` stores and `read_rectangles` reads it back (corners to
    1e-4 px): what a labelling trial executes, so that replaying the file repeats the trial bit for bit (a
    grasp at the edge of holding can turn on a 1e-5 px change)."""
    return GraspRectangle(np.array([[float(f"{x:.4f}"), float(f"{y:.4f}")] for x, y in rect.corners]))


def read_pcd(path: str | Path, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """(height, width, 3) float32 points in metres, NaN where the file has no point for the pixel."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"point cloud file not found: {path}")
    with path.open("r", errors="replace") as fh:
        fields: list[str] = []
        for line in fh:
            key, _, value = line.strip().partition(" ")
            if key == "FIELDS":
                fields = value.split()
            elif key == "DATA":
                if value.strip() != "ascii":
                    raise BadInputError(f"{path}: only ASCII PCD is read (DATA {value.strip()})")
                break
        else:
            raise BadInputError(f"{path}: not a PCD file (no DATA line)")
        if not {"x", "y", "z", "index"} <= set(fields):
            raise BadInputError(f"{path}: PCD fields {fields} lack x, y, z or index")
        try:
            data = np.loadtxt(fh, dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise BadInputError(f"{path}: malformed point line ({exc})") from None
    points = np.full((height, width, 3), np.nan, np.float32)
    if data.size == 0:
        return points
    if data.shape[1] != len(fields):
        raise BadInputError(f"{path}: {data.shape[1]} columns per point, header says {len(fields)}")
    index = data[:, fields.index("index")].astype(np.int64)
    ok = (index >= 0) & (index < width * height)
    xyz = data[:, [fields.index("x"), fields.index("y"), fields.index("z")]] / 1000.0  # mm -> m
    rows, cols = np.divmod(index[ok], width)
    points[rows, cols] = xyz[ok]
    return points


def camera_points(depth: np.ndarray, intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame points (x right, y down, z forward; metres), NaN where depth is missing."""
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    x = (uu + 0.5 - intrinsics.cx) * depth / intrinsics.fx
    y = (vv + 0.5 - intrinsics.cy) * depth / intrinsics.fy
    return np.stack([x, y, depth], axis=-1).astype(np.float32)


def write_pcd(path: str | Path, points_m: np.ndarray) -> Path:
    """Write (H, W, 3) points in metres as a Cornell-style ASCII PCD (millimetres, NaN pixels left out)."""
    h, w = points_m.shape[:2]
    flat = points_m.reshape(-1, 3)
    keep = np.flatnonzero(np.all(np.isfinite(flat), axis=1))
    lines = [f"{x:.4f} {y:.4f} {z:.4f} 0 {i}\n" for (x, y, z), i in zip(flat[keep] * 1000.0, keep, strict=True)]
    return atomic_write_bytes(path, (PCD_HEADER.format(n=keep.size) + "".join(lines)).encode())


def range_image(points_m: np.ndarray) -> np.ndarray:
    """Distance of each point from the cloud's origin (the depth image the field derives from Cornell)."""
    return np.linalg.norm(points_m, axis=2).astype(np.float32)


def depth_image(path: str | Path) -> np.ndarray:
    """(480, 640) depth in metres of a PCD file: the z of dlrobo's camera-frame files, or the range from
    the origin for real Cornell files (whose points are relative to the robot base)."""
    with Path(path).open("r", errors="replace") as fh:
        camera_frame = any(line.startswith(CAMERA_FRAME_MARK) for line, _ in zip(fh, range(12), strict=False))
    points = read_pcd(path)
    return points[..., 2] if camera_frame else range_image(points)


@dataclass
class CornellImage:
    number: int
    rgb: Path
    pcd: Path
    cpos: Path
    cneg: Path
    object_id: int | None = None
    background: Path | None = None


@dataclass
class CornellIndex:
    images: list[CornellImage]
    skipped_lines: int = 0  # malformed lines of z.txt / backgroundMapping.txt
    missing: list[str] = field(default_factory=list)  # images lacking one of their files


NUMBER = re.compile(r"pcd(\d{4})r\.png$")


def scan(root: str | Path) -> CornellIndex:
    """Every complete image of a Cornell-format directory tree, with object ids and backgrounds (a tree of
    Jacquard scenes instead: `dlrobo_grasp.jacquard.scan`)."""
    root = Path(root)
    if not root.is_dir():
        raise BadInputError(f"not a directory: {root}")
    found = {}
    missing = []
    for rgb in sorted(root.rglob("pcd*r.png")):
        m = NUMBER.search(rgb.name)
        if not m:
            continue
        n, folder = int(m.group(1)), rgb.parent
        item = CornellImage(
            n, rgb, folder / f"pcd{n:04d}.txt", folder / f"pcd{n:04d}cpos.txt", folder / f"pcd{n:04d}cneg.txt"
        )
        if all(p.is_file() for p in (item.pcd, item.cpos)):
            found[n] = item
        else:
            missing.append(rgb.name)
    skipped = 0
    for z in root.rglob("z.txt"):
        for line in z.read_text(errors="replace").splitlines():
            parts = line.split()
            try:
                number, object_id = int(parts[0]), int(parts[1])
            except (IndexError, ValueError):
                skipped += 1 if line.strip() else 0
                continue
            if number in found:
                found[number].object_id = object_id
    backgrounds = {p.name: p for p in root.rglob("pcdb_*.png")}
    for mapping in root.rglob("backgroundMapping.txt"):
        for line in mapping.read_text(errors="replace").splitlines():
            parts = line.split()
            m = NUMBER.search(parts[0]) if len(parts) == 2 else None
            if not m:
                skipped += 1 if line.strip() else 0
                continue
            n = int(m.group(1))
            if n in found and parts[1] in backgrounds:
                found[n].background = backgrounds[parts[1]]
    if not found:
        from dlrobo_grasp import jacquard  # noqa: PLC0415

        if jacquard.looks_like(root):
            return jacquard.scan(root)
        raise BadInputError(
            f"no Cornell images (pcdNNNNr.png with pcdNNNN.txt and pcdNNNNcpos.txt) nor Jacquard scenes under {root}"
        )
    return CornellIndex([found[n] for n in sorted(found)], skipped, missing)


def object_wise_folds(index: CornellIndex, folds: int = 5, seed: int = 0) -> list[int]:
    """Fold of each image such that all images of one object share a fold (the object-wise split)."""
    rng = np.random.default_rng(seed)
    ids = sorted({im.object_id if im.object_id is not None else -im.number - 1 for im in index.images})
    order = rng.permutation(len(ids))
    fold_of_id = {ids[k]: int(order[k] % folds) for k in range(len(ids))}
    return [fold_of_id[im.object_id if im.object_id is not None else -im.number - 1] for im in index.images]


def image_wise_folds(index: CornellIndex, folds: int = 5, seed: int = 0) -> list[int]:
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(index.images))
    out = [0] * len(index.images)
    for rank, k in enumerate(order):
        out[int(k)] = rank % folds
    return out

"""RGB-D frames on disk: colour PNG and 16-bit depth PNG in millimetres (0 = no return)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes
from dlrobo.types import CameraIntrinsics, RGBDFrame


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres (NaN = missing) to uint16 millimetres (0 = missing), rounded, saturating at 65.535 m."""
    mm = np.where(np.isfinite(depth_m), np.round(depth_m * 1000.0), 0.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def depth_from_mm(depth_mm: np.ndarray) -> np.ndarray:
    depth = depth_mm.astype(np.float32) / 1000.0
    depth[depth_mm == 0] = np.nan
    return depth


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a BGR (or grey, or 16-bit) image, for `atomic_write_bytes`."""
    import cv2  # noqa: PLC0415 - OpenCV loads only where images are written

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise BadInputError("OpenCV could not encode the image as PNG")
    return buf.tobytes()


def save_rgbd(frame: RGBDFrame, out_dir: str | Path, stem: str = "frame") -> tuple[Path, Path]:
    """Write `<stem>_rgb.png` and `<stem>_depth.png` (uint16 mm) atomically; returns both paths."""
    out = Path(out_dir)
    rgb_path, depth_path = out / f"{stem}_rgb.png", out / f"{stem}_depth.png"
    atomic_write_bytes(rgb_path, encode_png(np.ascontiguousarray(frame.rgb[..., ::-1])))
    atomic_write_bytes(depth_path, encode_png(depth_to_mm(frame.depth)))
    return rgb_path, depth_path


def _read(path: Path, flags: int, what: str) -> np.ndarray:
    import cv2  # noqa: PLC0415

    if not path.is_file():
        raise BadInputError(f"{what} file not found: {path}")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise BadInputError(f"{what} file is not a readable image (corrupt or wrong format): {path}")
    return image


def load_rgbd(rgb_path: str | Path, depth_path: str | Path, intrinsics: CameraIntrinsics | None = None) -> RGBDFrame:
    """Read a colour PNG and a 16-bit depth PNG (mm) back into an RGBDFrame.

    Without `intrinsics`, a Kinect-like 57 deg horizontal field of view is assumed.
    """
    import cv2  # noqa: PLC0415

    bgr = _read(Path(rgb_path), cv2.IMREAD_COLOR, "colour image")
    depth_raw = _read(Path(depth_path), cv2.IMREAD_UNCHANGED, "depth image")
    if depth_raw.dtype != np.uint16 or depth_raw.ndim != 2:
        raise BadInputError(
            f"depth image must be a single-channel 16-bit PNG in mm, got {depth_raw.dtype} {depth_raw.shape}"
        )
    h, w = bgr.shape[:2]
    intrinsics = intrinsics or CameraIntrinsics.from_fov(w, h, np.deg2rad(57.0))
    return RGBDFrame(rgb=np.ascontiguousarray(bgr[..., ::-1]), depth=depth_from_mm(depth_raw), intrinsics=intrinsics)


def read_colour(path: str | Path, what: str = "colour image") -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file; a missing or unreadable file is a clear error."""
    import cv2  # noqa: PLC0415

    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"{what} not found: {path}")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BadInputError(f"not a readable {what} (corrupt or wrong format): {path}")
    return np.ascontiguousarray(bgr[..., ::-1])

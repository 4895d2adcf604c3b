"""Atomic file writes: a reader never sees a half-written file, and a crash never loses the old one."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from dlrobo.errors import BadInputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, mode: int | None = None) -> Path:
    """Write `data` to a temporary file beside `path`, fsync it, then rename it over `path` (with `mode`,
    or the usual mode under the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, (0o666 & ~_umask()) if mode is None else mode)  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


JOB_MARKER = ".dlrobo-job"  # names the job (its manifest's format) that writes a directory


def output_directory(path: str | os.PathLike[str], job: str, log: str = "records.jsonl") -> Path:
    """The directory a resumable job writes into, `job` its manifest's format: created when missing, with a
    marker naming the job. Refused with a clear error rather than written into: a file in its place, a
    directory another job writes (its marker or manifest says so), and a non-empty directory that no run of
    a job started (neither marker nor record `log`: its files are someone else's)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise BadInputError(f"{path} is a file; give a directory to write into")
    marker, manifest = path / JOB_MARKER, path / "manifest.json"
    owner = marker.read_text().strip() if marker.is_file() else None
    if owner is None and manifest.is_file():
        try:
            owner = json.loads(manifest.read_text()).get("format")
        except (ValueError, AttributeError, OSError):
            owner = "an unreadable manifest"
    if owner is not None and owner != job:
        raise BadInputError(f"{path} holds {owner}, not {job}; choose a new or empty directory")
    if owner is None and not (path / log).exists() and path.is_dir() and any(path.iterdir()):
        raise BadInputError(
            f"{path} is not empty and no run of this job started there; choose a new or empty directory"
        )
    path.mkdir(parents=True, exist_ok=True)
    if not marker.is_file():
        atomic_write_bytes(marker, f"{job}\n".encode())
    return path


def write_results(
    results: str | os.PathLike[str], stem: str, table: dict, markdown: str, png: bytes, json_out=None
) -> list[Path]:
    """A results table as STEM.json, STEM.md and STEM.png in `results`, each written atomically; the JSON
    also to `json_out` when given."""
    results = Path(results)
    paths = [results / f"{stem}.json", results / f"{stem}.md", results / f"{stem}.png"]
    atomic_write_json(paths[0], table)
    atomic_write_bytes(paths[1], markdown.encode())
    atomic_write_bytes(paths[2], png)
    if json_out is not None:
        paths.append(atomic_write_json(json_out, table))
    return paths


def figure_png(fig, dpi: int = 90, tight: bool = False) -> bytes:
    """A matplotlib figure as PNG bytes (`tight`: cropped to what is drawn); the figure is closed."""
    import io  # noqa: PLC0415

    import matplotlib.pyplot as plt  # noqa: PLC0415

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    plt.close(fig)
    return buffer.getvalue()

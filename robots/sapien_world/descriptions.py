"""Robot descriptions from the installed `example-robot-data` package, made loadable by SAPIEN.

The URDFs and meshes are never copied into this repository: they are found through importlib.metadata
and rewritten into a cache file beside nothing else. Two edits make them loadable (measured on SAPIEN
3.0.3): the PR2's old-style `<transmission>` elements break SAPIEN's URDF parser, and `package://` mesh
paths must be absolute because SAPIEN ignores its `package_dir` argument for a file written elsewhere.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import re
from collections.abc import Callable
from pathlib import Path

from dlrobo.errors import DlroboError
from dlrobo.files import atomic_write_bytes

PACKAGE = "example-robot-data"
ROBOTS = "cmeel.prefix/share/example-robot-data/robots"


def robots_dir() -> Path:
    """The installed package's robots folder; a clear error when the package is missing."""
    try:
        root = Path(importlib.metadata.distribution(PACKAGE).locate_file(ROBOTS))
    except importlib.metadata.PackageNotFoundError:
        root = None
    if root is None or not root.is_dir():
        raise DlroboError(f"the robot descriptions are missing: `pip install {PACKAGE}` (done by `make install`)")
    return root


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dlrobo" / "robots"


def loadable_urdf(robot: str, edit: Callable[[str], str] | None = None, tag: str = "") -> Path:
    """A copy of `robot`'s URDF (`pr2`, `baxter`) that SAPIEN and pinocchio load: transmissions stripped,
    mesh paths absolute, then `edit` applied (a backend's own changes, named by `tag` in the file name).
    Written once per content; later calls reuse the file."""
    root = robots_dir()
    source = root / f"{robot}_description" / "urdf" / f"{robot}.urdf"
    text = source.read_text()
    text = re.sub(r"<transmission\b.*?</transmission>", "", text, flags=re.S)
    text = text.replace(f"package://{PACKAGE}/robots/", f"{root}/")
    if edit is not None:
        text = edit(text)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"{robot}{'-' + tag if tag else ''}-{digest}.urdf"
    if not path.exists():
        atomic_write_bytes(path, text.encode())
    return path

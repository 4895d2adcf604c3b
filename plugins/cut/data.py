"""Recorded cuts → blocks → prediction windows (sec. 3.6, sec. 3.8).

A cut is a 100 Hz series of knife positions x (m) and forces u (N). Block b holds samples
[bB, (b+1)B), B = 10 (0.1 s). Its visible features are v(b) = (positions relative to the last position of
block b-1, forces), channel-major: 3 x B positions then 3 x B forces, N_v = 60. Each channel is scaled to
unit standard deviation over the training set, with no mean shift (the scale can be folded into the
input weights). A prediction window ends at a known block b0: PAST_BLOCKS of positions and forces up to
b0 (0.7 s) and FUTURE_BLOCKS of forces after it (0.5 s), whose positions are to be predicted.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError

B = 10
PAST_BLOCKS, FUTURE_BLOCKS = 7, 5
WINDOW_BLOCKS = PAST_BLOCKS + FUTURE_BLOCKS + 1  # + the block whose last position anchors the first
SCALE_FLOOR = np.array([1e-4, 1e-4, 1e-4, 1e-2, 1e-2, 1e-2])


@dataclass
class Cut:
    index: int
    material: str
    setting: str
    position: np.ndarray  # (n, 3) m
    force: np.ndarray  # (n, 3) N
    header: dict = field(default_factory=dict)


@dataclass
class CutSet:
    cuts: list[Cut]
    skipped: dict[str, int]  # reason -> count


class UnusableCut(BadInputError):
    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"cut {path} is {reason}")
        self.reason = reason


def load_cut(path: str | Path) -> Cut:
    """One recorded cut; raises UnusableCut (a BadInputError) naming why it cannot be used."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"cut file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            position = np.asarray(data["position"], dtype=np.float64)
            force = np.asarray(data["force"], dtype=np.float64)
            header = json.loads(str(data["header"]))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError):
        raise UnusableCut(path, "unreadable") from None
    if position.ndim != 2 or position.shape[1] != 3 or force.shape != position.shape:
        raise UnusableCut(path, "malformed")
    if not (np.isfinite(position).all() and np.isfinite(force).all()):
        raise UnusableCut(path, "non-finite")
    if len(position) < WINDOW_BLOCKS * B:
        raise UnusableCut(path, "too short")
    return Cut(int(header.get("index", -1)), str(header.get("material", "?")), str(header.get("setting", "?")),
               position, force, header)  # fmt: skip


def load_cuts(directory: str | Path) -> CutSet:
    """Every readable cut of a `dlrobo cut collect` directory; corrupt, truncated or too-short ones are
    skipped and counted by reason."""
    root = Path(directory)
    manifest = root / "manifest.json"
    if not root.is_dir():
        raise BadInputError(f"cut data directory not found: {root}")
    if manifest.exists():
        try:
            info = json.loads(manifest.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BadInputError(f"{manifest} is not valid JSON: {exc}") from None
        if info.get("format") != "dlrobo-cuts" or info.get("version") != 1:
            raise BadInputError(f"{manifest}: not a dlrobo-cuts v1 directory (format {info.get('format')!r})")
    files = sorted((root / "cuts").glob("cut_*.npz"))
    if not files:
        raise BadInputError(f"no cuts in {root / 'cuts'} (record some with `dlrobo cut collect`)")
    cuts, skipped = [], {}
    for path in files:
        try:
            cuts.append(load_cut(path))
        except UnusableCut as exc:
            skipped[exc.reason] = skipped.get(exc.reason, 0) + 1
    if not cuts:
        raise BadInputError(f"no usable cuts in {root} (skipped: {skipped})")
    return CutSet(cuts, skipped)


def split(cuts: list[Cut], seed: int = 0, fractions=(0.7, 0.1, 0.2)) -> tuple[list[Cut], list[Cut], list[Cut]]:
    """Train / validation / test, 70/10/20 within every material (class-balanced), by whole cuts."""
    rng = np.random.default_rng(seed)
    parts: tuple[list, list, list] = ([], [], [])
    for material in sorted({c.material for c in cuts}):
        group = [c for c in cuts if c.material == material]
        order = rng.permutation(len(group))
        n_train = int(round(fractions[0] * len(group)))
        n_val = int(round(fractions[1] * len(group)))
        for rank, k in enumerate(order):
            parts[0 if rank < n_train else 1 if rank < n_train + n_val else 2].append(group[k])
    return parts


def windows(cuts: list[Cut], stride_blocks: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position (W, 130, 3), force (W, 130, 3), material index (W,)) of every window of the cuts."""
    pos, frc, owner = [], [], []
    span = WINDOW_BLOCKS * B
    for k, cut in enumerate(cuts):
        n_blocks = len(cut.position) // B
        for start in range(0, n_blocks - WINDOW_BLOCKS + 1, stride_blocks):
            pos.append(cut.position[start * B : start * B + span])
            frc.append(cut.force[start * B : start * B + span])
            owner.append(k)
    return np.array(pos), np.array(frc), np.array(owner)


def to_blocks(position: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blocks of windows: relative positions (W, K-1, 3B), forces (W, K-1, 3B) and the anchors (W, K-1, 3),
    the last absolute position of each block's predecessor. Block 0 of the window only anchors block 1."""
    w, n, _ = position.shape
    k = n // B
    p = position.reshape(w, k, B, 3)
    f = force.reshape(w, k, B, 3)
    anchor = p[:, :-1, -1, :]  # last position of blocks 0..k-2
    rel = p[:, 1:] - anchor[:, :, None, :]
    rel = rel.transpose(0, 1, 3, 2).reshape(w, k - 1, 3 * B)  # channel-major
    forces = f[:, 1:].transpose(0, 1, 3, 2).reshape(w, k - 1, 3 * B)
    return rel, forces, anchor


def from_blocks(rel: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """Absolute positions (..., B, 3) from relative blocks (..., 3B) and their anchors (..., 3)."""
    shaped = rel.reshape(*rel.shape[:-1], 3, B).swapaxes(-1, -2)
    return shaped + anchor[..., None, :]


def chain(rel_future: np.ndarray, anchor0: np.ndarray) -> np.ndarray:
    """Absolute positions (W, T*B, 3) of T consecutive relative blocks (W, T, 3B) after anchor0 (W, 3):
    each block is relative to the last (predicted) position of the one before."""
    out, anchor = [], anchor0
    for t in range(rel_future.shape[1]):
        block = from_blocks(rel_future[:, t], anchor)
        out.append(block)
        anchor = block[:, -1, :]
    return np.concatenate(out, axis=1)


@dataclass(frozen=True)
class Scaling:
    """Per-channel scale (no mean shift) of relative positions (3) and forces (3)."""

    position: np.ndarray
    force: np.ndarray

    @classmethod
    def fit(cls, rel: np.ndarray, forces: np.ndarray) -> Scaling:
        def per_channel(a: np.ndarray) -> np.ndarray:
            return a.reshape(-1, 3, B).transpose(1, 0, 2).reshape(3, -1).std(axis=1)

        pos = np.maximum(per_channel(rel), SCALE_FLOOR[:3])
        frc = np.maximum(per_channel(forces), SCALE_FLOOR[3:])
        return cls(pos, frc)

    def vector(self, which: str) -> np.ndarray:
        """The scale of each of the 3B features of a block (positions or forces)."""
        return np.repeat(self.position if which == "position" else self.force, B)

    def to_dict(self) -> dict:
        return {"position": self.position.tolist(), "force": self.force.tolist()}

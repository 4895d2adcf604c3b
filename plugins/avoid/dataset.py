"""The obstacle dataset on disk: generation in SAPIEN (resumable, deterministic) and reading.

Layout of a dataset directory:

    images/NNNN.png      320x240 colour image from the vehicle's camera
    labels/NNNN.png      per-pixel obstacle label (0 free, 255 obstacle)
    records.jsonl        one line per finished image (appended after its files are in place)
    manifest.json        format, version, seed, class mix and the 80/20 split (written when complete)

Image i is rendered from the seed sequence (seed, i) alone, so a resumed or parallel run writes the
same bytes as an uninterrupted one; a kill leaves at most a partial last line in records.jsonl, which
is dropped on resume.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, output_directory
from dlrobo.frames import encode_png
from dlrobo.records import RecordLog
from dlrobo.workers import Pool, map_jobs

FORMAT, VERSION = "dlrobo-avoid-dataset", 1
CLASSES = ("trees", "buildings", "poles", "fences")
IMAGE_SIZE = (320, 240)  # width, height of every image `generate` renders (the outdoor-lab camera)
THESIS_MIX = {"trees": 63, "buildings": 45, "poles": 10, "fences": 10}  # sec. 4.6.1
PRESETS = {
    "thesis": {c: 2 * n for c, n in THESIS_MIX.items()},  # twice the thesis's 128 images, same mix
    "large": {c: 8 * n for c, n in THESIS_MIX.items()},  # 1024 images: 16 test images of the rare classes
    "small": THESIS_MIX,
    "tiny": {"trees": 5, "buildings": 5, "poles": 5, "fences": 5},
}
TEST_FRACTION = 0.2


@dataclass(frozen=True)
class Sample:
    index: int
    obstacle_class: str
    split: str
    image: Path
    label: Path


def plan(preset: str) -> list[str]:
    """The obstacle class of every image index, classes interleaved so a partial run has all of them."""
    if preset not in PRESETS:
        raise BadInputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    counts = dict(PRESETS[preset])
    order: list[str] = []
    while any(counts.values()):
        for c in CLASSES:
            if counts[c]:
                order.append(c)
                counts[c] -= 1
    return order


def split_of(classes: list[str], seed: int) -> list[str]:
    """80/20 train/test per class, drawn from the seed."""
    rng = np.random.default_rng([seed, 7919])
    split = ["train"] * len(classes)
    for c in CLASSES:
        idx = [i for i, k in enumerate(classes) if k == c]
        n_test = max(1, round(TEST_FRACTION * len(idx))) if len(idx) > 1 else 0
        for i in rng.permutation(idx)[:n_test]:
            split[int(i)] = "test"
    return split


LAB = "outdoor-lab"  # the backend that renders the dataset's scenes
_STATE: dict = {}


def _camera():
    """(the connected outdoor camera, its experimenter), one per worker process."""
    from dlrobo.capabilities import SceneExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for, open_backend  # noqa: PLC0415

    if not _STATE:
        camera = open_backend(LAB, ("colour_camera",), command="dlrobo avoid dataset generate", option="--lab")
        camera.connect()
        _STATE.update(camera=camera, experimenter=experimenter_for(camera, SceneExperimenter))
    return _STATE["camera"], _STATE["experimenter"]


def _render_one(job: tuple[int, str, int, str]) -> dict:
    """Worker: render image `index` of class `cls` from (seed, index) and write its two PNGs."""
    index, cls, seed, out = job
    camera, person = _camera()
    camera.reset(seed=[seed, index], obstacle_class=cls)
    rgb, obstacle = camera.capture_image(), person.ground_truth()
    name = f"{index:04d}.png"
    atomic_write_bytes(Path(out) / "images" / name, encode_png(np.ascontiguousarray(rgb[..., ::-1])))
    atomic_write_bytes(Path(out) / "labels" / name, encode_png(obstacle.astype(np.uint8) * 255))
    facts = person.scene_facts()
    return {
        "index": index,
        "class": cls,
        "image": f"images/{name}",
        "label": f"labels/{name}",
        "obstacle_fraction": round(float(obstacle.mean()), 5),
        **{k: round(float(v), 3 if k == "obstacle_distance_m" else 4) for k, v in facts.items()},
    }


def generate(
    out: Path,
    preset: str = "thesis",
    seed: int = 0,
    workers: int | Pool = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Render the dataset into `out` (resuming what is there); returns the manifest."""
    out = output_directory(out, FORMAT)
    classes = plan(preset)
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if (old.get("preset"), old.get("seed")) != (preset, seed):
            raise BadInputError(
                f"{out} holds a dataset of preset {old.get('preset')!r} seed {old.get('seed')}; "
                "choose an empty directory"
            )
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    with RecordLog(out / "records.jsonl", {"preset": preset, "seed": seed}) as log:
        done = log.load(
            lambda r: int(r["index"]) < len(classes) and (out / r["image"]).exists() and (out / r["label"]).exists()
        )
        jobs = [(i, c, seed, str(out)) for i, c in enumerate(classes) if i not in done]
        if progress:
            progress(len(done), len(classes))
        for rec in map_jobs(_render_one, jobs, workers):
            log.append(rec)
            done[rec["index"]] = rec
            if progress:
                progress(len(done), len(classes))
    split = split_of(classes, seed)
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "preset": preset,
        "seed": seed,
        "classes": list(CLASSES),
        "counts": {c: classes.count(c) for c in CLASSES},
        "images": [{**done[i], "split": split[i]} for i in range(len(classes))],
    }
    atomic_write_json(manifest_path, manifest)
    return manifest


def load(root: Path) -> list[Sample]:
    """The samples of a finished dataset directory; a missing or malformed manifest is a clear error."""
    root = Path(root)
    path = root / "manifest.json"
    if not path.is_file():
        raise BadInputError(f"{root} is not an avoid dataset (no manifest.json); run `dlrobo avoid dataset generate`")
    try:
        manifest = json.loads(path.read_text())
        if manifest.get("format") != FORMAT:
            raise ValueError(f"format {manifest.get('format')!r}")
        if int(manifest.get("version", 0)) > VERSION:
            raise ValueError(f"version {manifest['version']} is newer than this dlrobo reads ({VERSION})")
        samples = [
            Sample(int(r["index"]), str(r["class"]), str(r["split"]), root / r["image"], root / r["label"])
            for r in manifest["images"]
        ]
        for s in samples:
            if s.obstacle_class not in CLASSES or s.split not in ("train", "test"):
                raise ValueError(f"image {s.index} has class {s.obstacle_class!r} and split {s.split!r}; "
                                 f"classes are {', '.join(CLASSES)} and splits train, test")  # fmt: skip
        return samples
    except (ValueError, KeyError, TypeError) as exc:
        raise BadInputError(f"malformed manifest {path}: {exc}") from None


def read_sample(sample: Sample) -> tuple[np.ndarray, np.ndarray] | None:
    """(rgb uint8, obstacle bool) of a sample, or None when a file is missing or corrupt (count it)."""
    import cv2  # noqa: PLC0415

    bgr = cv2.imread(str(sample.image), cv2.IMREAD_COLOR)
    label = cv2.imread(str(sample.label), cv2.IMREAD_GRAYSCALE)
    if bgr is None or label is None or bgr.shape[:2] != label.shape:
        return None
    return np.ascontiguousarray(bgr[..., ::-1]), label > 127

"""`dlrobo grasp dataset generate`: a Cornell-format grasping dataset rendered and labelled in SAPIEN.

Image i is drawn from the seed sequence (seed, i): an object of the procedural library (its id is the
object id of z.txt), placed on the white table at a random position and yaw, seen by the Kinect-like
camera (with its noise and missing returns), plus the bare table as background image. Candidate
rectangles come from the detection search space (background subtraction, PR2 gripper limits); MAX_TRIALS
of them (see `trial_order`) are executed as simulated grasp trials, the gripper opened to the rectangle's
opening. Every success is written as a positive, and as many failures as there are successes (at least
MIN_NEGATIVES, the first in trial order) as negatives. The trials are spread over the whole search space
rather than grown around the first successes, so the positives cover every graspable region of the
object, as dense labels must for the rectangle metric not to count a good unlabelled grasp as a miss.
An image without any positive is skipped (counted in the manifest).
Output: pcdNNNNr.png, pcdNNNN.txt (camera-frame points, mm), pcdNNNNcpos/cneg.txt, pcdb_NNNN.png,
backgroundMapping.txt, z.txt and manifest.json; resumable through records.jsonl.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, output_directory
from dlrobo.frames import encode_png
from dlrobo.records import RecordLog
from dlrobo.types import GraspCommand, Pose, RGBDFrame
from dlrobo.workers import Pool, map_jobs
from dlrobo_grasp import cornell
from dlrobo_grasp.rectangles import GraspRectangle
from dlrobo_grasp.robot import top_down_grasp

FORMAT, VERSION = "dlrobo-grasp-dataset", 5  # 4: spread trials, every success kept; 5: rendered by the lab backend
PRESETS = {"cornell": 1000, "medium": 500, "small": 200, "tiny": 3}
VIEWPOINTS = ("fixed", "varied")
MAX_TRIALS, MIN_NEGATIVES = 192, 12
LAB = "tabletop-lab"  # the backend that renders and labels the dataset
DATASET_CAMERA_EYE = (-0.28, 0.0, 0.52)  # the fixed viewpoint, table frame: 0.59 m away, 62 deg down
_STATE: dict = {}


def _grasp_of(row: np.ndarray, depth: np.ndarray, frame: RGBDFrame) -> GraspCommand | None:
    """The top-down grasp a rectangle stands for (`dlrobo_grasp.robot.top_down_grasp`, table at z = 0), the
    jaws opened to the rectangle's opening, as a GraspCommand in the rig's table frame."""
    grasp = top_down_grasp(row, depth, frame.to_world)
    if grasp is None:
        return None
    x, y, z, yaw, opening = grasp
    return GraspCommand(Pose.from_yaw([x, y, z], yaw), np.array([0.0, 0.0, -1.0]), opening)


def _listing(objects: str | None) -> tuple:
    """What a directory of meshes holds (names, sizes, modification times): a rig loaded from it is reused
    only while it is unchanged."""
    if not objects or not Path(objects).is_dir():
        return ()
    return tuple(sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in Path(objects).iterdir()))


def lab(name: str = LAB, objects: str | None = None):
    """(the connected labelling rig, its experimenter), one per process: the `tabletop-lab` backend by default,
    with the procedural library or the meshes of the directory `objects`."""
    from dlrobo.capabilities import DatasetExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for, open_backend  # noqa: PLC0415

    key = (name, objects, _listing(objects))
    if _STATE.get("key") != key:
        shelf = {"objects": objects} if objects else {}
        rig = open_backend(name, ("rgbd_camera", "parallel_gripper"), command="dlrobo grasp dataset generate",
                           option="--lab", **shelf)  # fmt: skip
        rig.connect()
        _STATE.update(key=key, rig=rig, experimenter=experimenter_for(rig, DatasetExperimenter))
    return _STATE["rig"], _STATE["experimenter"]


def trial_order(rows: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Up to MAX_TRIALS candidates, in random order: two of three from those that look like a grasp (the
    centre on the object, both short edges off it, as a person labelling Cornell would draw one), one of
    three from anywhere, interleaved, so that both labels turn up."""
    h, w = mask.shape
    axis = np.stack([np.cos(rows[:, 2]), np.sin(rows[:, 2])], axis=1) * rows[:, 3:4] / 2

    def on(points: np.ndarray) -> np.ndarray:
        u = np.clip(points[:, 0].astype(int), 0, w - 1)
        v = np.clip(points[:, 1].astype(int), 0, h - 1)
        return mask[v, u]

    looks = on(rows[:, :2]) & ~on(rows[:, :2] - axis) & ~on(rows[:, :2] + axis)
    guided = iter(rng.permutation(np.flatnonzero(looks)))
    anywhere = iter(rng.permutation(len(rows)))
    order: dict[int, None] = {}
    for k in range(3 * len(rows)):
        pick = next(anywhere, None) if k % 3 == 2 else next(guided, None)
        if pick is None:
            pick = next(anywhere, None)
        if pick is None:
            break
        order[int(pick)] = None
        if len(order) >= MAX_TRIALS:
            break
    return np.array(list(order), dtype=int)


def viewpoint(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) of a varied viewpoint (table frame): the camera 0.55 to 1.05 m from a point up to 8 cm
    from the table's centre, 40 to 70 deg above the table, within 35 deg of straight ahead; this spans the
    dataset's fixed view (0.59 m, 62 deg) and the PR2's and Baxter's head cameras (0.88 m at 43 deg,
    1.0 m at 53 deg)."""
    distance, elevation = rng.uniform(0.55, 1.05), np.deg2rad(rng.uniform(40.0, 70.0))
    azimuth = np.deg2rad(rng.uniform(-35.0, 35.0))
    target = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), 0.0])
    ahead = np.array([-np.cos(elevation) * np.cos(azimuth), -np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return target + distance * ahead, target


def _scene(index: int, seed: int, viewpoints: str = "fixed", background: bool = False, objects: str | None = None):
    """(rig, experimenter, object, frame, exact depth, rng, background frame or None) of image `index`: the
    recipe of the module docstring, shared by the generation and by `TrialJudge`. `viewpoints`: "fixed"
    (the dataset camera) or "varied" (`viewpoint`, drawn after the object and its placement)."""
    if viewpoints not in VIEWPOINTS:
        raise BadInputError(f"viewpoints must be one of {', '.join(VIEWPOINTS)}, got {viewpoints!r}")
    rig, person = lab(objects=objects)
    rng = np.random.default_rng([seed, index])
    catalogue = person.catalogue()
    obj = catalogue[int(rng.integers(len(catalogue)))]
    x, y, yaw = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0, 2 * np.pi)
    person.look(*(viewpoint(rng) if viewpoints == "varied" else (DATASET_CAMERA_EYE, (0.0, 0.0, 0.0))))
    noise = int(rng.integers(2**31))
    bare = None
    if background:
        person.clear(seed=noise + 1)
        bare = rig.capture_rgbd()
    person.place(obj["object_id"], float(x), float(y), float(yaw), seed=noise)
    frame = rig.capture_rgbd()
    return rig, person, obj, frame, person.exact_depth(), rng, bare


class TrialJudge:
    """Executes detected rectangles on the scenes of a dataset this module wrote: the same simulated
    grasp trial that labelled it, on the very scene of the image (the simulated counterpart of the
    thesis's robot experiments, sec. 2.8). `for_data` gives None for any other directory (real Cornell)."""

    def __init__(self, seed: int, viewpoints: str = "fixed", objects: str | None = None) -> None:
        self.seed, self.viewpoints, self.objects = seed, viewpoints, objects
        self._image: tuple[int, tuple] | None = None
        self._outcomes: dict[tuple, bool] = {}  # the current image's executed rectangles (trials are deterministic)

    @classmethod
    def for_data(cls, root: Path) -> TrialJudge | None:
        try:
            manifest = json.loads((Path(root) / "manifest.json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            return None
        return cls(int(manifest.get("seed", 0)), str(manifest.get("viewpoints", "fixed")), manifest.get("objects"))

    def executes(self, index: int, rect: GraspRectangle) -> bool:
        """Whether the gripper, sent to `rect` in image `index`, lifts the object and holds it."""
        if self._image is None or self._image[0] != index:
            self._image, self._outcomes = (index, _scene(index, self.seed, self.viewpoints, objects=self.objects)), {}
        rig, person, _, frame, exact, _, _ = self._image[1]
        cx, cy = rect.center
        row = (cx, cy, rect.angle, rect.opening, rect.jaw)
        if row not in self._outcomes:  # rows of Table 2.3 often detect the same rectangle
            command = _grasp_of(np.array(row), exact, frame)
            self._outcomes[row] = command is not None and person.judge(rig.grasp(command)) == "held"
        return self._outcomes[row]


def _render_one(job: tuple[int, int, str, str, str | None]) -> dict:
    index, seed, out, viewpoints, objects = job
    from dlrobo_grasp.search import candidates, object_mask  # noqa: PLC0415

    rig, person, obj, frame, exact, rng, background = _scene(index, seed, viewpoints, background=True, objects=objects)
    record = {"index": index, "object_id": obj["object_id"], "category": obj["category"], "name": obj["name"],
              "viewpoints": viewpoints, "version": VERSION}  # fmt: skip
    try:
        found = object_mask(frame.rgb, background.rgb)
        rows = candidates(found, exact, frame.intrinsics.fx)
    except BadInputError as exc:
        return {**record, "skipped": str(exc)}
    positives, negatives = [], []
    order = trial_order(rows, found.mask, rng)
    for k in order:
        command = _grasp_of(rows[k], exact, frame)
        if command is not None:
            held = person.judge(rig.grasp(command)) == "held"
            (positives if held else negatives).append(GraspRectangle.from_center(*rows[k]))
    negatives = negatives[: max(MIN_NEGATIVES, len(positives))]
    if not positives:
        return {**record, "skipped": "no grasp trial succeeded"}
    root, n = Path(out), f"{index:04d}"
    atomic_write_bytes(root / f"pcdb_{n}.png", encode_png(np.ascontiguousarray(background.rgb[..., ::-1])))
    cornell.write_pcd(root / f"pcd{n}.txt", cornell.camera_points(frame.depth, frame.intrinsics))
    cornell.write_rectangles(root / f"pcd{n}cpos.txt", positives)
    cornell.write_rectangles(root / f"pcd{n}cneg.txt", negatives)
    atomic_write_bytes(
        root / f"pcd{n}r.png", encode_png(np.ascontiguousarray(frame.rgb[..., ::-1]))
    )  # last: marks done
    return {**record, "positives": len(positives), "negatives": len(negatives), "trials": len(order)}


def generate(
    out: Path,
    preset: str = "cornell",
    seed: int = 0,
    workers: int | Pool = 1,
    progress: Callable[[int, int], None] | None = None,
    viewpoints: str = "fixed",
    objects: Path | None = None,
) -> dict:
    """Render and label the dataset into `out` (resuming what is there); returns the manifest. `objects`: a
    directory of meshes to draw the objects from instead of the procedural library."""
    if preset not in PRESETS:
        raise BadInputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    if viewpoints not in VIEWPOINTS:
        raise BadInputError(f"viewpoints must be one of {', '.join(VIEWPOINTS)}, got {viewpoints!r}")
    shelf = None
    if objects is not None:
        shelf = str(Path(objects).resolve())
        lab(objects=shelf)  # every mesh read and decomposed (cached) before any image: a bad one is an error now
    out = output_directory(out, FORMAT)
    total = PRESETS[preset]
    with RecordLog(out / "records.jsonl", {"seed": seed, **({"objects": shelf} if shelf else {})}) as log:
        done = log.load(lambda r: "skipped" in r or (out / f"pcd{int(r['index']):04d}r.png").exists())
        other = {r.get("viewpoints", "fixed") for r in done.values()} - {viewpoints}
        if other:
            raise BadInputError(f"{out} holds images with {other.pop()} viewpoints; resume it with the same setting")
        older = {r.get("version", 3) for r in done.values()} - {VERSION}
        if older:
            raise BadInputError(f"{out} holds images labelled by dataset version {older.pop()} (this is {VERSION}); "
                                "generate into a new directory")  # fmt: skip
        if progress:
            progress(len(done), total)
        jobs = [(i, seed, str(out), viewpoints, shelf) for i in range(total) if i not in done]
        for rec in map_jobs(_render_one, jobs, workers):
            log.append(rec)
            done[rec["index"]] = rec
            if progress:
                progress(len(done), total)
    kept = [done[i] for i in range(total) if "skipped" not in done[i]]
    atomic_write_bytes(out / "z.txt", "".join(f"{r['index']} {r['object_id']} {r['name']}\n" for r in kept).encode())
    atomic_write_bytes(
        out / "backgroundMapping.txt",
        "".join(f"pcd{r['index']:04d}r.png pcdb_{r['index']:04d}.png\n" for r in kept).encode(),
    )
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "preset": preset,
        "viewpoints": viewpoints,
        "seed": seed,
        "objects": shelf,
        "images": kept,
        "skipped": [done[i] for i in range(total) if "skipped" in done[i]],
        "positives": sum(r["positives"] for r in kept),
        "negatives": sum(r["negatives"] for r in kept),
    }
    atomic_write_json(out / "manifest.json", manifest)
    return manifest

"""`dlrobo grasp dataset generate`: a Cornell-format grasping dataset rendered and labelled in SAPIEN.

Image i is drawn from the seed sequence (seed, i): an object of the object set (its id is the object id of
z.txt), placed on the table at a random position and yaw, seen by the Kinect-like camera (with its noise
and missing returns), plus the bare table as background image. The object set is "household" by default
(real meshes and textured procedural objects, framed as Cornell's frames are: the camera 0.60 m from the
table at 70 degrees, the table's texture and the light drawn per image; see docs/grasp.md) or "primitives"
(the flat-coloured primitive library of dataset version 5 and its camera, 0.59 m at 62 degrees). Candidate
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
from dataclasses import dataclass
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

FORMAT, VERSION = "dlrobo-grasp-dataset", 7  # 4: spread trials, every success kept; 5: rendered by the lab backend;
# 6: object sets (household by default) with their framing; 7: household objects sized as Cornell's
REPLAYABLE = {"household": 7}  # the oldest dataset version of an object set whose scenes this code rebuilds
PRESETS = {"cornell": 1000, "medium": 500, "small": 200, "tiny": 3}
VIEWPOINTS = ("fixed", "varied")
MAX_TRIALS, MIN_NEGATIVES = 192, 12
LAB = "tabletop-lab"  # the backend that renders and labels the dataset
DATASET_CAMERA_EYE = (-0.28, 0.0, 0.52)  # the primitives' fixed viewpoint, table frame: 0.59 m away, 62 deg down
CORNELL_CAMERA_EYE = (-0.205, 0.0, 0.564)  # the household set's: 0.60 m away, 70 deg down (docs/grasp.md)
OBJECT_SETS = ("household", "primitives")
_STATE: dict = {}


def _grasp_of(rect: GraspRectangle, depth: np.ndarray, frame: RGBDFrame) -> GraspCommand | None:
    """The top-down grasp a rectangle stands for (`dlrobo_grasp.robot.top_down_grasp`, table at z = 0), the
    jaws opened to the rectangle's opening, as a GraspCommand in the rig's table frame."""
    cx, cy = rect.center
    grasp = top_down_grasp(np.array([cx, cy, rect.angle, rect.opening, rect.jaw]), depth, frame.to_world)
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


def lab(name: str = LAB, objects: str | None = None, object_set: str = "household"):
    """(the connected labelling rig, its experimenter), one per process: the `tabletop-lab` backend by default,
    with the object set `object_set` or the meshes of the directory `objects`."""
    from dlrobo.capabilities import DatasetExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for, open_backend  # noqa: PLC0415

    key = (name, objects, _listing(objects), object_set)
    if _STATE.get("key") != key:
        shelf = {"objects": objects} if objects else {"object_set": object_set}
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


@dataclass(frozen=True)
class Recipe:
    """How a dataset's images are drawn, as its manifest records it: `object_set` ("household" or
    "primitives"), `objects` (a directory of meshes instead, or None), `viewpoints` ("fixed" or "varied"),
    `clutter` (objects near the frame's edges), `seed`. Datasets of version 5 and earlier were drawn from the
    primitives or a mesh directory, seen from the primitives' camera on the plain table."""

    seed: int = 0
    viewpoints: str = "fixed"
    object_set: str = "household"
    objects: str | None = None
    clutter: int = 0

    @property
    def staged(self) -> bool:  # the table and light drawn per image, the Cornell-like camera
        return self.object_set == "household"

    @classmethod
    def of(cls, manifest: dict) -> Recipe:
        legacy = int(manifest.get("version", 0)) < 6
        return cls(int(manifest.get("seed", 0)), str(manifest.get("viewpoints", "fixed")),
                   "primitives" if legacy else str(manifest.get("object_set", "household")),
                   manifest.get("objects"), int(manifest.get("clutter", 0)))  # fmt: skip


def _scene(index: int, recipe: Recipe, background: bool = False):
    """(rig, experimenter, object, frame, exact depth, rng, background frame or None) of image `index`: the
    recipe of the module docstring, shared by the generation and by `TrialJudge`. `recipe.viewpoints`: "fixed"
    (the set's camera) or "varied" (`viewpoint`, drawn after the object and its placement)."""
    if recipe.viewpoints not in VIEWPOINTS:
        raise BadInputError(f"viewpoints must be one of {', '.join(VIEWPOINTS)}, got {recipe.viewpoints!r}")
    rig, person = lab(objects=recipe.objects, object_set=recipe.object_set)
    rng = np.random.default_rng([recipe.seed, index])
    catalogue = person.catalogue()
    obj = catalogue[int(rng.integers(len(catalogue)))]
    x, y, yaw = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0, 2 * np.pi)
    eye = CORNELL_CAMERA_EYE if recipe.staged else DATASET_CAMERA_EYE
    person.look(*(viewpoint(rng) if recipe.viewpoints == "varied" else (eye, (0.0, 0.0, 0.0))))
    noise = int(rng.integers(2**31))
    if recipe.staged:
        person.stage(noise + 2, recipe.clutter)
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
    thesis's robot experiments, sec. 2.8). `for_data` gives None for any other directory (real Cornell) and for
    a set drawn from an earlier recipe of its object set (a household set of version 6)."""

    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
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
        recipe = Recipe.of(manifest)
        if int(manifest.get("version", 0)) < REPLAYABLE.get(recipe.object_set, 0):
            return None  # drawn from an earlier recipe of its object set: its scenes cannot be rebuilt
        return cls(recipe)

    def executes(self, index: int, rect: GraspRectangle) -> bool:
        """Whether the gripper, sent to `rect` in image `index`, lifts the object and holds it."""
        if self._image is None or self._image[0] != index:
            self._image, self._outcomes = (index, _scene(index, self.recipe)), {}
        rig, person, _, frame, exact, _, _ = self._image[1]
        rect = cornell.as_written(rect)  # a detection: as its file would hold it; a label: unchanged
        row = tuple(rect.corners.ravel())
        if row not in self._outcomes:  # rows of Table 2.3 often detect the same rectangle
            command = _grasp_of(rect, exact, frame)
            self._outcomes[row] = command is not None and person.judge(rig.grasp(command)) == "held"
        return self._outcomes[row]


def _render_one(job: tuple[int, str, Recipe]) -> dict:
    index, out, recipe = job
    from dlrobo_grasp.search import candidates, object_mask  # noqa: PLC0415

    rig, person, obj, frame, exact, rng, background = _scene(index, recipe, background=True)
    record = {"index": index, "object_id": obj["object_id"], "category": obj["category"], "name": obj["name"],
              "viewpoints": recipe.viewpoints, "version": VERSION}  # fmt: skip
    try:
        depths = (frame.depth, background.depth) if recipe.staged else (None, None)  # white on white: by depth too
        found = object_mask(frame.rgb, background.rgb, *depths)
        rows = candidates(found, exact, frame.intrinsics.fx)
    except BadInputError as exc:
        return {**record, "skipped": str(exc)}
    positives, negatives = [], []
    order = trial_order(rows, found.mask, rng)
    for k in order:
        rect = cornell.as_written(GraspRectangle.from_center(*rows[k]))  # executed as the file will hold it
        command = _grasp_of(rect, exact, frame)
        if command is not None:
            held = person.judge(rig.grasp(command)) == "held"
            (positives if held else negatives).append(rect)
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
    object_set: str = "household",
    clutter: int = 0,
) -> dict:
    """Render and label the dataset into `out` (resuming what is there); returns the manifest. `objects`: a
    directory of meshes to draw the objects from instead of `object_set`; `clutter`: objects near the
    frame's edges (household set only)."""
    if preset not in PRESETS:
        raise BadInputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    if viewpoints not in VIEWPOINTS:
        raise BadInputError(f"viewpoints must be one of {', '.join(VIEWPOINTS)}, got {viewpoints!r}")
    if object_set not in OBJECT_SETS:
        raise BadInputError(f"object set must be one of {', '.join(OBJECT_SETS)}, got {object_set!r}")
    if not 0 <= clutter <= 6 or (clutter and object_set != "household"):
        raise BadInputError(f"clutter must be 0-6 objects, with the household set only (got {clutter})")
    shelf = None if objects is None else str(Path(objects).resolve())
    recipe = Recipe(seed, viewpoints, object_set, shelf, clutter)
    described = describe(recipe)  # opens the rig: every mesh read and decomposed (cached) before any image
    out = output_directory(out, FORMAT)
    total = PRESETS[preset]
    head = {"seed": seed, "objects": shelf, "object_set": object_set, "clutter": clutter}
    with RecordLog(out / "records.jsonl", head) as log:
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
        jobs = [(i, str(out), recipe) for i in range(total) if i not in done]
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
        "object_set": object_set,
        "clutter": clutter,
        "object_set_description": described,
        "images": kept,
        "skipped": [done[i] for i in range(total) if "skipped" in done[i]],
        "positives": sum(r["positives"] for r in kept),
        "negatives": sum(r["negatives"] for r in kept),
    }
    atomic_write_json(out / "manifest.json", manifest)
    return manifest


def describe(recipe: Recipe) -> dict:
    """What the recipe's object set holds, as the labelling rig's experimenter tells it: its name, how many
    objects of each origin, the packages its meshes come from with their licences, and a one-line notice
    per package that is missing (the set then holds the procedural objects alone)."""
    return lab(objects=recipe.objects, object_set=recipe.object_set)[1].describe()


def object_set_of(root: str | Path) -> str:
    """The object set a dataset directory was drawn from, as its manifest says ("household", "primitives",
    "meshes of DIR"), or "not generated by dlrobo" (a real Cornell or Jacquard tree)."""
    try:
        manifest = json.loads((Path(root) / "manifest.json").read_text())
    except (OSError, ValueError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        return "not generated by dlrobo"
    recipe = Recipe.of(manifest)
    return f"meshes of {recipe.objects}" if recipe.objects else recipe.object_set

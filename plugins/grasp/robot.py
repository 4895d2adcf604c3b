"""`dlrobo grasp run`: detected grasps executed by a robot, sec. 2.8's protocol (docs/grasp.md describes it).

A background frame of the empty table (its depth gives the table's height); then per trial the
experimenter places one object inside a 25 cm square, the robot takes one RGB-D frame, the two-stage
detector's best rectangle becomes a GraspCommand in the robot's base frame (`grasp_command`: top-down by
default, or sec. 2.8's surface-normal rule), and the robot executes it; the experimenter judges the
outcome. As in the thesis, only placements with a viable grasp count (up to VIABILITY_GRASPS hand-chosen
grasps, PLACEMENT_TRIES placements, else "not graspable"), Baxter's gripper setting is pre-selected per
object, and an unreachable rectangle falls through to the next-ranked one (FALL_THROUGH).

This module talks to the robot only through its capabilities (RGBDCamera, Grasper) and to the
experimenter only through its role (TabletopExperimenter): it never imports a simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, Pose, RGBDFrame
from dlrobo_grasp.rectangles import GraspRectangle

SQUARE_M = 0.25  # objects are placed inside this square around the workspace centre
PLACEMENT_TRIES = 5  # placements drawn for a trial until one has a viable grasp
VIABILITY_GRASPS = 48  # hand-chosen grasps tried to find whether a placement has a viable one
TOP_DOWN = np.array([0.0, 0.0, -1.0])
CAUSES = ("held", "dropped", "unreachable", "collision", "no detection")
FALL_THROUGH = 5  # ranked rectangles tried in turn while the best ones are out of the arm's reach
THESIS_SUCCESS = {"pr2": 0.89, "baxter": 0.84}  # Tables 2.4 and 2.5, 100 trials each
LABEL_DEPTH_M = 0.02  # the labelling trials' fingertips: this far below the grasp point
ROBOT_DEPTH_M = 0.14 - 0.10  # sec. 2.8: driven 14 cm forwards from a pre-grasp 10 cm back
NORMAL_WINDOW_PX = 5  # the surface normal is averaged over the (2r + 1)^2 pixels around the closest point
NORMAL_DEPTH_BAND_M = 0.02  # of which those within this depth of it
APPROACHES = ("top-down", "normal")
MAX_APPROACH_TILT_DEG = 60.0  # the approach leans at most this far from straight down (the arm reaches from above)


def top_down_grasp(row, depth: np.ndarray, to_world: Callable, table_z: float = 0.0, below_m: float = LABEL_DEPTH_M):
    """(x, y, fingertip z, yaw of the opening axis, opening), metres and radians, of the top-down grasp a
    rectangle (cx, cy, angle, opening, jaw in pixels) stands for: its centre, its opening axis on the
    object's surface, and the fingertips `below_m` below the highest point of the rectangle's central third
    (the labelling trials' 2 cm by default), but at least 4 mm above the table. None where the depth is
    missing."""
    cx, cy, angle, opening, jaw = (float(v) for v in row)
    axis = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-axis[1], axis[0]])
    z_centre = depth[int(cy), int(cx)]
    if not np.isfinite(z_centre):
        return None
    ends = to_world(
        np.array([cx - axis[0] * opening / 2, cx + axis[0] * opening / 2]),
        np.array([cy - axis[1] * opening / 2, cy + axis[1] * opening / 2]),
        np.array([z_centre, z_centre]),
    )
    t, s = np.meshgrid(np.linspace(-opening / 6, opening / 6, 7), np.linspace(-jaw / 2, jaw / 2, 7))
    u = np.clip((cx + t * axis[0] + s * normal[0]).astype(int), 0, depth.shape[1] - 1).ravel()
    v = np.clip((cy + t * axis[1] + s * normal[1]).astype(int), 0, depth.shape[0] - 1).ravel()
    z = depth[v, u]
    ok = np.isfinite(z)
    if not ok.any():
        return None
    top = float(to_world(u[ok], v[ok], z[ok])[:, 2].max())
    centre = to_world(np.array([cx]), np.array([cy]), np.array([z_centre]))[0]
    d = ends[1] - ends[0]
    return (
        float(centre[0]),
        float(centre[1]),
        max(table_z + 0.004, top - below_m),
        float(np.arctan2(d[1], d[0])),
        float(np.hypot(d[0], d[1])),
    )


def approach_grasp(row, frame: RGBDFrame, table_z: float, past_m: float = ROBOT_DEPTH_M):
    """(where the fingertips end, the approach vector, the opening axis), metres in the robot's frame, of
    the grasp sec. 2.8 makes of a rectangle (cx, cy, angle, opening, jaw in pixels): the grasping point is
    the rectangle's centre at the depth of the closest point in its central third, the approach is against
    the surface normal averaged around that point (leaning at most MAX_APPROACH_TILT_DEG from straight
    down), the gripper turned about it to the rectangle's opening axis, and the fingertips end `past_m`
    past the grasping point along the approach (never lower than 4 mm above the table). None where the
    depth is missing."""
    cx, cy, angle, opening, jaw = (float(v) for v in row)
    depth = frame.depth
    h, w = depth.shape
    axis = np.array([np.cos(angle), np.sin(angle)])
    across = np.array([-axis[1], axis[0]])
    t, s = np.meshgrid(np.linspace(-opening / 6, opening / 6, 7), np.linspace(-jaw / 2, jaw / 2, 7))
    u = np.clip((cx + t * axis[0] + s * across[0]).astype(int), 0, w - 1).ravel()
    v = np.clip((cy + t * axis[1] + s * across[1]).astype(int), 0, h - 1).ravel()
    z = depth[v, u]
    if not np.isfinite(z).any():
        return None
    k = int(np.nanargmin(z))
    u0, v0, z0 = int(u[k]), int(v[k]), float(z[k])
    point = frame.to_world(np.array([cx]), np.array([cy]), np.array([z0]))[0]
    r = NORMAL_WINDOW_PX
    vv, uu = np.mgrid[max(v0 - r, 0) : min(v0 + r + 1, h), max(u0 - r, 0) : min(u0 + r + 1, w)]
    zz = depth[vv, uu]
    near = np.isfinite(zz) & (np.abs(zz - z0) < NORMAL_DEPTH_BAND_M)  # the surface around it, not what is behind
    approach = TOP_DOWN.copy()
    if near.sum() >= 6:
        pts = frame.to_world(uu[near], vv[near], zz[near])
        normal = np.linalg.svd(pts - pts.mean(axis=0))[2][2]  # the least-spread direction of the patch
        if normal @ (frame.camera_pose.position - point) < 0:
            normal = -normal  # out of the surface, towards the camera
        approach = -normal
    tilt = np.arccos(np.clip(-approach[2], -1.0, 1.0))
    limit = np.deg2rad(MAX_APPROACH_TILT_DEG)
    if tilt > limit:
        level = approach[:2] / np.linalg.norm(approach[:2])
        approach = np.array([np.sin(limit) * level[0], np.sin(limit) * level[1], -np.cos(limit)])
    ends = frame.to_world(
        np.array([cx - axis[0] * opening / 2, cx + axis[0] * opening / 2]),
        np.array([cy - axis[1] * opening / 2, cy + axis[1] * opening / 2]),
        np.array([z0, z0]),
    )
    d = ends[1] - ends[0]
    opening_axis = d - (d @ approach) * approach
    if np.linalg.norm(opening_axis) < 1e-9:
        return None
    end = point + past_m * approach
    lowest = table_z + 0.004
    if end[2] < lowest:  # stop where the fingertips are 4 mm above the table
        end = point + approach * (point[2] - lowest) / -approach[2]
    return end, approach, opening_axis / np.linalg.norm(opening_axis)


def grasp_command(rect: GraspRectangle, frame: RGBDFrame, table_z: float, opening_m: float = 0.08,
                  approach: str = "top-down") -> GraspCommand | None:  # fmt: skip
    """The GraspCommand (robot base frame) that executes a detected rectangle in `frame`, the gripper
    opened to `opening_m` (its setting's full width), the fingertips ROBOT_DEPTH_M past the grasp point.
    `approach`: "top-down" (straight down at the rectangle's centre, past the highest point of its central third) or
    "normal" (sec. 2.8's surface-normal approach, `approach_grasp`). None without depth.
    """
    if approach not in APPROACHES:
        raise BadInputError(f"approach must be one of {', '.join(APPROACHES)}, got {approach!r}")
    cx, cy = rect.center
    row = [cx, cy, rect.angle, rect.opening, rect.jaw]
    if approach == "top-down":
        grasp = top_down_grasp(row, frame.depth, frame.to_world, table_z, below_m=ROBOT_DEPTH_M)
        if grasp is None:
            return None
        x, y, z, yaw, _ = grasp
        return GraspCommand(Pose.from_yaw([x, y, z], yaw), TOP_DOWN, opening_m)
    grasp = approach_grasp(row, frame, table_z)
    if grasp is None:
        return None
    end, vector, opening_axis = grasp
    down = -vector  # the pose's z axis points back along the approach, its x axis along the opening
    pose = Pose.from_matrix(end, np.stack([opening_axis, np.cross(down, opening_axis), down], axis=1))
    return GraspCommand(pose, vector, opening_m)


def table_height(background: RGBDFrame) -> float:
    """The table top's height from the empty-table frame: the median height of the central pixels."""
    h, w = background.depth.shape
    v, u = np.mgrid[h // 4 : 3 * h // 4 : 8, w // 4 : 3 * w // 4 : 8]
    z = background.depth[v, u]
    ok = np.isfinite(z)
    if ok.sum() < 10:
        raise BadInputError("the background frame shows too little of the table to find its height")
    return float(np.median(background.to_world(u[ok], v[ok], z[ok])[:, 2]))


@dataclass(frozen=True)
class Trial:
    number: int
    object_id: int
    category: str
    name: str
    setting: str
    probability: float
    held: bool
    rectangle: list | None  # corners in pixels, None when nothing was detected
    note: str = ""
    cause: str = ""  # held, dropped, unreachable, collision, no detection (not graspable: the placement's)


def run_trials(robot, detector, robot_name: str, trials: int, objects: int, seed: int,
               log: Callable[[str], None] = print, keep_frames: int = 0, approach: str = "top-down",
               experimenter=None, film: dict | None = None) -> tuple[list[Trial], list]:  # fmt: skip
    """Run `trials` grasp trials over `objects` objects on a connected robot (an RGBDCamera and Grasper);
    returns the trials and up to `keep_frames` (frame, trial) pairs for pictures. The experimenter (the
    simulator's, else the person at the keyboard: `dlrobo.compose.experimenter_for`) places the objects and
    judges the outcomes. `approach` is how the detected grasps are executed (`grasp_command`); the
    experimenter's hand-chosen grasps are top-down whatever it is, so the placements are the same for both.
    `film`: a dict filled with the first trial that got to the close, filmed by the experimenter (its
    `footage()`: outside views "close", "lift" and the "film" sequence) with the head-camera "frame"
    and the "trial"."""
    from dlrobo.capabilities import TabletopExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for  # noqa: PLC0415
    from dlrobo_grasp.detectors import GraspQuery  # noqa: PLC0415

    if trials < 1 or objects < 1:
        raise BadInputError("--trials and --distinct must be at least 1")
    if approach not in APPROACHES:
        raise BadInputError(f"--approach must be one of {', '.join(APPROACHES)}, got {approach!r}")
    lab = experimenter or experimenter_for(robot, TabletopExperimenter)
    if film is not None:
        if not callable(getattr(lab, "film", None)):
            raise BadInputError("this robot's experimenter cannot film the trials (a simulator's can)")
        lab.film(True)
    rng = np.random.default_rng([seed, 28])
    settings = settings_of(robot)
    catalogue = lab.catalogue()
    chosen = [catalogue[int(k)] for k in rng.choice(len(catalogue), size=min(objects, len(catalogue)), replace=False)]
    lab.clear()
    background = robot.capture_rgbd()
    table_z = table_height(background)
    done: list[Trial] = []
    frames: list = []
    preselected: dict[int, str] = {}
    for number in range(trials):
        obj = chosen[number % len(chosen)]
        record = {"number": number, "object_id": obj["object_id"], "category": obj["category"], "name": obj["name"]}
        if obj["object_id"] not in preselected:
            preselected[obj["object_id"]] = preselect_setting(robot, lab, obj["object_id"], background, table_z,
                                                              settings, seed)  # fmt: skip
        setting = preselected[obj["object_id"]]
        seen = 0  # placements where the object was segmented and some candidate fits the gripper setting
        for attempt in range(PLACEMENT_TRIES):
            x, y = rng.uniform(-SQUARE_M / 2, SQUARE_M / 2, 2)
            yaw, noise = float(rng.uniform(0, 2 * np.pi)), (seed * 100_003 + number) * 8 + attempt
            lab.place(obj["object_id"], float(x), float(y), yaw, noise)
            frame = robot.capture_rgbd()
            mask, searched = _candidates(frame, background, {setting: settings[setting]})
            seen += bool(searched)
            if searched and lab.viable(_hand_chosen(frame, mask, settings[setting], searched[setting], table_z, rng),
                                       setting):  # fmt: skip
                break
        else:
            trial = Trial(**record, setting="", probability=0.0, held=False, rectangle=None, note="not graspable",
                          cause="not graspable")  # fmt: skip
            done.append(trial)
            why = (
                "no viable grasp"
                if seen == PLACEMENT_TRIES
                else f"no candidate in {PLACEMENT_TRIES - seen} of the frames"
            )
            log(f"trial {number + 1}/{trials}: {obj['name']} ({obj['category']}) not graspable in "
                f"{PLACEMENT_TRIES} placements ({why})")  # fmt: skip
            continue
        rows = searched[setting]  # a viable placement has candidates
        det = detector.detect(GraspQuery(frame.rgb, frame.depth, frame.intrinsics.fx, rows, mask))
        robot.select_gripper(setting)
        rect, outcome_held, note, cause = det.rectangle, False, "", "no detection"
        for k, rect in enumerate(det.rectangles[:FALL_THROUGH]):  # an unreachable one falls through to the next
            command = grasp_command(rect, frame, table_z, settings[setting][1], approach)
            if command is None:
                note, cause = "no depth at the detected grasp", "no detection"
                continue
            cause = lab.judge(robot.grasp(command))
            outcome_held = cause == "held"
            note = f"rank {k + 1}" if k else ""
            if cause != "unreachable":
                break
        trial = Trial(**record, setting=setting, probability=det.probability, held=outcome_held,
                      rectangle=rect.corners.round(2).tolist(), note=note, cause=cause)  # fmt: skip
        done.append(trial)
        if len(frames) < keep_frames:
            frames.append((frame.rgb, trial))
        if film is not None and not film:
            footage = lab.footage()
            if footage:
                film.update(footage, frame=frame.rgb, trial=trial)
                lab.film(False)
        extra = "".join(f", {v}" for v in (trial.setting, trial.cause, trial.note) if v)
        verdict = "held" if trial.held else "failed"
        log(f"trial {number + 1}/{trials}: {obj['name']} ({obj['category']}) {verdict}{extra}")
    return done, frames


def settings_of(robot) -> dict[str, tuple[float, float]]:
    """The robot's gripper settings, name -> (smallest, largest) opening in metres: the search space each
    constrains the detector to (Fig. 2.10). From the backend (a Grasper), never from its name."""
    return {name: (float(closed), float(widest)) for name, (widest, closed) in robot.gripper_settings.items()}


def preselect_setting(robot, lab, object_id: int, background: RGBDFrame, table_z: float,
                      settings: dict[str, tuple[float, float]], seed: int) -> str:  # fmt: skip
    """The gripper setting the experimenter pre-selects for an object (sec. 2.8, Baxter), with the object at
    the square's centre and up to VIABILITY_GRASPS hand-chosen grasps per setting to judge by."""
    if len(settings) == 1:
        return next(iter(settings))
    lab.place(object_id, 0.0, 0.0, 0.0, seed)
    frame = robot.capture_rgbd()
    mask, searched = _candidates(frame, background, settings)
    rng = np.random.default_rng([seed, 29, object_id])
    tries = {s: _hand_chosen(frame, mask, settings[s], rows, table_z, rng) for s, rows in searched.items()}
    return lab.setting_for(object_id, tries) if tries else next(iter(settings))


def _candidates(frame: RGBDFrame, background: RGBDFrame,
                settings: dict[str, tuple[float, float]]) -> tuple[np.ndarray | None, dict]:  # fmt: skip
    """(the object's mask, the candidate rows of each gripper setting that has any); (None, {}) without an
    object."""
    from dlrobo_grasp.search import candidates, object_mask  # noqa: PLC0415

    try:
        obj = object_mask(frame.rgb, background.rgb, frame.depth, background.depth)
    except BadInputError:
        return None, {}
    found = {}
    for setting, span in settings.items():
        try:
            found[setting] = candidates(obj, frame.depth, frame.intrinsics.fx, span)
        except BadInputError:
            continue  # nothing fits this gripper setting here
    return obj.mask, found


def _hand_chosen(frame: RGBDFrame, mask, span: tuple[float, float], rows: np.ndarray, table_z: float,
                 rng: np.random.Generator):  # fmt: skip
    """Up to VIABILITY_GRASPS hand-chosen top-down grasps (GraspCommands, lazily) of one gripper setting:
    the rectangles a person labelling Cornell would draw first (`trial_order`)."""
    from dlrobo_grasp.dataset import trial_order  # noqa: PLC0415

    for k in trial_order(rows, mask, rng)[:VIABILITY_GRASPS]:
        command = grasp_command(GraspRectangle.from_center(*rows[k]), frame, table_z, span[1])
        if command is not None:
            yield command


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (float(centre - half), float(centre + half))


def summary(trials: list[Trial], robot_name: str, robot_model: str) -> dict:
    """Success over the trials with a viable placement (the thesis's rate), with its 95% interval."""
    counted = [t for t in trials if t.note != "not graspable"]
    held = sum(t.held for t in counted)
    low, high = wilson_interval(held, len(counted))
    by_category: dict[str, list[bool]] = {}
    for t in counted:
        by_category.setdefault(t.category, []).append(t.held)
    return {
        "robot": robot_name,
        "trials": len(counted),
        "not_graspable": len(trials) - len(counted),
        "success": held / len(counted) if counted else float("nan"),
        "ci95": [low, high],
        "thesis_success": THESIS_SUCCESS.get(robot_name),
        "by_category": {c: {"trials": len(v), "success": float(np.mean(v))} for c, v in sorted(by_category.items())},
        "settings": {s: sum(t.setting == s for t in trials) for s in dict.fromkeys(t.setting for t in trials) if s},
        "robot_model": robot_model,
        "causes": {c: sum(t.cause == c for t in counted) for c in CAUSES},
        "rows": [t.__dict__ for t in trials],
    }

"""`dlrobo avoid fly`: obstacle avoidance by the AirRobot over MAVLink (secs 4.5, 4.6.2; Table 4.2).

Manoeuvre library (sec. 4.5): motions paired with visual-space masks, a fixed preference order per
obstacle class (vertical obstacles, trees and poles: diagonal-left, diagonal-right, forwards; horizontal
ones, fences: forwards, upwards). A motion's mask is the image region its flight corridor covers: the
vehicle's cross-section (its radius plus a margin) swept along the path from 2 to 10 m ahead and
projected through the vehicle's camera, below the image's top third (the thesis's controller ignored
the top, where distant clutter gave false positives). The climb of "upwards" rises out of the view, so
its mask is empty: with a fence ahead the vehicle goes forwards if the fence is below its corridor and
up otherwise. A motion is safe when fewer than `threshold` pixels inside its mask are
labelled obstacle; the first safe one in preference order is flown, as a fixed motion plan (position
targets over MAVLink); with none safe the vehicle holds.

A trial (sec. 4.6.2): the vehicle hovers 2-10 m from an obstacle of the class (the dataset's scenes; as
the thesis placed its robot where a way round existed, a scene whose ground truth leaves no motion safe
is redrawn, up to 5 times, and counted), takes one image, labels it with the class's model (spatially
varying, BP as spiking neurons on the chip), picks a motion and flies it. Success rates as in Table 4.2:
- classification: the predicted map gives every motion of the library the same safe / unsafe verdict as
  the simulator's ground-truth segmentation through the same masks;
- motion: the chosen motion is the one the ground-truth labels would choose;
- overall: the chosen motion was flown without touching anything (SIM_COLLIDED stays 0).
`library`: where the ground-truth choice differs from ours it is flown too, so the table also says how
often the manoeuvre library with perfect labels avoids the obstacle; `blind`: the class's first motion,
flown without looking at the image, says what perception adds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlrobo.files import figure_png, write_results
from dlrobo.types import PositionTarget

#: motion -> waypoints (forward, left, up) in metres from the start, in the vehicle's frame
MOTIONS = {
    "diagonal-left": [(10.0, 7.0, 0.0)],  # 35 deg off the heading: clears a 2 m canopy 5 m ahead
    "diagonal-right": [(10.0, -7.0, 0.0)],
    "forwards": [(10.0, 0.0, 0.0)],
    "upwards": [(0.0, 0.0, 3.0), (10.0, 0.0, 3.0)],
}
PREFERENCE = {
    "trees": ("diagonal-left", "diagonal-right", "forwards"),
    "poles": ("diagonal-left", "diagonal-right", "forwards"),
    "fences": ("forwards", "upwards"),
}
CORRIDOR_M = 0.5 + 0.3  # vehicle radius + margin
MASK_RANGE_M = (2.0, 10.0)  # the near to mid range the thesis avoids obstacles in
#: Table 4.2: class -> (tests, classification, motion, overall)
KEYS = ("classification", "motion", "overall", "library", "blind")
THESIS = {"trees": (20, 1.0, 0.95, 0.95), "fences": (25, 1.0, 1.0, 1.0), "poles": (8, 1.0, 0.875, 0.875)}


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fov_x_rad: float
    pitch_rad: float  # negative: looking down

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of points (N, 3) in the vehicle frame (forward, left, up), camera at the origin."""
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        fwd = points[:, 0] * c + points[:, 2] * s  # along the optical axis
        up = -points[:, 0] * s + points[:, 2] * c
        f = (self.width / 2) / math.tan(self.fov_x_rad / 2)
        u = self.width / 2 - f * points[:, 1] / fwd
        v = self.height / 2 - f * up / fwd
        return np.stack([u, v], axis=1)


def motion_mask(camera: CameraModel, motion: str) -> np.ndarray:
    """(H, W) bool: where the motion's corridor (the vehicle's cross-section swept along its path), 2-10 m
    ahead, appears in the image below its top third (the part the controller reads)."""
    import cv2  # noqa: PLC0415

    mask = np.zeros((camera.height, camera.width), np.uint8)
    start, r = np.zeros(3), CORRIDOR_M
    for end in map(np.asarray, MOTIONS[motion]):
        for t in np.linspace(0.0, 1.0, 60):
            p = start + t * (end - start)
            if not MASK_RANGE_M[0] <= p[0] <= MASK_RANGE_M[1]:
                continue
            corners = np.array([[p[0], p[1] + dy, p[2] + dz] for dy, dz in ((r, r), (-r, r), (-r, -r), (r, -r))])
            cv2.fillConvexPoly(mask, np.round(camera.project(corners)).astype(np.int32), 1)
        start = end
    mask[: camera.height // 3] = 0
    return mask.astype(bool)


def blocked_pixels(labels: np.ndarray, mask: np.ndarray) -> int:
    """Obstacle pixels inside the mask; labels on any grid (nearest-upsampled to the mask's size)."""
    import cv2  # noqa: PLC0415

    h, w = mask.shape
    big = cv2.resize(labels.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    return int((big & mask).sum())


def choose(labels: np.ndarray, masks: dict[str, np.ndarray], order: tuple[str, ...], threshold: int):
    """(the first safe motion in preference order or None, {motion: safe}); safe: fewer than
    `threshold` obstacle pixels inside the motion's mask."""
    safe = {m: blocked_pixels(labels, masks[m]) < threshold for m in order}
    return next((m for m in order if safe[m]), None), safe


def waypoints(motion: str, start_ned: np.ndarray) -> list[PositionTarget]:
    """The motion's fixed plan as local NED targets from the start (heading north)."""
    out = []
    for fwd, left, up in MOTIONS[motion]:
        out.append(PositionTarget(float(start_ned[0] + fwd), float(start_ned[1] - left), float(start_ned[2] - up)))
    return out


def fly(vehicle, lab, motion: str) -> bool:
    """Fly a motion from the current hover; True when nothing was touched (the experimenter `lab` says)."""
    start = vehicle.vehicle_state().position_ned
    for target in waypoints(motion, start):
        vehicle.fly_to(target)
    return not lab.collided()


def flight_experimenter(vehicle):
    """The simulated vehicle's experimenter (collisions, ground truth); a real vehicle has none: an error."""
    from dlrobo.capabilities import FlightExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for  # noqa: PLC0415

    return experimenter_for(vehicle, FlightExperimenter)


def _fly_each(vehicle, lab, scene: dict, flown: dict, motions) -> None:
    """Fill in `flown` (motion -> flown without touching anything; holding is no success) for motions not
    flown yet, each from the same hover after a reset."""
    for motion in motions:
        if motion not in flown:
            vehicle.reset(**scene)
            flown[motion] = fly(vehicle, lab, motion)


def trials(
    vehicle,
    detect: Callable[[np.ndarray, str], np.ndarray],
    classes: tuple[str, ...],
    n: int,
    seed: int,
    threshold: float,
    speedup: float,
    log: Callable[[str], None] = print,
) -> dict:
    camera = CameraModel(**vehicle.camera_model)
    lab = flight_experimenter(vehicle)
    rows, examples = [], {}
    masks = {m: motion_mask(camera, m) for m in MOTIONS}
    for cls in classes:
        order = PREFERENCE[cls]
        results, redrawn = [], 0
        for k in range(n):
            for draw in range(6):
                trial_seed = seed * 1000 + k + 100 * draw
                vehicle.reset(seed=trial_seed, obstacle_class=cls, speedup=speedup)
                truth = lab.ground_truth()
                ideal, true_safe = choose(truth, masks, order, threshold)
                if ideal is not None:
                    break
                redrawn += 1
            t0 = time.perf_counter()
            image = vehicle.capture_image()  # rendered by the vehicle, sent over MAVLink
            t1 = time.perf_counter()
            labels = detect(image, cls)
            t2 = time.perf_counter()
            chosen, safe = choose(labels, masks, order, threshold)
            flown = {None: False, **({chosen: fly(vehicle, lab, chosen)} if chosen is not None else {})}
            scene = {"seed": trial_seed, "obstacle_class": cls, "speedup": speedup}
            _fly_each(vehicle, lab, scene, flown, (ideal, order[0]))  # the ground truth's choice; blind: the first
            overall, library, blind = flown[chosen], flown[ideal], flown[order[0]]
            r = {"seed": trial_seed, "chosen": chosen, "ideal": ideal, "safe": safe, "true_safe": true_safe,
                 "classification": safe == true_safe, "motion": chosen == ideal, "overall": overall,
                 "library": library, "blind": blind, "obstacle_fraction": float(labels.mean()),
                 "frame_s": t1 - t0, "detect_s": t2 - t1}  # fmt: skip
            results.append(r)
            if k == 0:
                examples[cls] = (image, labels, truth, masks.get(chosen))
            log(f"{cls} {k + 1}/{n}: chose {chosen or 'hold'} (labels say {ideal or 'hold'}); "
                f"{'avoided' if overall else 'FAILED'}")  # fmt: skip
        rows.append({
            "class": cls, "tests": n,
            **{key: float(np.mean([r[key] for r in results])) for key in KEYS},
            "held": sum(r["chosen"] is None for r in results), "redrawn": redrawn,
            "thesis": dict(zip(("tests", "classification", "motion", "overall"), THESIS[cls], strict=True)),
            "trials": results,
        })  # fmt: skip
    total = sum(r["tests"] for r in rows)
    summary = {key: sum(r[key] * r["tests"] for r in rows) / total for key in KEYS}
    every = [t for r in rows for t in r["trials"]]
    timing = {"frame_s": float(np.median([t["frame_s"] for t in every])),
              "detect_s": float(np.median([t["detect_s"] for t in every]))}  # fmt: skip
    return {"rows": rows, "total": {"tests": total, **summary}, "timing": timing, "threshold": threshold, "seed": seed,
            "link_errors": vehicle.link_errors, "image_retries": vehicle.image_retries, "signed": vehicle.signed,
            "signature_drops": vehicle.signature_drops, "examples": examples}  # fmt: skip


#: Fig. 4.8: the fence and pole models run on every frame, a motion must be safe under both
SERIES_MODELS = ("fences", "poles")
SERIES_ORDER = ("forwards", "diagonal-left", "diagonal-right", "upwards")
COURSE_M, MAX_STEPS = 25.0, 6


def series(vehicle, detect, runs: int, seed: int, threshold: int, speedup: float, log=print) -> dict:
    """Fig. 4.8's experiment: a fence then a pole on the way; at each stop one frame, both class models,
    the first motion safe under both (forwards, diagonal-left, diagonal-right, upwards), flown, the heading
    kept north; success when the vehicle is 25 m on without touching anything, within 6 motions."""
    camera = CameraModel(**vehicle.camera_model)
    lab = flight_experimenter(vehicle)
    masks = {m: motion_mask(camera, m) for m in MOTIONS}
    results, example = [], None
    for k in range(runs):
        vehicle.reset(seed=seed * 1000 + k, obstacle_class="series", speedup=speedup)
        start = vehicle.vehicle_state().position_ned
        path, steps, outcome = [start.tolist()], [], "stopped"
        for _ in range(MAX_STEPS):
            image = vehicle.capture_image()
            labels = {m: detect(image, m) for m in SERIES_MODELS}
            safe = {mo: all(blocked_pixels(labels[m], masks[mo]) < threshold for m in SERIES_MODELS)
                    for mo in SERIES_ORDER}  # fmt: skip
            chosen = next((mo for mo in SERIES_ORDER if safe[mo]), None)
            steps.append(chosen or "hold")
            if example is None:
                example = (image, labels, masks.get(chosen), chosen)
            if chosen is None:
                outcome = "held"
                break
            for target in waypoints(chosen, vehicle.vehicle_state().position_ned):
                path.append(vehicle.fly_to(target).position_ned.tolist())
            if lab.collided():
                outcome = "collided"
                break
            if path[-1][0] - start[0] >= COURSE_M:
                outcome = "through"
                break
        travelled = float(path[-1][0] - start[0])
        results.append({"seed": seed * 1000 + k, "motions": steps, "outcome": outcome, "travelled_m": travelled,
                        "path_ned": path})  # fmt: skip
        log(f"course {k + 1}/{runs}: {' -> '.join(steps)}; {outcome} after {travelled:.1f} m")
    return {"runs": results, "success": float(np.mean([r["outcome"] == "through" for r in results])),
            "threshold": threshold, "seed": seed, "course_m": COURSE_M, "link_errors": vehicle.link_errors,
            "signed": vehicle.signed, "signature_drops": vehicle.signature_drops, "example": example}  # fmt: skip


def series_markdown(table: dict, command: str) -> str:
    runs = table["runs"]
    counts = {o: sum(r["outcome"] == o for r in runs) for o in ("through", "collided", "held", "stopped")}
    lines = [
        "# Obstacles in series (thesis Fig. 4.8)",
        "",
        "Produced by `dlrobo avoid fly --series`: the simulated AirRobot starts below the top of a fence 4-6 m",
        "ahead, with a light pole 12-15 m ahead near its line of flight. At every stop it takes one frame, runs the",
        "fence and pole models (spiking BP on the chip emulator), flies the first motion both call safe",
        "(forwards, diagonal-left, diagonal-right, upwards) and keeps heading north; a course is passed when the",
        f"vehicle is {table['course_m']:.0f} m on without touching anything, within {MAX_STEPS} motions. Thesis: one",
        "course on the real robot (up over the fence, stop at the pole, diagonally right, forwards; about 25 m).",
        "",
        f"Passed {counts['through']} of {len(runs)} ({table['success']:.2f}); touched an obstacle "
        f"{counts['collided']}; held (no safe motion) {counts['held']}; out of motions {counts['stopped']}.",
        "",
        "| course | motions | outcome | metres on |",
        "|---|---|---|---|",
    ]
    for r in runs:
        lines.append(f"| {r['seed']} | {' -> '.join(r['motions'])} | {r['outcome']} | {r['travelled_m']:.1f} |")
    lines += ["", f"Command: `{command}`", ""]
    return "\n".join(lines)


def series_figure(table: dict) -> bytes:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import cv2  # noqa: PLC0415
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1.4, 1]})
    colours = {"through": "tab:blue", "collided": "tab:red", "held": "tab:orange", "stopped": "tab:gray"}
    for r in table["runs"]:
        p = np.asarray(r["path_ned"])
        ax.plot(p[:, 0], -p[:, 1], "-o", ms=3, color=colours[r["outcome"]], alpha=0.7)
    ax.axvspan(4, 6, color="tab:brown", alpha=0.15, label="fence (4-6 m)")
    ax.axvspan(12, 15, color="0.5", alpha=0.15, label="pole (12-15 m)")
    ax.set_xlabel("north (m)")
    ax.set_ylabel("west (m)")
    ax.set_title("paths (blue passed, red touched, orange held)", fontsize=9)
    ax.legend(fontsize=7)
    image, labels, mask, chosen = table["example"]
    h, w = image.shape[:2]
    over = image.astype(np.float32)
    for m, colour in zip(SERIES_MODELS, ([255, 220, 40], [60, 120, 255]), strict=True):
        big = cv2.resize(labels[m].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        over[big] = 0.5 * over[big] + 0.5 * np.array(colour)
    ax2.imshow(over.astype(np.uint8))
    if mask is not None:
        ax2.contour(mask, levels=[0.5], colors="white", linewidths=1.2)
    ax2.set_title(f"first stop: fence (yellow), pole (blue) -> {chosen or 'hold'}", fontsize=9)
    ax2.axis("off")
    fig.tight_layout()
    return figure_png(fig)


def write_series(table: dict, results: Path, command: str, json_out: Path | None = None) -> list[Path]:
    serial = {**{k: v for k, v in table.items() if k != "example"}, "command": command}
    return write_results(results, "avoid-series", serial, series_markdown(table, command), series_figure(table),
                         json_out)  # fmt: skip


def markdown(table: dict, command: str) -> str:
    lines = [
        "# Obstacle avoidance by the aerial robot (thesis sec. 4.6.2, Table 4.2)",
        "",
        "Produced by `dlrobo avoid fly`: the simulated AirRobot, reached over MAVLink, hovers 2-10 m from an",
        "obstacle, takes one image, labels it with the class's model (spatially varying, BP as spiking neurons",
        "on the chip emulator), picks a motion from the manoeuvre library and flies it. Rates as fractions,",
        "ours / thesis (real AirRobot, 53 tests). Classification: the predicted map gives every motion the",
        "ground-truth segmentation's safe / unsafe verdict; motion: the chosen motion is the ground truth's",
        "choice; overall: the chosen motion was flown without touching anything; library: the ground truth's",
        "choice flown (how often the manoeuvre library itself avoids the obstacle); blind: the class's first",
        "motion flown without looking (what the perception adds).",
        "",
        "| class | tests | classification | motion | overall | library | blind | held | redrawn |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        t = r["thesis"]
        lines.append(
            f"| {r['class']} | {r['tests']} / {t['tests']} | {r['classification']:.2f} / {t['classification']:.2f} | "
            f"{r['motion']:.2f} / {t['motion']:.3f} | {r['overall']:.2f} / {t['overall']:.3f} | "
            f"{r['library']:.2f} | {r['blind']:.2f} | {r['held']} | {r['redrawn']} |"
        )
    tot = table["total"]
    lines += [
        f"| total | {tot['tests']} / 53 | {tot['classification']:.2f} / 1.00 | {tot['motion']:.2f} / 0.962 | "
        f"{tot['overall']:.2f} / 0.962 | {tot['library']:.2f} | {tot['blind']:.2f} | | |",
        "",
        f"A motion is unsafe from {table['threshold']} obstacle pixels inside its mask. MAVLink 2 link "
        f"{'signed' if table['signed'] else 'unsigned'}: link errors {table['link_errors']}, messages dropped for "
        f"their signature {table['signature_drops']}, image re-requests {table['image_retries']}.",
        "Median time from the request to a",
        f"decoded frame (rendered by the simulator, sent in chunks over MAVLink) {table['timing']['frame_s']:.2f} s;",
        f"labelling it (features, spiking BP on the emulator) {table['timing']['detect_s']:.3f} s.",
        "",
        f"Command: `{command}`",
        "",
    ]
    return "\n".join(lines)


def figure(table: dict) -> bytes:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import cv2  # noqa: PLC0415
    import matplotlib.pyplot as plt  # noqa: PLC0415

    examples = table["examples"]
    fig, axes = plt.subplots(1, max(1, len(examples)), figsize=(4.2 * max(1, len(examples)), 3.6), squeeze=False)
    for ax, (cls, (image, labels, truth, mask)) in zip(axes[0], examples.items(), strict=False):
        h, w = image.shape[:2]
        over = image.astype(np.float32)
        big = cv2.resize(labels.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        over[big] = 0.5 * over[big] + 0.5 * np.array([255, 40, 40])
        ax.imshow(over.astype(np.uint8))
        if mask is not None:
            ax.contour(mask, levels=[0.5], colors="yellow", linewidths=1.5)
        ax.contour(truth, levels=[0.5], colors="cyan", linewidths=0.8)
        chosen = next(r for r in table["rows"] if r["class"] == cls)["trials"][0]["chosen"]
        ax.set_title(f"{cls}: {chosen or 'hold'}", fontsize=10)
        ax.axis("off")
    fig.suptitle("labels (red), ground truth (cyan), the chosen motion's mask (yellow)", fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def write(table: dict, results: Path, command: str, json_out: Path | None = None) -> list[Path]:
    serial = {**{k: v for k, v in table.items() if k != "examples"}, "command": command}
    return write_results(results, "avoid-flight", serial, markdown(table, command), figure(table), json_out)

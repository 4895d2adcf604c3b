"""Results of `dlrobo grasp eval`: docs/results/grasp-{recognition,modalities,detection}.{md,json} with
the thesis's numbers beside ours, detection pictures (Figs 2.11, 2.12) and learned features (Fig. 2.7)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, figure_png
from dlrobo_grasp.evaluate import GR_ROW, POINT_PX, THESIS_DETECTION, THESIS_MODALITIES, THESIS_RECOGNITION
from dlrobo_grasp.features import CHANNELS, PATCH

METRICS = ("image_point", "image_rect", "object_point", "object_rect")
TRIALS = ("image_trial", "object_trial")  # detections executed in simulation (synthetic data only)
#: the thesis's orderings (better, worse) that Table 2.3 shows; `comparisons` measures each on the same images
ORDERINGS = (
    ("SAE, separate layer-1 feat.", "SAE, no mask-based scaling"),
    ("SAE, L1 reg.", "SAE, separate layer-1 feat."),
    ("SAE, struct. reg. two-stage", "SAE, L1 reg."),
    ("SAE, struct. reg. two-stage", "SAE, struct. reg., 2nd pass only"),
    ("SAE, struct. reg., 2nd pass only", "SAE, struct. reg., 1st pass only"),
    ("SAE, struct. reg. two-stage", "Jiang et al. (hand-designed features + SVM)"),
    (GR_ROW, "SAE, struct. reg. two-stage"),  # not the thesis's: the modern network against its cascade
)
#: rows beside the thesis's, with what their own papers report on Cornell (rectangle metric)
REPORTED = {GR_ROW: {"image_rect": 0.977, "object_rect": 0.966, "source": "Kumra et al. 2020, Cornell, RGB-D"}}
BOOTSTRAP = 2000
THESIS_ROBOT = (
    "the thesis's two-stage system succeeded in 89% of 100 real trials on a PR2 and 84% on a Baxter (sec. 2.8)"
)


#: what an earlier run's rows show beside ours (`--compare`)
EARLIER_KEYS = {"recognition": ("accuracy",), "modalities": ("accuracy",),
                "detection": ("image_rect", "object_rect", "image_trial", "object_trial")}  # fmt: skip


def earlier_tables(folder: Path) -> dict:
    """The three tables of an earlier `grasp eval` (FOLDER/grasp-{recognition,modalities,detection}.json):
    per table the file, the object set its data were drawn from (tables from before there were object sets
    come from the primitive library), its images and each row's EARLIER_KEYS."""
    out = {}
    for table, keys in EARLIER_KEYS.items():
        path = Path(folder) / f"grasp-{table}.json"
        try:
            doc = json.loads(path.read_text())
            rows = {r["name"]: {k: r[k] for k in keys if k in r} for r in doc["rows"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise BadInputError(f"--compare: {path} is not a table of `grasp eval` ({exc})") from None
        out[table] = {"file": str(path), "object_set": doc.get("object_set", "primitives"),
                      "images": doc.get("images"), "rows": rows}  # fmt: skip
    return out


def tables(result: dict, earlier: dict | None = None) -> dict[str, list[dict]]:
    """The three tables' rows; with `earlier` (`earlier_tables`), each row that the earlier run has too
    carries its figures under "earlier"."""
    out = _tables(result)
    for table in EARLIER_KEYS if earlier else ():
        for row in out[table]:
            if row["name"] in earlier[table]["rows"]:
                row["earlier"] = earlier[table]["rows"][row["name"]]
    return out


def _tables(result: dict) -> dict[str, list[dict]]:
    rec, det = result["recognition"], result["detection"]

    def mean(values):
        return float(np.mean(values)) if values else float("nan")

    recognition = [{"name": "Chance", "accuracy": 0.5, "thesis": 0.5, "folds": 0}] + [
        {"name": n, "accuracy": mean(rec.get(n, [])), "thesis": t, "folds": len(rec.get(n, []))}
        for n, t in THESIS_RECOGNITION.items()
        if n != "Chance"
    ]
    modalities = [{"name": "Chance", "accuracy": 0.5, "thesis": 0.5, "folds": 0}] + [
        {"name": n, "accuracy": mean(rec.get(n, [])), "thesis": t, "folds": len(rec.get(n, []))}
        for n, t in THESIS_MODALITIES.items()
        if n != "Chance"
    ]
    detection = []
    for name, thesis in THESIS_DETECTION.items():
        row = {"name": name, **{m: mean(det.get(name, {}).get(m, [])) for m in METRICS}}
        row["images"] = {m: len(det.get(name, {}).get(m, [])) for m in METRICS}
        row["thesis"] = dict(zip(METRICS, thesis, strict=True))
        for m in TRIALS:
            if det.get(name, {}).get(m):
                row[m] = mean(det[name][m])
                row["images"][m] = len(det[name][m])
        detection.append(row)
    for name, reported in REPORTED.items():
        if name not in det:
            continue
        row = {"name": name, **{m: mean(det[name].get(m, [])) for m in METRICS}, "thesis": None,
               "reported": reported, "images": {m: len(det[name].get(m, [])) for m in METRICS}}  # fmt: skip
        for m in TRIALS:
            if det[name].get(m):
                row[m] = mean(det[name][m])
                row["images"][m] = len(det[name][m])
        detection.append(row)
    return {"recognition": recognition, "modalities": modalities, "detection": detection,
            "comparisons": comparisons(det)}  # fmt: skip


def comparisons(det: dict, resamples: int = BOOTSTRAP, seed: int = 0) -> list[dict]:
    """Each ordering's difference in every metric (better minus worse row), with a 95% paired bootstrap
    interval over the test images: every row is scored on the same images, in the same order."""
    rng = np.random.default_rng(seed)
    out = []
    for better, worse in ORDERINGS:
        row = {"better": better, "worse": worse}
        for m in METRICS + TRIALS:
            a, b = (np.asarray(det.get(n, {}).get(m, []), float) for n in (better, worse))
            if a.size == 0 or a.size != b.size:
                continue
            row[m] = paired_difference(a, b, rng, resamples)
        out.append(row)
    return out


def paired_difference(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, resamples: int = BOOTSTRAP) -> dict:
    """Mean of a - b over paired per-image values, with a 95% bootstrap interval over the images."""
    diff = np.asarray(a, float) - np.asarray(b, float)
    means = diff[rng.integers(0, diff.size, (resamples, diff.size))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"difference": float(diff.mean()), "ci95": [float(low), float(high)], "images": int(diff.size)}


def _md_accuracy(title: str, rows: list[dict], meta: dict, earlier: dict | None = None) -> str:
    lines = [f"# {title}", "", *meta["preamble"], *_md_earlier(earlier), ""]
    extra = f" {earlier['object_set']} |" if earlier else ""
    lines += [f"| row | ours | thesis |{extra}", "|---|---|---|" + ("---|" if earlier else "")]
    for r in rows:
        before = f" {r['earlier']['accuracy']:.3f} |" if "earlier" in r else " - |" if earlier else ""
        lines.append(f"| {r['name']} | {r['accuracy']:.3f} | {r['thesis']:.3f} |{before}")
    return "\n".join(lines) + "\n"


def _md_earlier(earlier: dict | None) -> list[str]:
    if not earlier:
        return []
    return [f"Last column: the same command's figures on the {earlier['object_set']} object set "
            f"({earlier['images']} images; {earlier['file']})."]  # fmt: skip


def _md_comparisons(rows: list[dict], thesis: dict) -> list[str]:
    metrics = [m for m in METRICS + TRIALS if any(m in r for r in rows)]
    lines = [
        "",
        "The thesis's orderings, measured on the same test images: better row minus worse row, with a 95%",
        f"paired bootstrap interval over the images ({BOOTSTRAP} resamples); thesis difference in brackets.",
        "An interval that holds 0 does not settle the order.",
        "",
        "| better | worse | " + " | ".join(m.replace("_", "-wise ") for m in metrics) + " |",
        "|---" * (len(metrics) + 2) + "|",
    ]
    for r in rows:
        cells = []
        for m in metrics:
            if m not in r:
                cells.append("-")
                continue
            low, high = r[m]["ci95"]
            cell = f"{r[m]['difference']:+.3f} ({low:+.3f} .. {high:+.3f})"
            if m in METRICS and thesis.get(r["better"]) and thesis.get(r["worse"]):
                cell += f" [{thesis[r['better']][m] - thesis[r['worse']][m]:+.3f}]"
            cells.append(cell)
        lines.append(f"| {r['better']} | {r['worse']} | " + " | ".join(cells) + " |")
    return lines


def _md_detection(rows: list[dict], meta: dict, ordering: list[dict] | None = None, earlier: dict | None = None) -> str:
    lines = [
        "# Grasp detection (thesis Table 2.3)",
        "",
        *meta["preamble"],
        *_md_earlier(earlier),
        f"Point metric: centre within {POINT_PX:.0f} px of a positive rectangle's centre. Rectangle metric: IoU > 0.25",
        "(shapely polygons) with an angle difference under 30 deg (wrap-safe). Each cell: ours / thesis.",
        "",
    ]
    trials = [m for m in TRIALS if any(m in r for r in rows)]
    if trials:
        lines += [
            "Trial: the detection executed in simulation on the image's own scene, by the same grasp trial",
            f"that labelled the data (lifted 30 cm and held 1 s); chance: its random candidates; {THESIS_ROBOT}.",
        ]
    header = ["image-wise point", "image-wise rect", "object-wise point", "object-wise rect"]
    header += [m.replace("_", "-wise ") for m in trials]
    if earlier:
        header.append(f"{earlier['object_set']}: image / object rect, image / object trial")
    lines += ["", "| row | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for r in rows:
        other = r.get("reported") or {}
        cells = [f"{r[m]:.3f} / " + (f"{r['thesis'][m]:.3f}" if r["thesis"] else (f"({other[m]:.3f})" if m in other
                 else "-")) for m in METRICS]  # fmt: skip
        cells += [f"{r[m]:.3f}" if m in r else "-" for m in trials]
        if earlier:
            before = r.get("earlier", {})
            cells.append(" / ".join(f"{before[k]:.3f}" if k in before else "-" for k in EARLIER_KEYS["detection"]))
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    if ordering:
        lines += _md_comparisons(ordering, {r["name"]: r["thesis"] for r in rows})
    for r in rows:
        if r.get("reported"):
            lines += [
                "",
                f"{r['name']} is not the thesis's: in brackets what its paper reports ({r['reported']['source']}).",
            ]
    lines += ["", "![detections](grasp-detections.png)", "", "![learned features](grasp-features.png)", ""]
    return "\n".join(lines)


def features_png(features: dict) -> bytes:
    """Fig. 2.7: the first-layer features with the largest output influence, one row per channel."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    w1 = features["w1"].reshape(7, PATCH, PATCH, -1)
    influence = np.abs(features["w2"] @ features["w3"])
    units = np.argsort(-influence)[:8]
    fig, axes = plt.subplots(7, len(units), figsize=(len(units) * 1.1, 7 * 1.1))
    for col, unit in enumerate(units):
        scale = np.abs(w1[..., unit]).max() or 1.0
        for c in range(7):
            ax = axes[c, col]
            ax.imshow(w1[c, :, :, unit], cmap="RdBu", vmin=-scale, vmax=scale)
            ax.set_xticks([]), ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(CHANNELS[c], fontsize=7)
    fig.suptitle("First-layer features (group regularisation): zeroed modalities show as blank", fontsize=8)
    return figure_png(fig)


def _panels(height: float):
    """A 2 x 3 figure of picture panels without axes: (figure, the six axes)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(2, 3, figsize=(10, height))
    for ax in axes.ravel():
        ax.axis("off")
    return fig, axes.ravel()


def detections_png(examples: list) -> bytes:
    import cv2  # noqa: PLC0415

    from dlrobo_grasp import cornell  # noqa: PLC0415

    fig, axes = _panels(5.5)
    for ax, (image, rect) in zip(axes, examples, strict=False):
        bgr = cv2.imread(str(image.rgb))
        truths = cornell.read_rectangles(image.cpos).rectangles
        for truth in truths:
            cv2.polylines(bgr, [truth.corners.astype(np.int32)], True, (200, 200, 0), 1)
        corners = [t.corners for t in truths]
        if rect is not None:
            pts = rect.corners.astype(np.int32)
            cv2.polylines(bgr, [pts], True, (0, 200, 0), 2)
            cv2.line(bgr, tuple(pts[0]), tuple(pts[3]), (0, 0, 255), 2)
            cv2.line(bgr, tuple(pts[1]), tuple(pts[2]), (0, 0, 255), 2)
            corners.append(rect.corners)
        if corners:  # zoom on the labels and the detection
            c = np.concatenate(corners)
            x0, y0 = np.maximum(c.min(0).astype(int) - 40, 0)
            x1, y1 = c.max(0).astype(int) + 40
            bgr = bgr[y0:y1, x0:x1]
        ax.imshow(bgr[..., ::-1])
        ax.set_title(image.rgb.name, fontsize=8)
    fig.suptitle("Two-stage detections (green, red plates) and the positive labels (cyan)", fontsize=9)
    return figure_png(fig)


def write(result: dict, results: Path, meta: dict, earlier: dict | None = None) -> list[Path]:
    """The tables (with an earlier run's figures beside, `earlier_tables`) and figures into `results`."""
    results = Path(results)
    t = tables(result, earlier)
    base = {k: v for k, v in meta.items() if k != "preamble"}

    def head(table: str) -> dict:
        if not earlier:
            return base
        return {**base, "earlier": {k: earlier[table][k] for k in ("file", "object_set", "images")}}

    e = earlier or {}
    paths = [
        atomic_write_json(results / "grasp-recognition.json", {**head("recognition"), "rows": t["recognition"]}),
        atomic_write_json(results / "grasp-modalities.json", {**head("modalities"), "rows": t["modalities"]}),
        atomic_write_json(results / "grasp-detection.json",
                          {**head("detection"), "rows": t["detection"], "comparisons": t["comparisons"]}),
        atomic_write_bytes(results / "grasp-recognition.md",
                           _md_accuracy("Grasp recognition (thesis Table 2.1)", t["recognition"], meta,
                                        e.get("recognition")).encode()),
        atomic_write_bytes(results / "grasp-modalities.md",
                           _md_accuracy("Recognition by modality (thesis Table 2.2)", t["modalities"], meta,
                                        e.get("modalities")).encode()),
        atomic_write_bytes(results / "grasp-detection.md",
                           _md_detection(t["detection"], meta, t["comparisons"], e.get("detection")).encode()),
        atomic_write_bytes(results / "grasp-detections.png", detections_png(result["examples"])),
        atomic_write_bytes(results / "grasp-features.png", features_png(result["features"])),
    ]  # fmt: skip
    return paths


def _success_table(result: dict) -> list[str]:
    """Ours beside the thesis's, and beside the earlier floating-gripper figures where the file had them."""
    low, high, thesis = *result["ci95"], result["thesis_success"]
    ours = f"{result['success']:.2f} (95% {low:.2f}-{high:.2f}, {result['trials']} trials)"
    real = f"{thesis:.2f} (100 trials)" if thesis is not None else "-"
    floating = result.get("floating_gripper")
    if not floating:
        return ["| | ours (simulated) | thesis (real robot) |", "|---|---|---|", f"| success rate | {ours} | {real} |"]
    flo = f"{floating['success']:.2f} ({floating['trials']} trials)"
    return [
        f"| | ours ({result.get('robot_model', 'simulated')}) | ours (floating gripper, earlier) "
        "| thesis (real robot) |",
        "|---|---|---|---|",
        f"| success rate | {ours} | {flo} | {real} |",
    ]


def _robot_md(result: dict) -> str:
    name = result["robot"]
    lines = [
        f"# Grasps executed by the simulated {name} (thesis sec. 2.8, Tables 2.4-2.5)",
        "",
        "Produced by `dlrobo grasp run`. Protocol of sec. 2.8: a background frame of the empty table, then",
        "per trial one object at a random position and yaw inside a 25 cm square, one Kinect frame, the",
        f"detector's ({result.get('detector', 'lenz2016')}) best rectangle turned into a grasp, executed in",
        "SAPIEN physics by the robot's",
        f"arm ({result.get('robot_model', 'floating gripper')}) as sec. 2.8 does (IK within the joint limits, the",
        "gripper fully open, driven 14 cm from a pre-grasp 10 cm back, i.e. its fingertips 4 cm past the",
        "grasp point; close, lift 30 cm, hold 1 s; success when the object is still held; an unreachable",
        "rectangle falls through to the next-ranked one), approach: "
        + {"top-down": "straight down.", "normal": "against the surface normal."}[result.get("approach", "top-down")],
        "Objects",
        "from another draw of the procedural library than the training data (new to the detector).",
        "A placement counts only if one of up to 48 hand-chosen grasps holds when the experimenter tries",
        "it (in simulation with the dataset labeller's floating gripper; the thesis placed objects so that a",
        "viable grasp existed); a trial redraws up to 5 placements, else it is left out as not graspable,",
        "as the thesis left out 5 of its 35 objects.",
        f"{result['trials']} counted trials over {result['objects']} objects ({result['not_graspable']} left out "
        f"as not graspable), seed {result['seed']}; detector `{result['model']}`.",
        "",
        *_success_table(result),
        "",
        "By object category:",
        "",
        "| category | trials | success |",
        "|---|---|---|",
        *(f"| {c} | {v['trials']} | {v['success']:.2f} |" for c, v in result["by_category"].items()),
        "",
        *(
            ["Outcomes of the counted trials: " + ", ".join(f"{c} {n}" for c, n in result["causes"].items()) + ".", ""]
            if "causes" in result
            else []
        ),
        "Gripper settings used: " + ", ".join(f"{s} {n}" for s, n in result["settings"].items()) + ".",
        *(
            [
                "One setting is pre-selected per object, as in the thesis: the one under which more of the",
                "hand-chosen grasps hold with the object at the square's centre.",
            ]
            if len(result["settings"]) > 1
            else []
        ),
        "",
    ]
    return "\n".join(lines)


def robot_png(frames: list) -> bytes:
    """Executed detections: each frame zoomed on its rectangle, green when the object was held."""
    fig, axes = _panels(6.0)
    for ax, (rgb, trial) in zip(axes, frames, strict=False):
        img = _drawn(rgb, trial)
        if trial.rectangle is not None:
            pts = np.array(trial.rectangle, np.int32)
            x0, y0 = np.maximum(pts.min(0) - 60, 0)
            x1, y1 = pts.max(0) + 60
            img = img[y0:y1, x0:x1]
        ax.imshow(img)
        ax.set_title(f"{trial.name}: {'held' if trial.held else 'failed'} (p {trial.probability:.2f})", fontsize=8)
    fig.suptitle("Detections executed by the simulated robot (green: held, red: failed; plates yellow)", fontsize=9)
    return figure_png(fig)


def _drawn(rgb: np.ndarray, trial) -> np.ndarray:
    """The head-camera frame with the executed rectangle (green: held, red: failed; the plates yellow)."""
    import cv2  # noqa: PLC0415

    img = np.ascontiguousarray(rgb.copy())
    if trial.rectangle is not None:
        pts = np.array(trial.rectangle, np.int32)
        cv2.polylines(img, [pts], True, (0, 200, 0) if trial.held else (220, 0, 0), 2)
        cv2.line(img, tuple(pts[1]), tuple(pts[2]), (255, 200, 0), 2)
        cv2.line(img, tuple(pts[3]), tuple(pts[0]), (255, 200, 0), 2)
    return img


def trial_strip_png(film: dict, robot: str) -> bytes:
    """One filmed trial as a strip: the head-camera frame with the rectangle, the outside view at the close,
    and after the lift."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    trial = film["trial"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    panels = ((_drawn(film["frame"], trial), "head camera: the detected grasp"), (film["close"], "closing"),
              (film["lift"], f"lifted 30 cm: {trial.cause}"))  # fmt: skip
    for ax, (img, title) in zip(axes, panels, strict=True):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"The simulated {robot} grasps the {trial.name} ({trial.category})", fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def write_mp4(path: Path, frames: list[np.ndarray], fps: int = 20) -> Path:
    """An H.264 MP4 of RGB frames (imageio-ffmpeg), written beside `path` and renamed over it."""
    import imageio_ffmpeg  # noqa: PLC0415

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.mp4")
    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, macro_block_size=8, quality=7,
                                         ffmpeg_log_level="error")  # fmt: skip
    writer.send(None)
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
    finally:
        writer.close()
    tmp.replace(path)
    return path


def write_robot(result: dict, frames: list, results: Path) -> list[Path]:
    stem = Path(results) / f"grasp-robot-{result['robot']}"
    return [
        atomic_write_json(stem.with_suffix(".json"), result),
        atomic_write_bytes(stem.with_suffix(".md"), _robot_md(result).encode()),
        atomic_write_bytes(stem.with_suffix(".png"), robot_png(frames)),
    ]


SHEET_RECTANGLES = 16


def dataset_sheet(root: Path, count: int = 24) -> tuple[bytes, dict]:
    """(a PNG of `count` frames spread evenly over a Cornell-format set, each with positive rectangles (up to
    SHEET_RECTANGLES; the caption gives their number), the framing figures over every image with a
    background): the object's bounding box (background
    subtraction: median and quartiles in pixels, share of the frame) and the positives' openings and jaw
    sizes in pixels, the figures docs/grasp.md compares with Cornell's."""
    import cv2  # noqa: PLC0415

    from dlrobo.errors import BadInputError  # noqa: PLC0415
    from dlrobo_grasp import cornell  # noqa: PLC0415
    from dlrobo_grasp.search import object_mask  # noqa: PLC0415

    index = cornell.scan(root)
    images = index.images
    picks = {int(k) for k in np.linspace(0, len(images) - 1, min(count, len(images))).round()}
    tiles, boxes, areas, openings, jaws, unreadable = [], [], [], [], [], 0
    for k, image in enumerate(images):
        bgr = cv2.imread(str(image.rgb))
        if bgr is None:
            unreadable += 1
            continue
        truths = cornell.read_rectangles(image.cpos).rectangles
        openings += [t.opening for t in truths]
        jaws += [t.jaw for t in truths]
        if image.background is not None:
            back = cv2.imread(str(image.background))
            try:
                found = object_mask(bgr, back)
            except BadInputError:
                found = None
            if found is not None:
                v, u = np.nonzero(found.mask)
                boxes.append(max(np.ptp(u), np.ptp(v)) + 1)
                areas.append(found.mask.mean())
        if k in picks:  # at most SHEET_RECTANGLES of them drawn, spread over the list
            for j in np.unique(np.linspace(0, len(truths) - 1, min(SHEET_RECTANGLES, len(truths))).round()):
                draw_grasp(bgr, truths[int(j)], outline=1)
            tile = cv2.resize(bgr, (320, 240), interpolation=cv2.INTER_AREA)
            cv2.putText(tile, f"pcd{image.number:04d} ({len(truths)} +)", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
            tiles.append(tile)
    if not tiles:
        raise BadInputError(f"no readable colour image under {root}")
    columns = 6
    while len(tiles) % columns:
        tiles.append(np.full_like(tiles[0], 255))
    sheet = np.concatenate([np.concatenate(tiles[r : r + columns], axis=1) for r in range(0, len(tiles), columns)])

    def quartiles(values) -> list[float] | None:
        return [round(float(q), 1) for q in np.percentile(values, [25, 50, 75])] if len(values) else None

    figures = {
        "images": len(images),
        "unreadable": unreadable,
        "object_box_px_quartiles": quartiles(boxes),
        "object_frame_share_median": round(float(np.median(areas)), 4) if areas else None,
        "positive_opening_px_quartiles": quartiles(openings),
        "positive_jaw_px_quartiles": quartiles(jaws),
    }
    from dlrobo.frames import encode_png  # noqa: PLC0415

    return encode_png(sheet), figures


def draw_grasp(bgr: np.ndarray, rect, plate_colour=(0, 0, 230), outline: int = 2) -> np.ndarray:
    """A rectangle drawn in place: its outline in green (`outline` px), its gripper plates (the edges p1 p2
    and p3 p0, across the opening axis p0 p1) in `plate_colour`, 2 px."""
    import cv2  # noqa: PLC0415

    pts = rect.corners.astype(np.int32)
    cv2.polylines(bgr, [pts], True, (0, 200, 0), outline)
    cv2.line(bgr, tuple(pts[1]), tuple(pts[2]), plate_colour, 2)
    cv2.line(bgr, tuple(pts[3]), tuple(pts[0]), plate_colour, 2)
    return bgr

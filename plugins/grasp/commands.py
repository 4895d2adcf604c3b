"""The bodies of the `dlrobo grasp` commands (imported only when a command runs)."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
from rich.console import Console

from dlrobo.cli import command_line
from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo.frames import encode_png, read_colour
from dlrobo.measure import median_seconds, peak_rss_mib
from dlrobo.workers import Pool
from dlrobo_grasp import cornell
from dlrobo_grasp.detector import TOP_CANDIDATES, detect_two_stage, plate_score_maps
from dlrobo_grasp.rectangles import GraspRectangle
from dlrobo_grasp.search import OFFLINE_SPAN, candidates, object_mask
from dlrobo_grasp.training import (
    FOCAL_PX,
    TRAIN_PER_LABEL,
    DetectorPair,
    fingerprint,
    load_cases,
    skipped_note,
    train_pair,
)

console = Console(stderr=True)


def train(data: Path, out: Path, regulariser: str, iterations: int, also: list[Path] | None = None) -> Path:
    """Train the pair on `data` and the datasets `also`, their images one list in that order. Each finished
    phase (pre-training, fine-tuning; small, then large network) is kept in OUT.partial/ until the pair is
    written, so the same command after a kill resumes at the phase it was in. Under
    torchrun (`torchrun --nproc-per-node N $(which dlrobo) grasp train ...`) the ranks share the training
    rectangles (`dlrobo.distributed`) and rank 0 alone prints and writes."""
    from dlrobo import distributed  # noqa: PLC0415

    rank, world = distributed.start()
    say = console.print if rank == 0 else (lambda *_: None)
    index = cornell.scan(data)
    for extra in also or []:
        more = cornell.scan(extra)
        index = cornell.CornellIndex(
            index.images + more.images, index.skipped_lines + more.skipped_lines, index.missing + more.missing
        )
    start = time.perf_counter()
    labelled = load_cases(index)
    cases = labelled.capped()
    say(
        f"{len(labelled.labels)} rectangles from {len(index.images)} images, training on {len(cases.labels)} "
        f"({int(cases.labels.sum())} positive; at most {TRAIN_PER_LABEL} per label and image); "
        + skipped_note(index, labelled)
    )
    if world > 1:
        say(f"data-parallel training on {world} ranks (torchrun)")
    work = Path(out).with_suffix(".partial")  # each finished phase, until the pair is written
    pair = train_pair(cases, regulariser=regulariser, iterations=iterations, work=work, log=say, write=rank == 0)
    if rank != 0:
        distributed.barrier()  # rank 0 writes the pair
        return Path(out)
    card = {
        "command": command_line(),
        "data": [str(d) for d in (data, *(also or []))],
        "data_fingerprint": fingerprint(index),
        "regulariser": regulariser,
        "cases": int(len(cases.labels)),
        "positives": int(cases.labels.sum()),
        "train_seconds": time.perf_counter() - start,
        "ranks": world,
    }
    path = pair.save(out, card)
    shutil.rmtree(work, ignore_errors=True)
    console.print(f"wrote {path} (+ .json card)")
    distributed.barrier()
    return path


def train_grconvnet(data: Path, out: Path, iterations: int, also: list[Path] | None = None, seed: int = 0) -> Path:
    """Train the grasp network on `data` (and `also`); the checkpoints in OUT.partial/ make a rerun of the
    same command resume where a kill stopped it."""
    from dlrobo_grasp.grconvnet import GRConfig, labelled_frames  # noqa: PLC0415
    from dlrobo_grasp.grconvnet import train as fit  # noqa: PLC0415

    frames, skipped, sources = [], 0, [data, *(also or [])]
    for source in sources:
        more, missed = labelled_frames(cornell.scan(source))
        frames += more
        skipped += missed
    console.print(f"{len(frames)} labelled frames from {len(sources)} dataset(s), {skipped} skipped "
                  "(unreadable or without a positive rectangle)")  # fmt: skip
    work = Path(out).with_suffix(".partial")
    model = fit(frames, GRConfig(seed=seed), iterations, work=work, log=console.print)
    card = {"command": command_line(), "data": [str(d) for d in sources], "detector": "grconvnet"}
    path = model.save(out, card)
    shutil.rmtree(work, ignore_errors=True)
    console.print(f"wrote {path} (+ .json card)")
    return path


def convert_to_jacquard(source: Path, out: Path) -> int:
    """Each image of a Cornell-format set as a Jacquard scene "<number>_<object>" in the object's folder; the
    mask is the object the search finds (against the image's background where it has one)."""
    from dlrobo_grasp import jacquard  # noqa: PLC0415
    from dlrobo_grasp.evaluate import object_of  # noqa: PLC0415
    from dlrobo_grasp.training import labelled_images  # noqa: PLC0415

    written = skipped = 0
    for image, rgb, depth, positives in labelled_images(cornell.scan(source)):
        if rgb is None:
            skipped += 1
            continue
        mask = object_of(image, rgb, depth)
        name = f"{image.object_id if image.object_id is not None else image.number}"
        jacquard.write_scene(Path(out) / name, f"{image.number}_{name}", rgb, depth, mask, positives)
        written += 1
    console.print(f"wrote {written} Jacquard scenes to {out} ({skipped} images skipped: unreadable or no positive)")
    return written


DEPTH_RANGE_M = (0.05, 20.0)  # a plausible median depth of an RGB-D frame (a Kinect sees 0.5-4.5 m)


def _read_depth(path: Path) -> np.ndarray:
    """Depth in metres (NaN where missing) of a 16-bit PNG in mm, a float TIFF in m, or a Cornell point
    cloud (pcdNNNN.txt, ASCII PCD: `dlrobo_grasp.cornell.depth_image`); an 8-bit image, or depths whose
    median is implausible for an RGB-D camera (e.g. millimetres in a float TIFF), is a clear error."""
    import cv2  # noqa: PLC0415

    if not path.is_file():
        raise BadInputError(f"depth image not found: {path}")
    if path.suffix.lower() in (".txt", ".pcd"):
        return _plausible(cornell.depth_image(path), "m", path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2 or raw.dtype not in (np.uint16, np.float32, np.float64):
        got = "unreadable" if raw is None else f"{raw.dtype} with shape {raw.shape}"
        raise BadInputError(
            f"depth image must be a single-channel 16-bit PNG (mm) or float TIFF (m), got {got}: {path}"
        )
    if raw.dtype == np.uint16:
        depth = raw.astype(np.float32) / 1000.0
        depth[raw == 0] = np.nan
        unit = "mm"
    else:
        depth = raw.astype(np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
        unit = "m"
    return _plausible(depth, unit, path)


def _plausible(depth: np.ndarray, unit: str, path: Path) -> np.ndarray:
    finite = depth[np.isfinite(depth)]
    if finite.size:
        median = float(np.median(finite))
        low, high = DEPTH_RANGE_M
        if not low <= median <= high:
            hint = " (millimetres in a float TIFF? it must hold metres)" if unit == "m" and median > high else ""
            raise BadInputError(
                f"implausible depth: median {median:.3g} m read as {unit}{hint}; expected {low}-{high} m: {path}"
            )
    return depth


def detect(
    rgb_path: Path,
    depth_path: Path,
    background: Path | None,
    gripper: tuple[str, tuple[float, float]],
    detector: tuple[str, Path | None],
    json_out: Path | None,
    png: Path | None,
    score_map: Path | None = None,
    focal_px: float | None = None,
) -> dict:
    """The best grasp of one frame. The search space is the thesis's, in pixels of a 640 px wide frame (10 px
    steps, 10-90 px sizes), so a frame of another width is searched rescaled to 640 px (depth by nearest
    neighbour, so missing returns stay missing) and the rectangle is given in the frame's own pixels. The
    focal length (of the frame as given) converts the gripper's opening in metres to pixels and scales the
    normals; without one, a Kinect's field of view (FOCAL_PX at 640 px) is assumed. `gripper`: (its name, the
    (smallest, largest) opening in metres its setting spans); `detector`: (its name, its model or None)."""
    import cv2  # noqa: PLC0415

    from dlrobo_grasp.detectors import GraspQuery, load_detector  # noqa: PLC0415

    found = load_detector(*detector)
    if score_map and found.name != "lenz2016":
        raise BadInputError("--score-map draws the cascade's first-pass scores: it needs --detector lenz2016")
    depth = _read_depth(depth_path)
    rgb = read_colour(rgb_path, "colour image")
    if rgb.shape[:2] != depth.shape:
        raise BadInputError(f"colour {rgb.shape[:2]} and depth {depth.shape} images differ in size")
    if not np.isfinite(depth).any():
        raise BadInputError("the depth image has no valid pixel")
    bg = None if background is None else read_colour(background, "background image")
    if bg is not None and bg.shape != rgb.shape:
        raise BadInputError(f"background {bg.shape[:2]} and colour {rgb.shape[:2]} images differ in size")
    scale = cornell.WIDTH / rgb.shape[1]  # to the search's frame
    if focal_px is None:
        focal_px = FOCAL_PX / scale
    elif focal_px <= 0:
        raise BadInputError(f"--focal-px must be positive, got {focal_px}")
    start = time.perf_counter()
    work_rgb, work_depth, work_bg = rgb, depth, bg
    if scale != 1.0:
        size = (cornell.WIDTH, max(1, round(rgb.shape[0] * scale)))
        colour = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
        work_rgb = cv2.resize(rgb, size, interpolation=colour)
        work_depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        work_bg = None if bg is None else cv2.resize(bg, size, interpolation=colour)
    mask = object_mask(work_rgb, work_bg, work_depth)
    rows = candidates(mask, work_depth, focal_px * scale, gripper[1])
    if len(rows) == 0:
        raise BadInputError("no candidate rectangle fits the gripper on the object found in this frame")
    det = found.detect(GraspQuery(work_rgb, work_depth, focal_px * scale, rows, mask.mask))
    seconds = time.perf_counter() - start
    r = GraspRectangle(det.rectangle.corners / scale)
    result = {
        "rectangle": r.corners.round(2).tolist(),
        "center_px": r.center.round(2).tolist(),
        "angle_deg": float(np.rad2deg(r.angle)),
        "opening_px": r.opening,
        "jaw_px": r.jaw,
        "probability": det.probability,
        "candidates": int(len(rows)),
        "seconds": seconds,
        "gripper": gripper[0],
        "detector": found.name,
        "focal_px": focal_px,
        "searched_size": [work_rgb.shape[1], work_rgb.shape[0]],
    }
    from dlrobo_grasp.report import draw_grasp  # noqa: PLC0415

    if json_out:
        atomic_write_json(json_out, result)
    if png:
        atomic_write_bytes(png, encode_png(draw_grasp(rgb[..., ::-1].copy(), r, (0, 0, 255))))
    if score_map:
        left, right = plate_score_maps(rows, det.detail.first_pass, work_depth.shape)
        if scale != 1.0:
            left, right = (cv2.resize(m, depth.shape[::-1], interpolation=cv2.INTER_NEAREST) for m in (left, right))
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) * 0.5
        img = np.repeat(grey[..., None], 3, axis=2)  # BGR: red for the left plate, blue for the right
        for channel, best in ((2, left), (0, right)):  # the maxima saturate: shown as log-odds 0 .. 10
            odds = np.log(np.maximum(best, 1e-6)) - np.log(np.maximum(1.0 - best, 1e-6))
            img[..., channel] = np.maximum(img[..., channel], 255 * np.clip(odds / 10.0, 0.0, 1.0) * (best > 0))
        img = draw_grasp(np.ascontiguousarray(img.astype(np.uint8)), r, (0, 255, 255))
        label = f"{gripper[0]}: best first-pass log-odds by plate centre (red left, blue right, 0..10)"
        cv2.putText(img, label, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        atomic_write_bytes(score_map, encode_png(img))
    print(
        f"best grasp at ({r.center[0]:.0f}, {r.center[1]:.0f}) px, {result['angle_deg']:.0f} deg, opening "
        f"{r.opening:.0f} px, p = {det.probability:.2f} ({found.name}); {len(rows)} candidates in {seconds:.2f} s"
    )
    return result


SAMPLE = Path(__file__).resolve().parent / "models"


def _two_stage_split(pair, rgb, depth, rows, repeats: int) -> dict[str, float]:
    """Median seconds of each step of the two-stage detection on a frame whose candidates are `rows`."""
    import torch  # noqa: PLC0415

    from dlrobo_grasp import fast  # noqa: PLC0415
    from dlrobo_grasp.features import prepare_frame  # noqa: PLC0415

    split = {}
    split["prepare_frame"], frame = median_seconds(lambda: prepare_frame(rgb, depth, FOCAL_PX), repeats)
    split["lattice_sampling"], win = median_seconds(lambda: fast.windows(frame, rows), repeats)
    with torch.no_grad():
        split["first_pass"], first = median_seconds(
            lambda: fast._head(pair.small, fast.first_layer(pair.small, pair.scaler, frame, rows, cached=win)), repeats
        )
        keep = np.argsort(-first, kind="stable")[:TOP_CANDIDATES]
        sub = win.subset(keep)
        split["second_pass"], _ = median_seconds(
            lambda: fast._head(pair.large, fast.first_layer(pair.large, pair.scaler, frame, rows[keep], cached=sub)),
            repeats,
        )
    return split


def bench(model: Path | None, json_out: Path | None, repeats: int, reference_repeats: int) -> dict:
    """Median times on the shipped 640x480 sample frame with the full search space, in one run, after a
    warm-up: the first, cold call of each fast path (numba compiles its kernels then) is reported apart."""
    import torch  # noqa: PLC0415

    from dlrobo_grasp.detectors import MODELS  # noqa: PLC0415
    from dlrobo_grasp.fast import score_fast, score_reference  # noqa: PLC0415
    from dlrobo_grasp.features import prepare_frame  # noqa: PLC0415

    if repeats < 1 or reference_repeats < 1:
        raise BadInputError("--repeats and --reference-repeats must be at least 1")
    pair = DetectorPair.load(model or MODELS / "detector.safetensors")
    rgb = read_colour(SAMPLE / "sample_rgb.png", "colour image")
    depth = _read_depth(SAMPLE / "sample_depth.png")
    background = read_colour(SAMPLE / "sample_background.png", "background image")

    def search():
        return candidates(object_mask(rgb, background, depth), depth, FOCAL_PX)

    def two_stage():
        return detect_two_stage(pair.small, pair.large, pair.scaler, rgb, depth, search(), FOCAL_PX)

    def exhaustive():
        rows = search()
        return rows, score_fast(pair.large, pair.scaler, prepare_frame(rgb, depth, FOCAL_PX), rows)

    def reference():
        rows = search()
        frame = prepare_frame(rgb, depth, FOCAL_PX)
        first = score_reference(pair.small, pair.scaler, frame, rows)
        keep = np.argsort(-first, kind="stable")[:100]
        return first, keep, score_reference(pair.large, pair.scaler, frame, rows[keep])

    timed = median_seconds

    cold_two_s, _ = timed(two_stage, 1)  # the warm-up: compiles and caches the kernels
    cold_exhaustive_s, _ = timed(exhaustive, 1)
    search_s, rows = timed(search, repeats)
    two_s, detection = timed(two_stage, repeats)
    exhaustive_s, _ = timed(exhaustive, repeats)
    reference_s, (ref_first, ref_keep, ref_second) = timed(reference, reference_repeats)
    frame = prepare_frame(rgb, depth, FOCAL_PX)
    fast_second = score_fast(pair.large, pair.scaler, frame, rows[ref_keep])
    split = _two_stage_split(pair, rgb, depth, rows, repeats)
    diff = max(float(np.abs(detection.first_pass - ref_first).max()), float(np.abs(fast_second - ref_second).max()))
    result = {
        "two_stage_s": two_s,
        "exhaustive_large_s": exhaustive_s,
        "reference_s": reference_s,
        "max_abs_score_diff": diff,
        "rectangles": int(len(rows)),
        "search_s": search_s,
        "speedup_vs_exhaustive": exhaustive_s / two_s,
        "speedup_vs_reference": reference_s / two_s,
        "two_stage_split_s": split,
        "two_stage_cold_s": cold_two_s,
        "exhaustive_large_cold_s": cold_exhaustive_s,
        "threads": torch.get_num_threads(),
        "peak_rss_mib": peak_rss_mib(),
        "frame": "plugins/grasp/models/sample_rgb.png (640x480)",
        "command": command_line(),
    }
    if json_out:
        atomic_write_json(json_out, result)
    print(
        f"{result['rectangles']} rectangles: two-stage {two_s:.3f} s (search {search_s:.3f} s), exhaustive large "
        f"{exhaustive_s:.3f} s ({result['speedup_vs_exhaustive']:.1f}x), per-rectangle reference {reference_s:.1f} s "
        f"({result['speedup_vs_reference']:.0f}x); largest score difference {diff:.2e}; warm medians after a "
        f"cold first call of {cold_two_s:.3f} s (two-stage) and {cold_exhaustive_s:.3f} s (exhaustive); two-stage "
        "time: "
        + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in split.items())
        + f"; peak memory {result['peak_rss_mib']:.0f} MiB"
    )
    return result


def bench_detector(name: str, model: Path | None, cascade_model: Path | None, json_out: Path | None,
                   repeats: int) -> dict:  # fmt: skip
    """Seconds per frame of detector `name` on the shipped 640x480 frame (the object search and the
    detection; the cascade's also the candidates it scores), and of the cascade in the same run; medians
    after a warm-up of each."""
    import torch  # noqa: PLC0415

    from dlrobo_grasp.detectors import GraspQuery, load_detector  # noqa: PLC0415

    if repeats < 1:
        raise BadInputError("--repeats must be at least 1")
    detector, cascade = load_detector(name, model), load_detector("lenz2016", cascade_model)
    rgb = read_colour(SAMPLE / "sample_rgb.png", "colour image")
    depth = _read_depth(SAMPLE / "sample_depth.png")
    background = read_colour(SAMPLE / "sample_background.png", "background image")

    def per_frame(found):  # each detector with what it uses: the cascade the candidates, others the span
        def run():
            mask = object_mask(rgb, background, depth)
            rows = candidates(mask, depth, FOCAL_PX) if found.name == "lenz2016" else None
            return found.detect(GraspQuery(rgb, depth, FOCAL_PX, rows, mask.mask, OFFLINE_SPAN))

        return run

    result: dict = {"detector": detector.name}
    for key, found in (("", detector), ("cascade_", cascade)):
        result[f"{key}cold_seconds_per_frame"], _ = median_seconds(per_frame(found), 1)
        result[f"{key}seconds_per_frame"], ranked = median_seconds(per_frame(found), repeats)
        result[f"{key}best"] = {"rectangle": ranked.rectangle.corners.round(2).tolist(), "score": ranked.probability}
    search_s, _ = median_seconds(lambda: candidates(object_mask(rgb, background, depth), depth, FOCAL_PX), repeats)
    result.update({
        "search_seconds": search_s,
        "speedup_vs_cascade": result["cascade_seconds_per_frame"] / result["seconds_per_frame"],
        "threads": torch.get_num_threads(),
        "peak_rss_mib": peak_rss_mib(),
        "frame": "plugins/grasp/models/sample_rgb.png (640x480)",
        "command": command_line(),
    })  # fmt: skip
    if json_out:
        atomic_write_json(json_out, result)
    print(
        f"{detector.name}: {result['seconds_per_frame'] * 1000:.1f} ms a frame, cascade "
        f"{result['cascade_seconds_per_frame'] * 1000:.1f} ms in the same run ({result['speedup_vs_cascade']:.1f}x; "
        f"the object search and candidates {search_s * 1000:.1f} ms of the cascade's); peak memory "
        f"{result['peak_rss_mib']:.0f} MiB"
    )
    return result


def evaluate(data: Path, results: Path, json_out: Path | None, iterations: int, folds: int,
             max_images: int | None, work: Path | None = None, workers: int | Pool = 1,
             network_iterations: int = 0, compare: Path | None = None) -> dict:  # fmt: skip
    from dlrobo_grasp.evaluate import run  # noqa: PLC0415
    from dlrobo_grasp.report import earlier_tables, tables, write  # noqa: PLC0415

    if folds < 2:
        raise BadInputError("--folds must be at least 2")
    earlier = earlier_tables(compare) if compare is not None else None  # a bad directory fails before any fold
    start = time.perf_counter()
    result = run(
        data,
        iterations,
        folds,
        log=console.print,
        max_images=max_images,
        work=work,
        workers=workers,
        network_iterations=network_iterations,
    )
    from dlrobo_grasp.dataset import object_set_of  # noqa: PLC0415

    meta = {
        "command": command_line(),
        "data": str(data),
        "object_set": object_set_of(data),
        "images": result["images"],
        "rectangles": result["rectangles"],
        "folds": folds,
        "seconds": round(time.perf_counter() - start, 1),
        "preamble": [
            f"Produced by `dlrobo grasp eval` on {data} ({result['images']} images, {result['rectangles']} labelled",
            f"rectangles), {folds}-fold cross-validation; hyper-parameters picked on a validation tenth of each",
            "training part. Thesis: the extended Cornell set (1035 images, 280 objects). Values are fractions.",
        ],
    }
    paths = write(result, results, meta, earlier)
    if json_out is not None:
        atomic_write_json(json_out, {**{k: v for k, v in meta.items() if k != "preamble"}, **tables(result, earlier)})
    console.print("wrote " + ", ".join(str(p) for p in paths))
    return result


def _floating_figures(path: Path) -> dict | None:
    """The floating-gripper figures of an earlier results file (kept beside the articulated robot's)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(old, dict):
        return None
    if isinstance(old.get("floating_gripper"), dict):
        return old["floating_gripper"]
    if old.get("robot_model", "floating gripper") == "floating gripper" and "success" in old:
        return {k: old[k] for k in ("success", "ci95", "trials", "not_graspable", "by_category") if k in old}
    return None


def run_robot(robot, robot_name: str, detector: tuple[str, Path | None], trials: int, objects: int, seed: int,
              json_out: Path | None,
              results: Path | None, approach: str = "top-down", film: Path | None = None) -> dict:  # fmt: skip
    """Sec. 2.8 on a connected simulated robot: grasp trials with the detector, a summary and its files;
    with `film`, the first trial that got to the close as a picture strip and an MP4 in that directory."""
    from dlrobo_grasp.detectors import load_detector  # noqa: PLC0415
    from dlrobo_grasp.robot import run_trials, summary  # noqa: PLC0415

    found = load_detector(*detector)
    model = found.model_path
    start = time.perf_counter()
    filmed: dict | None = {} if film is not None else None
    done, frames = run_trials(robot, found, robot_name, trials, objects, seed, log=console.print, keep_frames=6,
                              approach=approach, film=filmed)  # fmt: skip
    if film is not None:
        from dlrobo_grasp.report import trial_strip_png, write_mp4  # noqa: PLC0415

        if not filmed:
            console.print("no trial got to the close: nothing filmed")
        else:
            stem = Path(film) / f"grasp-{robot_name}-trial"
            strip = atomic_write_bytes(stem.with_suffix(".png"), trial_strip_png(filmed, robot_name))
            movie = write_mp4(stem.with_suffix(".mp4"), filmed["film"])
            console.print(f"wrote {strip} and {movie} ({len(filmed['film'])} frames)")
    shown = model.resolve().relative_to(Path.cwd()) if model.resolve().is_relative_to(Path.cwd()) else model
    result = {**summary(done, robot_name, robot.model or "unspecified"), "seed": seed, "objects": objects,
              "model": str(shown), "detector": found.name, "approach": approach, "seconds": time.perf_counter() - start,
              "command": command_line()}  # fmt: skip
    if json_out:
        atomic_write_json(json_out, result)
    if results:
        from dlrobo_grasp.report import write_robot  # noqa: PLC0415

        floating = _floating_figures(Path(results) / f"grasp-robot-{robot_name}.json")
        if floating and result["robot_model"] != "floating gripper":
            result["floating_gripper"] = floating

        for path in write_robot(result, frames, Path(results)):
            console.print(f"wrote {path}")
    low, high = result["ci95"]
    thesis = result["thesis_success"]
    console.print(
        f"{robot_name}: {sum(t.held for t in done)} of {result['trials']} grasps held ({result['success']:.0%}, 95% "
        f"{low:.0%}-{high:.0%}; {result['not_graspable']} trial{'' if result['not_graspable'] == 1 else 's'} "
        "not graspable)" + (f"; thesis {thesis:.0%} on the real robot" if thesis else "")
    )
    return result

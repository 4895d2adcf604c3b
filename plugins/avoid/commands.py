"""The bodies of the `dlrobo avoid` commands (imported only when a command runs)."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from dlrobo.cli import command_line
from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo.frames import encode_png, read_colour
from dlrobo.measure import median_seconds, peak_rss_mib
from dlrobo.progress import progress
from dlrobo.workers import Pool
from dlrobo_avoid import dataset as ds
from dlrobo_avoid.bp import build_bp_network, float_bp, local_labels, psi_rates_ramp, spiking_bp
from dlrobo_avoid.experiment import CARDINALITIES, Bundle, Frames, evaluate, load_frames, train_bundle
from dlrobo_avoid.features import RegionGrid, region_features

console = Console(stderr=True)
ChipFor = Callable[[int], object]


def generate_dataset(out: Path, preset: str, seed: int, workers: int | Pool) -> dict:
    with progress(console) as update:
        manifest = ds.generate(
            out,
            preset=preset,
            seed=seed,
            workers=workers,
            progress=lambda done, total: update("render", done / total),
        )
    console.print(f"wrote {len(manifest['images'])} images to {out} ({manifest['counts']})")
    return manifest


def _frames(data: Path, workers: int, update) -> Frames:
    if not (data / "manifest.json").exists():
        console.print(f"no dataset at {data}: generating the thesis preset (seed 0)")
        ds.generate(
            data,
            preset="thesis",
            seed=0,
            workers=workers,
            progress=lambda done, total: update("render", done / total),
        )
    return load_frames(data, progress=update)


def train_models(data: Path, out: Path, chip_for: ChipFor) -> Bundle:
    with progress(console) as update:
        frames = load_frames(Path(data), progress=update)
        bundle = train_bundle(frames, chip_for(max(CARDINALITIES)), progress=update)
    _say_skipped(frames)
    height, width = frames.images[0].shape[:2]
    card = {"command": command_line(), "dataset": _dataset_meta(Path(data)), "skipped_images": frames.skipped,
            "image_size": [width, height]}  # fmt: skip
    path = bundle.save(Path(out), card)
    console.print(f"wrote {path} (+ .json card); BP tuned: {bundle.tuned}")
    return bundle


def _say_skipped(frames: Frames) -> None:
    if frames.skipped:
        console.print(f"skipped {frames.skipped} images (missing or corrupt image or label files)")


def _dataset_meta(root: Path) -> dict:
    manifest = json.loads((root / "manifest.json").read_text())
    return {k: manifest[k] for k in ("format", "version", "preset", "seed", "counts")}


def evaluate_models(data: Path, models: Path | None, out: Path, json_out: Path | None, chip_for: ChipFor, workers: int):
    from dlrobo_avoid import report  # noqa: PLC0415

    with progress(console) as update:
        frames = _frames(Path(data), workers, update)
        bundle = Bundle.load(models) if models else train_bundle(frames, chip_for(max(CARDINALITIES)), update)
        ev = evaluate(frames, bundle, chip_for, progress=update)
    _say_skipped(frames)
    meta = {
        "command": command_line(),
        "dataset": _dataset_meta(Path(data)),
        "bp_tuned": asdict(bundle.tuned),
        "bp_untuned": asdict(bundle.untuned),
        "machine": platform.processor() or platform.machine(),
    }
    paths = report.write(ev, Path(out), meta, json_out)
    paths.append(_bp_time_figure(frames, bundle, chip_for, Path(out) / "avoid-bp-time.png"))
    table = Table(title="Table 4.1 averages (ours)")
    for col in ("row", "precision", "recall"):
        table.add_column(col)
    for row in ev.rows:
        table.add_row(row["name"], f"{row['precision']:.3f}", f"{row['recall']:.3f}")
    Console().print(table)
    console.print("wrote " + ", ".join(str(p) for p in paths))
    return ev


def _bp_time_figure(frames, bundle: Bundle, chip_for: ChipFor, path: Path) -> Path:
    from dlrobo_avoid import report  # noqa: PLC0415

    test = [i for i, s in enumerate(frames.samples) if s.split == "test" and s.obstacle_class == "trees"]
    i = test[0]
    model = bundle.model("trees", 3, max(CARDINALITIES))
    scaled = bundle.scaler(frames.features[i])
    settings = bundle.untuned
    grid = scaled.shape[:2]
    n_reg = grid[0] * grid[1]
    record = np.arange(n_reg, 2 * n_reg)  # the mu neurons of the single model
    _, run, _ = spiking_bp(chip_for(max(CARDINALITIES)), [model], scaled, settings, record=record)
    ticks = [t for t in (2, 5, 10, 20, 40, settings.ticks) if t <= settings.ticks]
    png = report.bp_time_png(
        frames.images[i], local_labels(model.logits(scaled)), run.potentials, run.spikes, grid, ticks
    )
    return atomic_write_bytes(path, png)


def obstacle_maps(rgb: np.ndarray, bundle: Bundle, cardinality: int, chip, shared: bool = False) -> tuple[dict, object]:
    """Per-class mu rates (or float BP with chip None), one spiking run for all class models at once;
    `shared`: the models that meet the cardinality by weight sharing."""
    if cardinality not in CARDINALITIES:
        raise BadInputError(f"cardinality must be one of {CARDINALITIES}, got {cardinality}")
    if shared and any((c, 3, cardinality) not in bundle.shared for c in ds.CLASSES):
        have = sorted({k for _, _, k in bundle.shared}, reverse=True)
        raise BadInputError(f"the bundle has no weight-sharing models at cardinality {cardinality} (it has: "
                            f"{', '.join(map(str, have)) or 'none; retrain with `dlrobo avoid train`'})")  # fmt: skip
    scaled = bundle.scaler(region_features(rgb))
    models = [(bundle.shared if shared else bundle.models)[(c, 3, cardinality)] for c in ds.CLASSES]
    settings = bundle.tuned
    if chip is None:
        rates = [float_bp(psi_rates_ramp(m.logits(scaled), settings.epsilon), settings) for m in models]
        return dict(zip(ds.CLASSES, rates, strict=True)), None
    rates, run, _ = spiking_bp(chip, models, scaled, settings)
    return dict(zip(ds.CLASSES, rates, strict=True)), run


def detect_image(
    image: Path, chip, cardinality: int, models: Path, png: Path | None, json_out: Path | None, shared: bool = False
) -> dict:
    import cv2  # noqa: PLC0415

    bundle = Bundle.load(models)
    rgb = read_colour(image)
    # the features (8 px cells, Gabor and DoG scales in pixels) are those of the training images' scale, so
    # another size is rescaled to their width, its aspect ratio kept (bundles before the card said: 320x240)
    trained_width = int(bundle.card.get("image_size", ds.IMAGE_SIZE)[0])
    original = rgb.shape[1], rgb.shape[0]
    RegionGrid.of(original[1], original[0])  # a thumbnail is refused, not blown up
    if original[0] != trained_width:
        height = max(1, round(original[1] * trained_width / original[0]))
        shrink = original[0] > trained_width
        rgb = cv2.resize(rgb, (trained_width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    start = time.perf_counter()
    maps, run = obstacle_maps(rgb, bundle, cardinality, chip, shared)
    seconds = time.perf_counter() - start
    threshold = bundle.tuned.threshold
    labels = {c: m > threshold for c, m in maps.items()}
    combined = np.logical_or.reduce(list(labels.values()))  # sec. 4.4.4: OR of the class models
    result = {
        "image": str(image),
        "compute": "cpu (float BP)" if chip is None else getattr(chip, "name", "spiking"),
        "cardinality": cardinality,
        "weights": "shared" if shared else "support",
        "image_size": [rgb.shape[1], rgb.shape[0]],
        "resized_from": None if original[0] == rgb.shape[1] else list(original),
        "obstacle_fraction": float(combined.mean()),
        "per_class_fraction": {c: float(v.mean()) for c, v in labels.items()},
        "grid": list(combined.shape),
        "seconds": seconds,
        "spikes": None if run is None else run.neuron_spikes + run.axon_spikes,
        "energy_uj": None if run is None else run.energy_j * 1e6,
    }
    if png:
        atomic_write_bytes(png, _overlay_png(rgb, labels))
    if json_out:
        atomic_write_json(json_out, {**result, "obstacle_map": combined.astype(int).tolist()})
    classes = ", ".join(f"{c} {v:.0%}" for c, v in result["per_class_fraction"].items())
    energy = "" if run is None else f", {result['spikes']} spikes, {result['energy_uj']:.2f} uJ"
    w, h = result["image_size"]
    resized = "" if result["resized_from"] is None else f" (rescaled from {original[0]}x{original[1]} to {w}x{h})"
    print(
        f"{image}{resized}: {result['obstacle_fraction']:.0%} of regions are obstacles ({classes}); "
        f"{seconds * 1000:.1f} ms on {result['compute']}{energy}"
    )
    return result


COLOURS = {
    "trees": (40, 200, 40),
    "buildings": (230, 120, 30),
    "poles": (60, 120, 255),
    "fences": (240, 220, 40),
}


def _overlay_png(rgb: np.ndarray, labels: dict) -> bytes:
    import cv2  # noqa: PLC0415

    h, w = rgb.shape[:2]
    overlay = rgb.astype(np.float32).copy()
    for cls, mask in labels.items():
        up = cv2.resize(mask.astype(np.uint8), (mask.shape[1] * 8, mask.shape[0] * 8), interpolation=cv2.INTER_NEAREST)
        full = np.zeros((h, w), bool)
        full[: up.shape[0], : up.shape[1]] = up[:h, :w] > 0
        overlay[full] = 0.45 * overlay[full] + 0.55 * np.array(COLOURS[cls], np.float32)
    side = np.hstack([rgb, overlay.astype(np.uint8)])
    return encode_png(np.ascontiguousarray(side[..., ::-1]))


BENCH_FRAME = Path(__file__).resolve().parent / "models" / "sample_frame.png"


def _median_time(fn, repeats: int) -> float:
    return median_seconds(fn, repeats)[0]


def _numpy_lif_loop(n: int, ticks: int) -> None:
    """The baseline: a plain numpy int32 loop of the same update."""
    z = np.zeros(n, np.int32)
    thr = np.full(n, 8, np.int32)
    leak = np.full(n, -1, np.int32)
    for _ in range(ticks):
        z -= leak
        fired = z >= thr
        z[fired] = 0
        np.maximum(z, 0, out=z)


def _alternated(fns, rounds: int) -> list[float]:
    """Median seconds of each of `fns`, called in turn `rounds` times: both sides of a ratio see the same
    moments of a machine whose speed drifts."""
    times = [[] for _ in fns]
    for _ in range(rounds):
        for fn, kept in zip(fns, times, strict=True):
            start = time.perf_counter()
            fn()
            kept.append(time.perf_counter() - start)
    return [float(np.median(t)) for t in times]


def _lif_network(n: int, fan_out: int, seed: int = 0):
    import scipy.sparse as sp  # noqa: PLC0415

    from dlrobo.spiking import SpikingNetwork  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    if fan_out == 0:
        weights = sp.csc_matrix((n, n), dtype=np.int32)
    else:
        cols = np.repeat(np.arange(n), fan_out)
        rows = rng.integers(0, n, cols.size)
        weights = sp.csc_matrix((np.ones(cols.size, np.int32), (rows, cols)), shape=(n, n))
    return SpikingNetwork(0, threshold=np.full(n, 8), leak=np.full(n, -1), weights=weights, floor=np.zeros(n))


def benchmark(chip_for: ChipFor, models: Path, json_out: Path | None) -> dict:
    """Figures, each with its baseline measured in the same run (no timing is asserted anywhere)."""
    n, ticks = 100_000, 1000
    chip = chip_for(max(CARDINALITIES))
    empty, wired = _lif_network(n, 0), _lif_network(n, 8)
    t_cold_chip = _median_time(lambda: chip.run_spiking(empty, np.zeros(0), 5), 1)  # numba compiles: the cold call
    one = {"threads": 1} if "threads" in getattr(chip, "run_options", ()) else {}  # on one thread, as numpy runs
    _numpy_lif_loop(n, 10)  # the baseline's warm-up
    t_empty, t_numpy = _alternated(
        [lambda: chip.run_spiking(empty, np.zeros(0), ticks, **one), lambda: _numpy_lif_loop(n, ticks)], 5
    )
    t_empty_threads = _median_time(lambda: chip.run_spiking(empty, np.zeros(0), ticks), 3)  # halves side by side
    run = chip.run_spiking(wired, np.zeros(0), 200)
    t_wired = _median_time(lambda: chip.run_spiking(wired, np.zeros(0), 200), 3)
    baseline = n * ticks / t_numpy
    bundle = Bundle.load(models)
    rgb = read_colour(BENCH_FRAME)
    default_k = 8
    pipe_chip = chip_for(default_k)
    t_cold_frame = _median_time(lambda: obstacle_maps(rgb, bundle, default_k, pipe_chip), 1)  # the warm-up
    t_pipe = _median_time(lambda: obstacle_maps(rgb, bundle, default_k, pipe_chip), 15)
    t_features = _median_time(lambda: region_features(rgb), 15)  # where a frame's time goes
    scaled = bundle.scaler(region_features(rgb))
    models = [bundle.models[(c, 3, default_k)] for c in ds.CLASSES]
    settings = bundle.tuned
    t_build, bp = median_seconds(lambda: build_bp_network(models, scaled, settings), 15)
    readout = int(settings.ticks * settings.readout_from)
    t_chip = _median_time(
        lambda: pipe_chip.run_spiking(bp.network, bp.axon_rates, settings.ticks, count_from=readout), 15
    )
    _, tuned_run = obstacle_maps(rgb, bundle, default_k, pipe_chip)
    untuned_bundle = Bundle(bundle.scaler, bundle.models, bundle.untuned, bundle.untuned)
    _, untuned_run = obstacle_maps(rgb, untuned_bundle, default_k, pipe_chip)
    result = {
        "neuron_steps_per_s": n * ticks / t_empty,
        "numpy_int32_neuron_steps_per_s": baseline,
        "emulator_vs_numpy": (n * ticks / t_empty) / baseline,
        "neuron_steps_per_s_two_threads": n * ticks / t_empty_threads,
        "synaptic_events_per_s": run.synaptic_events / t_wired,
        "wired_network": {"neurons": n, "fan_out": 8, "ticks": 200, "spikes": run.neuron_spikes},
        "pipeline_fps": 1.0 / t_pipe,
        "pipeline": {
            "frame": f"{rgb.shape[1]}x{rgb.shape[0]}",
            "classes": len(ds.CLASSES),
            "cardinality": default_k,
            "ticks": bundle.tuned.ticks,
            "features_ms": t_features * 1000,
            "network_ms": t_build * 1000,  # the four class models wired as one spiking network
            "chip_ms": t_chip * 1000,  # its run on the chip (checks, the ticks, the read-out)
            "total_ms": t_pipe * 1000,
        },
        "spikes_per_frame": tuned_run.neuron_spikes + tuned_run.axon_spikes,
        "spikes_per_frame_untuned": untuned_run.neuron_spikes + untuned_run.axon_spikes,
        "uj_per_frame": tuned_run.energy_j * 1e6,
        "uj_per_frame_untuned": untuned_run.energy_j * 1e6,
        "power_mw_at_30fps": tuned_run.power_w(30.0) * 1e3,
        "cold_first_run_s": t_cold_chip,
        "cold_first_frame_s": t_cold_frame,
        "peak_rss_mib": peak_rss_mib(),
    }
    table = Table(title="dlrobo avoid bench")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key in (
        "neuron_steps_per_s",
        "numpy_int32_neuron_steps_per_s",
        "emulator_vs_numpy",
        "neuron_steps_per_s_two_threads",
        "synaptic_events_per_s",
        "pipeline_fps",
        "spikes_per_frame",
        "spikes_per_frame_untuned",
        "uj_per_frame",
        "power_mw_at_30fps",
        "cold_first_run_s",
        "cold_first_frame_s",
        "peak_rss_mib",
    ):
        table.add_row(key, f"{result[key]:.4g}")
    for key in ("features_ms", "network_ms", "chip_ms", "total_ms"):
        table.add_row(f"frame: {key}", f"{result['pipeline'][key]:.4g}")
    Console().print(table)
    if json_out:
        atomic_write_json(json_out, result)
    return result


def fly_trials(vehicle, chip, classes: tuple[str, ...], trials: int, seed: int, threshold: int, speedup: float,
               cardinality: int, models: Path, results: Path, json_out: Path | None,
               series: bool = False) -> dict:  # fmt: skip
    """Table 4.2 on the simulated AirRobot: detect, choose a motion, fly it, for `trials` scenes per class
    (or, `series`, `trials` fence-then-pole courses as in Fig. 4.8)."""
    from dlrobo_avoid import flight  # noqa: PLC0415

    if trials < 1 or threshold < 1 or speedup <= 0:
        raise BadInputError("--trials and --threshold must be at least 1 and --speedup positive")
    unknown = [c for c in classes if c not in flight.PREFERENCE]
    if unknown:
        raise BadInputError(f"no manoeuvres for {', '.join(unknown)}; fly among {', '.join(flight.PREFERENCE)}")
    if cardinality not in CARDINALITIES:
        raise BadInputError(f"cardinality must be one of {CARDINALITIES}, got {cardinality}")
    bundle = Bundle.load(models)
    settings = bundle.tuned

    def detect(rgb: np.ndarray, cls: str) -> np.ndarray:
        scaled = bundle.scaler(region_features(rgb))
        rates, _, _ = spiking_bp(chip, [bundle.model(cls, 3, cardinality)], scaled, settings)
        return (rates[0] > settings.threshold).astype(float)

    if series:
        table = flight.series(vehicle, detect, trials, seed, threshold, speedup, log=console.print)
        paths = flight.write_series(table, results, command_line(), json_out)
        console.print(f"{len(table['runs'])} courses: {table['success']:.0%} passed; wrote "
                      + ", ".join(str(p) for p in paths))  # fmt: skip
        return table
    table = flight.trials(vehicle, detect, classes, trials, seed, threshold, speedup, log=console.print)
    paths = flight.write(table, results, command_line(), json_out)
    tot = table["total"]
    console.print(
        f"{tot['tests']} flights: classification {tot['classification']:.0%}, motion {tot['motion']:.0%}, "
        f"overall {tot['overall']:.0%} (thesis 100% / 96% / 96%); wrote " + ", ".join(str(p) for p in paths)
    )
    return table

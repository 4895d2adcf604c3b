"""The bodies of the `dlrobo cut` commands (imported only when a command runs)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from rich.console import Console

from dlrobo.cli import command_line
from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, figure_png
from dlrobo.workers import Pool

console = Console(stderr=True)
TEMPERATURE_RANGE_C = (-30.0, 90.0)  # food from the freezer to just off the boil: where `--temperature` is accepted


def collect(out: Path, robot: str, cuts: int | None, preset: str, seed: int, workers: int | Pool, knife: str,
            materials: Path | None) -> dict:  # fmt: skip
    from dlrobo.progress import progress  # noqa: PLC0415
    from dlrobo_cut.collect import collect as record  # noqa: PLC0415

    start = time.perf_counter()
    with progress(console) as update:
        manifest = record(
            out, robot, cuts, preset, seed, workers, knife, materials,
            lambda done, total: update("record cuts", done / total),
        )  # fmt: skip
    console.print(
        f"wrote {manifest['cuts']} cuts ({manifest['seconds']:.0f} s at 100 Hz, {manifest['through']} cut through; "
        f"settings {manifest['settings']}) to {out} in {time.perf_counter() - start:.0f} s"
    )
    return manifest


def _prepared(data: Path, seed: int, say=console.print):
    from dlrobo_cut.data import load_cuts  # noqa: PLC0415
    from dlrobo_cut.training import prepare  # noqa: PLC0415

    cutset = load_cuts(data)
    skipped = ", ".join(f"{n} {why}" for why, n in cutset.skipped.items()) or "none"
    say(f"{len(cutset.cuts)} cuts from {data} (skipped: {skipped})")
    return prepare(cutset.cuts, seed), cutset


def train(data: Path, out: Path, iterations: int, seed: int) -> Path:
    """Under torchrun (`torchrun --nproc-per-node N $(which dlrobo) cut train ...`) the ranks share the
    training examples (`dlrobo.distributed`) and rank 0 alone prints and writes."""
    import torch  # noqa: PLC0415

    from dlrobo import distributed  # noqa: PLC0415
    from dlrobo_cut.training import absolute, errors_mm, save_model, train_deepmpc  # noqa: PLC0415

    rank, world = distributed.start()
    say = console.print if rank == 0 else (lambda *_: None)
    start = time.perf_counter()
    prepared, cutset = _prepared(data, seed, say)
    if world > 1:
        say(f"data-parallel training on {world} ranks (torchrun), {torch.get_num_threads()} thread(s) each")
    work = Path(out).with_suffix(".ckpt")
    model, _, metrics = train_deepmpc(prepared, work, (iterations,) * 3, seed, say)
    if rank != 0:
        distributed.barrier()  # rank 0 writes the model
        return Path(out).with_suffix(".safetensors")
    with torch.no_grad():
        err = errors_mm(absolute(model(prepared.val.v, prepared.val.u).numpy(), prepared, prepared.val), prepared.val)
    card = {
        "command": command_line(),
        "data": str(data),
        "data_fingerprint": prepared.fingerprint,
        "robot": _robot(data),  # the robot whose cuts it learnt
        "cuts": len(cutset.cuts),
        "skipped": cutset.skipped,
        "split_seed": seed,
        "phases": metrics,
        "val_error_mm_at_0.5s": float(err[:, -1].mean()),
        "train_seconds": round(time.perf_counter() - start, 1),
        "ranks": world,
    }
    path = save_model(out, model, prepared.scaling, card)
    console.print(f"validation error at 0.5 s: {card['val_error_mm_at_0.5s']:.2f} mm; wrote {path} (+ .json card)")
    distributed.barrier()
    return path


def evaluate(data: Path, work: Path, results: Path, json_out: Path | None, iterations: int, seed: int,
             workers: Pool | None = None, compare: Path | None = None) -> dict:  # fmt: skip
    from dlrobo_cut.evaluate import run, train_side_by_side  # noqa: PLC0415
    from dlrobo_cut.report import earlier_run, write  # noqa: PLC0415

    earlier = earlier_run(compare) if compare is not None else None
    start = time.perf_counter()
    prepared, cutset = _prepared(data, seed)
    if workers is not None and (workers.processes > 1 or workers.ray):
        console.print("training the deep models side by side")
        train_side_by_side(data, work, iterations, seed, workers, console.print)
    table = run(prepared, work, iterations, seed, console.print)
    table.update({"command": command_line(), "data": str(data), "skipped": cutset.skipped,
                  "robot": _robot(data), "seconds": round(time.perf_counter() - start, 1)})  # fmt: skip
    if earlier is not None:
        table["earlier"] = earlier
    paths = write(table, results)
    if json_out is not None:
        atomic_write_json(json_out, table)
    console.print("wrote " + ", ".join(str(p) for p in paths))
    return table


def predict(model_path: Path, cut_path: Path, at_s: float, png: Path | None, json_out: Path | None) -> dict:
    """Predict 0.5 s ahead of `at_s` in one recorded cut with a saved model; plot against the truth."""
    import torch  # noqa: PLC0415

    from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, WINDOW_BLOCKS, B, chain, load_cut, to_blocks  # noqa: PLC0415
    from dlrobo_cut.training import load_model  # noqa: PLC0415

    model, card = load_model(model_path)
    cut = load_cut(cut_path)
    start_block = int(round(at_s * 100 / B)) - PAST_BLOCKS
    n_blocks = len(cut.position) // B
    if start_block < 0 or start_block + WINDOW_BLOCKS > n_blocks:
        lo, hi = PAST_BLOCKS * B / 100, (n_blocks - FUTURE_BLOCKS - 1) * B / 100
        raise BadInputError(f"--at {at_s} s is outside this cut's predictable range {lo:.1f}-{hi:.1f} s")
    span = slice(start_block * B, (start_block + WINDOW_BLOCKS) * B)
    rel, forces, anchor = to_blocks(cut.position[None, span], cut.force[None, span])
    v = torch.from_numpy(np.concatenate([rel, forces], -1)).float()
    with torch.no_grad():
        t0 = time.perf_counter()
        pred = model(v, torch.from_numpy(forces).float()).numpy().astype(np.float64)
        ms = (time.perf_counter() - t0) * 1000
    predicted = chain(pred, anchor[:, PAST_BLOCKS])[0]
    first = (start_block + PAST_BLOCKS + 1) * B
    truth = cut.position[first : first + FUTURE_BLOCKS * B]
    err = np.linalg.norm(predicted - truth, axis=-1) * 1000
    result = {"cut": str(cut_path), "material": cut.material, "at_s": at_s, "error_mm_at_0.5s": float(err[-1]),
              "mean_error_mm": float(err.mean()), "predict_ms": ms, "model": str(model_path)}  # fmt: skip
    if png is not None:
        _plot(cut, predicted, first, png, result)
        result["png"] = str(png)
    if json_out is not None:
        atomic_write_json(json_out, result)
    return result


def _plot(cut, predicted: np.ndarray, first: int, png: Path, result: dict) -> None:

    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    t = np.arange(len(cut.position)) / 100
    tf = np.arange(first, first + len(predicted)) / 100
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, k, label in zip(axes[:2], (0, 2), ("X (sawing)", "Z (vertical)"), strict=True):
        ax.plot(t, cut.position[:, k] * 1000, color="0.4", label="recorded")
        ax.plot(tf, predicted[:, k] * 1000, color="tab:red", lw=2, label="DeepMPC, 0.5 s ahead")
        ax.axvline(first / 100, color="0.7", ls=":")
        ax.set_ylabel(f"{label} mm")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[2].plot(t, cut.force[:, 0], label="F_x")
    axes[2].plot(t, cut.force[:, 2], label="F_z")
    axes[2].set_ylabel("force N")
    axes[2].set_xlabel("time s")
    axes[2].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{cut.material}: error at 0.5 s {result['error_mm_at_0.5s']:.2f} mm")
    fig.tight_layout()
    atomic_write_bytes(png, figure_png(fig))


def _cutting_backend(robot: str, materials: Path | None):
    from dlrobo.compose import open_backend  # noqa: PLC0415

    backend = open_backend(robot, ("force_control",), command="dlrobo cut run",
                           materials_file=str(materials) if materials else None)  # fmt: skip
    backend.connect()
    station_experimenter(backend)  # a station without one cannot say what it can cut: a clear error now
    return backend


def _robot(data: Path) -> str | None:
    """The robot a cut collection was recorded on, with what it was modelled as (e.g. "pr2-articulated")."""
    try:
        manifest = json.loads((Path(data) / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    robot, model = manifest.get("robot"), manifest.get("robot_model")
    return f"{robot}-{model}" if robot and model else robot


def station_experimenter(backend):
    """The simulator's experimenter of a cutting station: its materials and knives, how deep the item is cut."""
    from dlrobo.capabilities import CuttingExperimenter  # noqa: PLC0415
    from dlrobo.compose import experimenter_for  # noqa: PLC0415

    return experimenter_for(backend, CuttingExperimenter)


def run(robot: str, material: str, knife: str, temperature: float | None, controller: str, model: Path,
        clock: str, iterations_per_sample: int, seconds: float, materials: Path | None, png: Path | None,
        json_out: Path | None, rt_priority: int) -> dict:  # fmt: skip
    """One cut on the robot: DeepMPC (two processes) or a stiffness controller."""
    from dlrobo_cut.collect import tune  # noqa: PLC0415
    from dlrobo_cut.controllers import FIXED  # noqa: PLC0415
    from dlrobo_cut.mpc import ControlLoop  # noqa: PLC0415
    from dlrobo_cut.training import load_model  # noqa: PLC0415

    if seconds <= 0 or iterations_per_sample < 1:
        raise BadInputError("--seconds must be positive and --iterations-per-sample at least 1")
    if temperature is not None and not TEMPERATURE_RANGE_C[0] <= temperature <= TEMPERATURE_RANGE_C[1]:
        low, high = TEMPERATURE_RANGE_C
        raise BadInputError(f"--temperature {temperature} C is outside the contact model's range {low} to {high} C")
    if controller == "deepmpc":
        load_model(model)  # a missing or corrupt model is one clear error before anything starts
    backend = _cutting_backend(robot, materials)
    try:
        loop = ControlLoop(backend, seconds, rt_priority=rt_priority)
        scene = {"material": material, "knife": knife, "temperature_c": temperature}
        if controller == "tuned":
            params = tune(backend, material, seconds)
        backend.reset(**scene)
        if controller == "deepmpc":
            result = loop.deepmpc(str(model), material, clock=clock, iterations_per_sample=iterations_per_sample)
        else:
            result = loop.stiffness(FIXED if controller == "generic" else params, material, controller)
    finally:
        backend.close()
    summary = {**result.summary(), "knife": knife, "temperature_c": temperature, "clock": clock,
               "command": command_line()}  # fmt: skip
    if png is not None:
        _plot_run(result, png)
        summary["png"] = str(png)
    if json_out is not None:
        atomic_write_json(json_out, summary)
    return summary


def _plot_run(result, png: Path) -> None:
    import matplotlib  # noqa: PLC0415

    from dlrobo.files import figure_png  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    t = np.arange(len(result.position)) / 100
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    axes[0].plot(t, result.position[:, 0] * 100, label="X (sawing)")
    axes[0].plot(t, result.position[:, 2] * 100, label="Z (vertical)")
    axes[0].set_ylabel("knife position cm")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, result.force[:, 0], label="F_x")
    axes[1].plot(t, result.force[:, 2], label="F_z")
    axes[1].set_ylabel("force sent N")
    axes[1].set_xlabel("time s")
    axes[1].legend(fontsize=8)
    fig.suptitle(f"{result.controller} cutting {result.material}: {result.rate_cm_s:.2f} cm/s"
                 + (" (through)" if result.through else " (not through)"))  # fmt: skip
    fig.tight_layout()
    atomic_write_bytes(png, figure_png(fig))


def rates(robot: str, model: Path, materials: list[str] | None, trials: int, seed: int, seconds: float,
          variety: bool, iterations_per_sample: int, results: Path, json_out: Path | None, realtime: bool,
          compare: Path | None, rt_priority: int) -> dict:  # fmt: skip
    from dlrobo_cut import rates as experiment  # noqa: PLC0415
    from dlrobo_cut.training import load_model  # noqa: PLC0415

    if trials < 1 or seconds <= 0:
        raise BadInputError("--trials must be at least 1 and --seconds positive")
    load_model(model)
    earlier = experiment.earlier_run(compare) if compare is not None else None
    backend = _cutting_backend(robot, None)
    try:
        known = station_experimenter(backend).materials()
        chosen = tuple(materials or experiment.MATERIALS)
        unknown = [m for m in chosen if m not in known]
        if unknown:
            raise BadInputError(f"unknown material(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        table = experiment.measure(backend, model, chosen, trials, seed, seconds, variety,
                                   iterations_per_sample=iterations_per_sample, log=console.print,
                                   realtime=realtime, rt_priority=rt_priority)  # fmt: skip
    finally:
        backend.close()
    if earlier is not None:
        table["earlier"] = earlier
    paths = experiment.write(table, results, command_line(), json_out)
    console.print("wrote " + ", ".join(str(p) for p in paths))
    return table

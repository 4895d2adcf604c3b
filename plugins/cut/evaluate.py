"""`dlrobo cut eval`: every model of Fig. 3.7 / Table 3.1 trained on the same 70/10/20 class-balanced split
and scored on the test windows: mean L2 distance (mm) from predicted to true position at every horizon
step from 0.01 s to 0.5 s, the mean and 95% interval (2.5th-97.5th percentile) at 0.5 s, and the time
one window's 0.5 s prediction takes. Deep models are checkpointed in the work directory, so a rerun
(or a killed run) does not train them again.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from dlrobo.workers import Pool, map_jobs
from dlrobo_cut.baselines import ARMAX, GaussianProcess, GMMLinear, KNearest, LinearStateSpace, rollout
from dlrobo_cut.data import FUTURE_BLOCKS, B
from dlrobo_cut.model import DeepMPC, RecurrentDeep, SimpleDeep, lbfgs, weight_decay
from dlrobo_cut.training import (
    DECAY,
    Prepared,
    absolute,
    errors_mm,
    prepare,
    resume_or_train,
    train_deepmpc,
    train_rollout,
)

#: Table 3.1 of the thesis: mean, 95% interval low and high at 0.5 s (mm), and our row names.
THESIS = {
    "Linear state-space": (11.46, 0.89, 38.58),
    "GMM-linear": (8.96, 0.58, 31.80),
    "ARMAX": (8.66, 0.79, 31.36),
    "Simple deep": (4.90, 0.52, 18.31),
    "5-NN": (4.25, 0.22, 19.24),
    "DeepMPC, non-recurrent": (3.80, 0.35, 15.03),
    "Gaussian process": (3.56, 0.27, 14.85),
    "Recurrent deep": (3.27, 0.47, 12.14),
    "DeepMPC, random init": (2.78, 0.33, 10.41),
    "DeepMPC": (1.78, 0.16, 7.55),
}
TIMING_WINDOWS = 20


def _timed(predict_one: Callable[[int], object], count: int) -> float:
    times = []
    for i in range(max(1, count)):
        start = time.perf_counter()
        predict_one(i)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000.0)


def _torch_model(name: str, make, train_fn, work: Path, key: dict, log) -> tuple[torch.nn.Module, dict]:
    """The model trained by `train_fn`, or read back from its checkpoint; with the fit's metrics."""
    model = make()

    def fit():
        log(f"{name}: training")
        return train_fn(model)

    result = resume_or_train(work / f"{name}.safetensors", model, key, fit, log, name)
    return model.eval(), result


def _one_step(model: SimpleDeep, data: Prepared, iterations: int, log) -> dict:
    """The simple two-layer network, trained for one-step prediction."""
    _, v_cur, u_next, x_next = data.pairs
    fit = lbfgs(
        list(model.parameters()),
        lambda: ((model.step(v_cur, u_next) - x_next) ** 2).sum(-1).mean() + DECAY * weight_decay(model),
        iterations,
        on_progress=lambda i, loss: log(f"  iteration {i}: objective {loss:.4f}"),
    )
    return {"iterations": fit.iterations, "objective": fit.train_loss}


#: the deep models of the table, each seeded on its own (so that they can be trained in any order)
DEEP_MODELS = ("simple_deep", "deepmpc", "recurrent_deep", "deepmpc_random_init")


def train_deep(name: str, data: Prepared, work: Path, iterations: int, seed: int, log) -> tuple:
    """One deep model of the table, trained, or read back from its checkpoint in `work`: (model, fit), or
    for "deepmpc" (the recurrent model, its phase-2 non-recurrent self, per-phase fits)."""
    key = {"data": data.fingerprint, "seed": seed, "iterations": iterations}
    if name == "deepmpc":
        return train_deepmpc(data, work / "deepmpc", (iterations,) * 3, seed, log)
    if name == "simple_deep":
        torch.manual_seed(seed)
        return _torch_model(name, SimpleDeep, lambda m: _one_step(m, data, iterations, log), work, key, log)
    rollout_fit = lambda m: train_rollout(m, data, iterations, log)  # noqa: E731
    torch.manual_seed(seed + (1 if name == "recurrent_deep" else 2))
    return _torch_model(name, RecurrentDeep if name == "recurrent_deep" else DeepMPC, rollout_fit, work, key, log)


def train_side_by_side(cuts_dir: Path, work: Path, iterations: int, seed: int, pool: Pool, log=print) -> None:
    """Train the deep models of the table at once, one process each (on `pool`), into their checkpoints
    in `work`, from which `run` then reads them back; models already trained are only read back."""
    Path(work).mkdir(parents=True, exist_ok=True)
    threads = 1 if pool.ray else max(1, torch.get_num_threads() // pool.processes)
    jobs = [(str(cuts_dir), str(work), iterations, seed, name, threads) for name in DEEP_MODELS]
    for name, lines in map_jobs(_train_job, jobs, pool):
        for line in lines:
            log(f"{name}: {line}" if line.startswith("  ") else line)


def _train_job(job: tuple) -> tuple[str, list[str]]:
    from dlrobo_cut.data import load_cuts  # noqa: PLC0415

    cuts_dir, work, iterations, seed, name, threads = job
    torch.set_num_threads(threads)
    lines: list[str] = []
    train_deep(name, prepare(load_cuts(Path(cuts_dir)).cuts, seed), Path(work), iterations, seed, lines.append)
    return name, lines


def run(data: Prepared, work: Path, iterations: int = 600, seed: int = 0, log=print) -> dict:
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    test, val = data.test, data.val
    v_prev, v_cur, u_next, x_next = data.pairs
    x_pairs = torch.cat([v_cur, u_next], 1).numpy().astype(np.float64)
    y_pairs = x_next.numpy().astype(np.float64)
    tv, tu = test.v.numpy().astype(np.float64), test.u.numpy().astype(np.float64)
    rows: dict[str, dict] = {}
    setting = np.array([data.split[2][o].setting for o in test.owner])  # how each test window was recorded

    def score(name: str, predicted: np.ndarray, ms: float) -> None:
        err = errors_mm(predicted, test)
        final = err[:, -1]
        rows[name] = {
            "name": name,
            "mean_mm": float(final.mean()),
            "ci95_low_mm": float(np.percentile(final, 2.5)),
            "ci95_high_mm": float(np.percentile(final, 97.5)),
            "predict_ms": ms,
            "curve_mm": err.mean(0).round(4).tolist(),
            "by_setting_mm": {str(s): float(final[setting == s].mean()) for s in np.unique(setting)},
        }
        log(f"{name}: {rows[name]['mean_mm']:.2f} mm at 0.5 s ({ms:.2f} ms per prediction)")

    def block_model(name: str, model) -> None:
        pred = rollout(model.predict, tv, tu)
        ms = _timed(lambda i: rollout(model.predict, tv[i : i + 1], tu[i : i + 1]), min(TIMING_WINDOWS, len(tv)))
        score(name, absolute(pred, data, test), ms)

    def val_error(model) -> float:
        pred = rollout(model.predict, val.v.numpy().astype(np.float64), val.u.numpy().astype(np.float64))
        return float(errors_mm(absolute(pred, data, val), val)[:, -1].mean())

    log("Linear state-space: fitting")
    block_model("Linear state-space", LinearStateSpace().fit(x_pairs, y_pairs, val_error))
    log("GMM-linear: fitting")
    block_model("GMM-linear", GMMLinear(seed=seed).fit(x_pairs[::2], y_pairs[::2]))
    log("ARMAX: fitting (statsmodels)")
    armax = ARMAX(seed=seed).fit(data.split[0])
    start = time.perf_counter()
    predicted = np.array([armax.predict_window(p, f) for p, f in zip(test.position, test.force, strict=True)])
    score("ARMAX", predicted, (time.perf_counter() - start) / len(predicted) * 1000.0)
    log("5-NN: fitting")
    block_model("5-NN", KNearest(5).fit(x_pairs, y_pairs))
    log("Gaussian process: fitting")
    gp = GaussianProcess(seed=seed).fit(x_pairs, y_pairs, val_error)
    log(f"Gaussian process: length scale {gp.length_scale}, noise {gp.noise} (chosen on validation)")
    block_model("Gaussian process", gp)
    rows["Gaussian process"]["kernel"] = {
        "rbf_length_scale": gp.length_scale,
        "noise": gp.noise,
        "pairs": gp.pairs,
    }

    def deep(name: str, model: torch.nn.Module) -> None:
        with torch.no_grad():
            pred = model(test.v, test.u).numpy()
            ms = _timed(lambda i: model(test.v[i : i + 1], test.u[i : i + 1]), min(TIMING_WINDOWS, len(tv)))
        score(name, absolute(pred, data, test), ms)

    simple, _ = train_deep("simple_deep", data, work, iterations, seed, log)
    deep("Simple deep", simple)
    trained, nonrecurrent, phases = train_deep("deepmpc", data, work, iterations, seed, log)
    deep("DeepMPC, non-recurrent", nonrecurrent.eval())
    recurrent, recurrent_fit = train_deep("recurrent_deep", data, work, iterations, seed, log)
    deep("Recurrent deep", recurrent)
    random_init, random_fit = train_deep("deepmpc_random_init", data, work, iterations, seed, log)
    deep("DeepMPC, random init", random_init)
    deep("DeepMPC", trained.eval())
    curves = {"DeepMPC": phases["phase3"], "Recurrent deep": recurrent_fit, "DeepMPC, random init": random_fit}
    return {
        "iterations": iterations,
        # validation error at 0.5 s (mm) against recurrent-training L-BFGS iterations (DeepMPC: phase 3,
        # after its two pre-training phases)
        "training_curves": {name: fit.get("val_curve_mm", []) for name, fit in curves.items()},
        "rows": [rows[name] for name in THESIS],
        "horizon_s": [round((k + 1) / 100, 2) for k in range(FUTURE_BLOCKS * B)],
        "test_windows": int(len(test.v)),
        "test_cuts": len(data.split[2]),
        "train_cuts": len(data.split[0]),
        "val_cuts": len(data.split[1]),
        "test_windows_by_setting": {
            str(k): int(n) for k, n in zip(*np.unique(setting, return_counts=True), strict=True)
        },
        "data_fingerprint": data.fingerprint,
    }

"""Results of `dlrobo cut eval`: docs/results/cut-prediction.{md,json,png}, the thesis's numbers beside ours."""

from __future__ import annotations

import json
from pathlib import Path

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, figure_png
from dlrobo_cut.evaluate import THESIS


def markdown(table: dict) -> str:
    rows = {r["name"]: r for r in table["rows"]}
    ours, recurrent, random_init = rows["DeepMPC"], rows["Recurrent deep"], rows["DeepMPC, random init"]
    lines = [
        "# Cutting-dynamics prediction (thesis Fig. 3.7 and Table 3.1)",
        "",
        "Produced by `dlrobo cut eval`. Each model gets 0.7 s of past positions and forces and 0.5 s of future",
        "forces and predicts the knife's trajectory; L2 distance to the recorded one at 0.5 s, in mm.",
        f"Ours: {table['train_cuts']}/{table['val_cuts']}/{table['test_cuts']} train/validation/test cuts recorded by",
        f"`dlrobo cut collect` on the simulated `{table.get('robot') or 'pr2'}` (20 materials, class-balanced split), "
        f"{table['test_windows']} test windows; thesis: 1488 real PR2 cuts.",
        "95% interval: 2.5th to 97.5th percentile of the test windows' errors. Time: one window's 0.5 s",
        "prediction, a window at a time, on this 2-core CPU machine (the thesis's MATLAB timings are not comparable).",
        "",
        "| model | mean (ours) | 95% low | 95% high | mean (thesis) | 95% low | 95% high | predict ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, ref in THESIS.items():
        r = rows[name]
        lines.append(
            f"| {name} | {r['mean_mm']:.2f} | {r['ci95_low_mm']:.2f} | {r['ci95_high_mm']:.2f} | "
            f"{ref[0]:.2f} | {ref[1]:.2f} | {ref[2]:.2f} | {r['predict_ms']:.2f} |"
        )
    best = min(table["rows"], key=lambda r: r["mean_mm"])
    lowest_high = min(table["rows"], key=lambda r: r["ci95_high_mm"])
    lines += [
        "",
        f"- Lowest error at 0.5 s: {best['name']} ({best['mean_mm']:.2f} mm).",
        f"- DeepMPC vs the standard recurrent network: {100 * (1 - ours['mean_mm'] / recurrent['mean_mm']):.0f}% "
        "lower (thesis 46%).",
        f"- DeepMPC vs its randomly initialised self: {100 * (1 - ours['mean_mm'] / random_init['mean_mm']):.0f}% "
        "lower (thesis 36%).",
        f"- Lowest upper bound of the 95% interval: {lowest_high['name']} ({lowest_high['ci95_high_mm']:.2f} mm).",
        *_earlier(table),
        *_gp_kernel(table),
        "",
        *_by_setting(table),
        f"Every deep model had {table.get('iterations', '?')} L-BFGS iterations (DeepMPC: per phase). The right",
        "panel of the figure shows the validation error during recurrent training: what pre-training buys",
        "at a given training budget.",
        "",
        "![error against horizon](cut-prediction.png)",
        "",
    ]
    return "\n".join(lines)


EARLIER_ROWS = ("DeepMPC", "Recurrent deep", "DeepMPC, random init", "5-NN")


def earlier_run(path: Path) -> dict:
    """A few models' mean 0.5 s errors and the robot of an earlier `cut eval` JSON, to show beside a new run."""
    try:
        data = json.loads(Path(path).read_text())
        means = {r["name"]: float(r["mean_mm"]) for r in data["rows"] if r["name"] in EARLIER_ROWS}
    except FileNotFoundError:
        raise BadInputError(f"--compare: {path} does not exist") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BadInputError(f"--compare: {path} is not a cut-prediction.json ({exc})") from None
    return {"file": str(path), "robot": data.get("robot") or "pr2-point-mass", "mean_mm": means}


def _earlier(table: dict) -> list[str]:
    e = table.get("earlier")
    if not e:
        return []
    cells = ", ".join(f"{name} {mm:.2f}" for name, mm in e["mean_mm"].items())
    return [f"- Before, on `{e['robot']}` ({e['file']}): {cells} mm at 0.5 s."]


def _gp_kernel(table: dict) -> list[str]:
    kernel = next((r.get("kernel") for r in table["rows"] if r["name"] == "Gaussian process"), None)
    if not kernel:
        return []
    return [
        f"- Gaussian process: RBF length scale {kernel['rbf_length_scale']}, noise {kernel['noise']} (of each "
        f"output's deviation), over {kernel['pairs']} training pairs; chosen on the validation windows' rollouts."
    ]


def _by_setting(table: dict) -> list[str]:
    """Mean error at 0.5 s per recording setting (sec. 3.8's three): where the models differ."""
    counts = table.get("test_windows_by_setting")
    if not counts:
        return []
    settings = sorted(counts)
    lines = [
        "Mean error at 0.5 s (mm) by how the test cut was recorded (test windows in brackets):",
        "",
        "| model | " + " | ".join(f"{s} ({counts[s]})" for s in settings) + " |",
        "|---|" + "---|" * len(settings),
    ]
    for row in table["rows"]:
        lines.append(f"| {row['name']} | " + " | ".join(f"{row['by_setting_mm'][s]:.2f}" for s in settings) + " |")
    return [*lines, ""]


def plot(table: dict) -> bytes:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    curves = {name: c for name, c in table.get("training_curves", {}).items() if c}
    fig, axes = plt.subplots(1, 2 if curves else 1, figsize=(12 if curves else 7, 4.5), squeeze=False)
    ax = axes[0, 0]
    for row in table["rows"]:
        style = {"lw": 2.5, "color": "black"} if row["name"] == "DeepMPC" else {"lw": 1.2}
        ax.plot(table["horizon_s"], row["curve_mm"], label=row["name"], **style)
    ax.set_xlabel("prediction time into the future (s)")
    ax.set_ylabel("mean L2 error (mm)")
    ax.set_title("Prediction error against horizon (cf. thesis Fig. 3.7)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    if curves:
        ax = axes[0, 1]
        for name, curve in curves.items():
            style = {"lw": 2.5, "color": "black"} if name == "DeepMPC" else {"lw": 1.2}
            ax.plot([i for i, _ in curve], [v for _, v in curve], label=name, **style)
        ax.set_xlabel("L-BFGS iterations of recurrent training (DeepMPC: phase 3, after phases 1-2)")
        ax.set_ylabel("validation error at 0.5 s (mm)")
        ax.set_title("Recurrent training")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return figure_png(fig, dpi=100)


def write(table: dict, results: Path) -> list[Path]:
    results = Path(results)
    thesis = {name: {"mean_mm": m, "ci95_low_mm": lo, "ci95_high_mm": hi} for name, (m, lo, hi) in THESIS.items()}
    paths = [
        atomic_write_json(results / "cut-prediction.json", {**table, "thesis": thesis}),
        atomic_write_bytes(results / "cut-prediction.md", markdown(table).encode()),
        atomic_write_bytes(results / "cut-prediction.png", plot(table)),
    ]
    return paths

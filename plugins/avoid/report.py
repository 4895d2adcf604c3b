"""Results of `dlrobo avoid eval`: Markdown + JSON + PNG with the thesis's numbers beside ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlrobo.files import atomic_write_bytes, atomic_write_json, figure_png
from dlrobo_avoid.thesis import CLASS_ORDER, TABLE_4_1


def _thesis(row: dict) -> dict | None:
    key = (row["model"], row["spatially_varying"], row["cardinality"])
    return TABLE_4_1.get(key)


def markdown(ev, meta: dict) -> str:
    lines = [
        "# Obstacle classification (thesis Table 4.1)",
        "",
        "Produced by `dlrobo avoid eval`. Each cell: ours / thesis, precision and recall as fractions.",
        "Ours: synthetic SAPIEN dataset (see the JSON's `dataset`), region-level metrics on the test split;",
        'thesis: 120 real campus images. The "Full MRF" rows run belief propagation as spiking LLIF neurons on',
        "the neurochip emulator, with the chip's cardinality set to the row's.",
        "",
        "| row | " + " | ".join(f"{c} P | {c} R" for c in (*CLASS_ORDER, "average")) + " |",
        "|---|" + "---|---|" * (len(CLASS_ORDER) + 1),
    ]
    for row in ev.rows:
        thesis = _thesis(row)
        cells = []
        for c in (*CLASS_ORDER, "average"):
            ours = row["per_class"][c] if c != "average" else {"precision": row["precision"], "recall": row["recall"]}
            ref = thesis[c] if thesis else (float("nan"), float("nan"))
            cells += [
                f"{ours['precision']:.3f} / {ref[0] / 100:.3f}",
                f"{ours['recall']:.3f} / {ref[1] / 100:.3f}",
            ]
        lines.append(f"| {row['name']} | " + " | ".join(cells) + " |")
    e = ev.energy
    lines += [
        "",
        "## Spikes and energy per frame (spatially varying, cardinality 110, one class model, 45 pJ per spike)",
        "",
        "| BP setting | ticks | spikes per frame | energy per frame (uJ) | test precision | test recall |",
        "|---|---|---|---|---|---|",
    ]
    for name in ("untuned", "tuned"):
        lines.append(
            f"| {name} | {e[name]['ticks']} | {e[name]['spikes_per_frame']:.0f} | {e[name]['uj_per_frame']:.2f} | "
            f"{e[name]['precision']:.3f} | {e[name]['recall']:.3f} |"
        )
    cut = 1 - e["tuned"]["spikes_per_frame"] / max(e["untuned"]["spikes_per_frame"], 1.0)
    lines += [
        "",
        f"Spike tuning (sec. 4.4.5) cuts spikes per frame by {cut:.0%}.",
        f"Spiking BP agrees with the float BP it approximates (g_psi ramp, saturation at one spike per tick) "
        f"on {ev.agreement['chip_reference_bp']:.1%} of test regions, and with eq. 4.12 exactly (saturation at 1) "
        f"on {ev.agreement['eq_4_12']:.1%}.",
        "",
        *_comparison_lines(ev),
        *_anatomy_lines(ev),
        *_shared_lines(ev),
        f"Test images per class: {ev.counts['test_images']}; unreadable images skipped: {ev.counts['skipped_images']}.",
        "",
        "Pictures: `avoid-classification.png` (Fig. 4.6-like occupancy precision-recall, local vs MRF),",
        "`avoid-bp-time.png` (Fig. 4.4-like BP over time: potentials, spikes, counts), `avoid-region-pr.png`",
        "(region-level precision-recall of local and MRF).",
        "",
        f"Command: `{meta.get('command', 'dlrobo avoid eval')}`",
    ]
    return "\n".join(lines) + "\n"


def _comparison_lines(ev) -> list[str]:
    c, b = ev.calibrated_local, ev.bootstrap
    lines = []
    if b:
        lines += [
            f"Uncertainty (paired bootstrap over the test images of each class, {b['resamples']} resamples; "
            "spatially varying, cardinality 110), 95% intervals of the class averages:",
            "",
            "| | precision | recall |",
            "|---|---|---|",
            *(
                f"| {k} | {b[k]['precision_ci95'][0]:.3f} .. {b[k]['precision_ci95'][1]:.3f} | "
                f"{b[k]['recall_ci95'][0]:.3f} .. {b[k]['recall_ci95'][1]:.3f} |"
                for k in ("local", "mrf", "mrf - local")
            ),
            "",
        ]
    m = ev.region_pr
    if m:
        loc, mrf = m["operating_points"]["local"], m["operating_points"]["mrf"]
        lines += [
            "Along the region-level precision-recall curves of the test images (thresholds swept on the test "
            "images, `avoid-region-pr.png`; a description of the curves, not an operating point): at the local "
            f"classifier's precision ({loc['precision']:.3f}) the MRF reaches recall "
            f"{m['mrf_recall_at_local_precision']:.3f} (local {loc['recall']:.3f}); at the MRF's precision "
            f"({mrf['precision']:.3f}) the local classifier reaches recall {m['local_recall_at_mrf_precision']:.3f} "
            f"(MRF {mrf['recall']:.3f}).",
            "",
        ]
    if not c:
        return lines
    return lines + [
        "Same operating-point rule for both (not a thesis row): the local classifier (spatially varying, "
        f"cardinality 110) with its probability threshold chosen by validation F2 ({c['threshold']:.2f}) gives "
        f"precision {c['precision']:.3f} / recall {c['recall']:.3f}; the full MRF's read-out threshold is chosen "
        "the same way on the chip.",
        "",
    ]


def _anatomy_lines(ev) -> list[str]:
    a = ev.error_anatomy
    if not a:
        return []
    lines = [
        "Where the errors lie (spatially varying, cardinality 110, test regions; all: counts summed, fillable",
        "recall averaged over the classes). Neighbours: the 4-way ones inside the image. On the boundary: a",
        "neighbour has the other true label. Fillable miss: all its neighbours but at most one predicted obstacle",
        "(a hole smoothing fills). Isolated false alarm: at most one neighbour predicted obstacle (a speck it",
        "removes). Fillable recall: the recall that filling every fillable miss would add.",
        "",
        "| class | method | obstacle regions | misses | on the boundary | fillable | fillable recall "
        "| false alarms | on the boundary | isolated |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in (*CLASS_ORDER, "all"):
        for kind, name in (("local", "local only"), ("mrf", "full MRF")):
            x = a[kind]["all"] if c == "all" else a[kind]["per_class"][c]
            lines.append(
                f"| {c} | {name} | {x['positives']} | {x['misses']} | {x['misses_on_boundary']} | "
                f"{x['fillable_misses']} | {x['fillable_recall']:.3f} | {x['false_alarms']} | "
                f"{x['false_alarms_on_boundary']} | {x['isolated_false_alarms']} |"
            )
    return lines + [""]


def _series(ev) -> dict[str, list[dict]]:
    """The thesis's rows (L1 support) and the weight-sharing rows, these with the cardinality-110 rows
    (every feature: nothing to share)."""
    from dlrobo_avoid.experiment import CARDINALITIES  # noqa: PLC0415

    full = [r for r in ev.rows if r["model"] != "chance"]
    return {"support": full, "shared": [r for r in full if r["cardinality"] == max(CARDINALITIES)] + ev.shared_rows}


def spreads(ev) -> dict:
    from dlrobo_avoid.experiment import cardinality_spread  # noqa: PLC0415

    return {weights: cardinality_spread(rows) for weights, rows in _series(ev).items()}


def _shared_lines(ev) -> list[str]:
    from dlrobo_avoid.experiment import CARDINALITIES  # noqa: PLC0415

    if not ev.shared_rows:
        return []
    lines = [
        "## The chip's cardinality met by weight sharing (not a thesis row)",
        "",
        "The chip lets each neuron's weights take at most k distinct non-zero values (sec. 4.3). The thesis's rows",
        "meet that with L1 (at most k features, `fit_band`); weight sharing keeps every feature and clusters the",
        "weights into k shared values, refit by logistic regression (`fit_band_shared`), run on the same chip.",
        "Average precision / recall over the classes; spread: largest minus smallest over the four cardinalities",
        "(the 110 column is the same model for both).",
        "",
        "| model | weights | " + " | ".join(map(str, CARDINALITIES)) + " | precision spread | recall spread |",
        "|---|---|---|---|---|---|---|---|",
    ]
    spread = spreads(ev)
    for weights, rows in _series(ev).items():
        for s in spread[weights]:
            kind, sv = s["model"], s["spatially_varying"]
            cells = {r["cardinality"]: f"{r['precision']:.3f} / {r['recall']:.3f}"
                     for r in rows if (r["model"], r["spatially_varying"]) == (kind, sv)}  # fmt: skip
            name = f"{'local only' if kind == 'local' else 'full MRF'}, {'spatially varying' if sv else 'one model'}"
            label = "L1 support (thesis)" if weights == "support" else "shared"
            lines.append(f"| {name} | {label} | " + " | ".join(cells.get(k, "-") for k in CARDINALITIES)
                         + f" | {s['precision_spread']:.3f} | {s['recall_spread']:.3f} |")  # fmt: skip
    return lines + [""]


def write(ev, out_dir: Path, meta: dict, json_path: Path | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    doc = {
        "rows": ev.rows,
        "thesis": [
            {
                "model": m,
                "spatially_varying": sv,
                "cardinality": k,
                "per_class": {
                    c: {"precision": v[0] / 100, "recall": v[1] / 100} for c, v in t.items() if c != "average"
                },
                "precision": t["average"][0] / 100,
                "recall": t["average"][1] / 100,
            }
            for (m, sv, k), t in TABLE_4_1.items()
        ],
        "occupancy_pr": ev.occupancy,
        "energy": ev.energy,
        "spiking_float_agreement": ev.agreement,
        "counts": ev.counts,
        "calibrated_local": ev.calibrated_local,
        "bootstrap": ev.bootstrap,
        "region_pr": ev.region_pr,
        "error_anatomy": ev.error_anatomy,
        "shared_weights": {"rows": ev.shared_rows, "cardinality_spread": spreads(ev)} if ev.shared_rows else {},
        **meta,
    }
    paths = [
        atomic_write_json(json_path or out_dir / "avoid-classification.json", doc),
        atomic_write_bytes(out_dir / "avoid-classification.md", markdown(ev, meta).encode()),
        atomic_write_bytes(out_dir / "avoid-classification.png", occupancy_png(ev.occupancy)),
    ]
    if ev.region_pr:
        paths.append(atomic_write_bytes(out_dir / "avoid-region-pr.png", region_pr_png(ev.region_pr)))
    return paths


def occupancy_png(occupancy: dict) -> bytes:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(1, len(occupancy), figsize=(4 * len(occupancy), 3.6), sharey=True)
    for ax, (cls, curves) in zip(np.atleast_1d(axes), occupancy.items(), strict=True):
        for kind, style in (("local", "--"), ("mrf", "-")):
            ax.plot(
                curves[kind]["recall"],
                curves[kind]["precision"],
                style,
                label={"local": "local only", "mrf": "full MRF (spiking BP)"}[kind],
            )
        ax.set_title(f"{cls}: 3x5 occupancy cells")
        ax.set_xlabel("recall")
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("precision")
    np.atleast_1d(axes)[0].legend(loc="lower left")
    fig.suptitle("Cell-based precision-recall (cf. thesis Fig. 4.6), spatially varying, cardinality 110")
    return figure_png(fig, dpi=110, tight=True)


def region_pr_png(region_pr: dict) -> bytes:
    """Class-averaged region precision-recall of the local classifier and the MRF, with their operating points."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    for kind, style, label in (("local", "--o", "local only (probability)"), ("mrf", "-s", "full MRF (mu value)")):
        line = ax.plot(region_pr[kind]["recall"], region_pr[kind]["precision"], style, ms=3, label=label)[0]
        op = region_pr["operating_points"][kind]
        ax.plot(op["recall"], op["precision"], "*", ms=14, color=line.get_color(), mec="k")
    ax.set_xlabel("recall (class average)")
    ax.set_ylabel("precision (class average)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    ax.set_title(
        "Region-level precision-recall, test images\n(spatially varying, cardinality 110; stars: operating points)"
    )
    return figure_png(fig, dpi=110, tight=True)


def bp_time_png(
    rgb: np.ndarray, local: np.ndarray, potentials: np.ndarray, spikes: np.ndarray, shape, ticks: list[int]
) -> bytes:
    """Fig. 4.4-like: the image and local result, then mu potentials, spikes and spike counts over time."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    counts = np.cumsum(spikes, axis=0)
    fig, axes = plt.subplots(3, len(ticks) + 1, figsize=(2.6 * (len(ticks) + 1), 6.2))
    axes[0, 0].imshow(rgb)
    axes[0, 0].set_title("input")
    axes[1, 0].imshow(local, cmap="gray")
    axes[1, 0].set_title("local only")
    axes[2, 0].axis("off")
    for j, t in enumerate(ticks, start=1):
        axes[0, j].imshow(potentials[t - 1].reshape(shape), cmap="viridis")
        axes[0, j].set_title(f"potential, tick {t}")
        axes[1, j].imshow(spikes[t - 1].reshape(shape), cmap="gray")
        axes[1, j].set_title(f"spikes, tick {t}")
        axes[2, j].imshow(counts[t - 1].reshape(shape), cmap="magma")
        axes[2, j].set_title(f"spike count to {t}")
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Belief propagation in spiking mu neurons over time (cf. thesis Fig. 4.4)")
    return figure_png(fig, dpi=110, tight=True)

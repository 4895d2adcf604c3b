"""Is BP's small gain on this data because the local features already see the neighbouring regions?

    python studies/avoid_cell_features.py [DATA] [--features both|cell|neighbourhood] [--json J]

Sec. 4.4.3 takes "the maximum and average of this absolute value over a local area"; `dlrobo_avoid.features`
reads the local area as the 3x3 and 5x5 neighbourhoods of cells, so the local classifier sees up to 40 px
around a region, part of what the MRF is there to bring (Fig. 4.2: "integrating non-local information").
This probe reads it as the cell itself: per filter the cell's mean raw and absolute response, the maximum
of the absolute response in the cell, the largest and the smallest of its four quadrants' mean absolute
response, and the deviations of the absolute and raw responses in the cell; the colour statistics without
the 5x5 grey neighbourhood (the cell's grey maximum and minimum instead). 110 features either way. Both
feature sets go through the same `avoid train` and `avoid eval` pipeline (spiking BP on the neurochip), and
the headline comparison is printed: local classifier, local classifier at a validation-chosen threshold,
full MRF (spatially varying, cardinality 110), and BP's gain with its paired-bootstrap interval. Not part of
the benchmark.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from dlrobo.compose import open_backend
from dlrobo.errors import BadInputError, DlroboError
from dlrobo.files import atomic_write_json
from dlrobo_avoid import features as F
from dlrobo_avoid.experiment import CARDINALITIES, evaluate, load_frames, train_bundle


def cell_features(rgb: np.ndarray) -> np.ndarray:
    """(rows, cols, 110) features that look at each region's own pixels only (and the filters' support)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise BadInputError(f"expected an (H, W, 3) uint8 colour image, got {rgb.shape} {rgb.dtype}")
    grid = F.RegionGrid.of(*rgb.shape[:2])
    rgb = rgb[: grid.rows * F.CELL, : grid.cols * F.CELL]
    grey, responses = F.filter_responses(rgb)
    out = []
    for r in responses:
        c = F.CELL if r.shape[0] == grid.rows * F.CELL else F.CELL // 2  # full- or half-size map
        a = np.abs(r)
        mean, absolute, sq, asq = (F._cells(m, grid) for m in (r, a, r * r, a * a))
        blocks = a[: grid.rows * c, : grid.cols * c].reshape(grid.rows, c, grid.cols, c)
        quadrants = blocks.reshape(grid.rows, 2, c // 2, grid.cols, 2, c // 2).mean(axis=(2, 5))
        out += [
            mean,
            absolute,
            blocks.max(axis=(1, 3)),
            quadrants.max(axis=(1, 3)),
            quadrants.min(axis=(1, 3)),
            np.sqrt(np.maximum(asq - absolute**2, 0.0)),
            np.sqrt(np.maximum(sq - mean**2, 0.0)),
        ]
    cells = grey.reshape(grid.rows, F.CELL, grid.cols, F.CELL)
    out += F.colour_statistics(rgb, grid) + [cells.max(axis=(1, 3)), cells.min(axis=(1, 3))]
    return np.stack(out, axis=-1).astype(np.float32)


def chip(k: int):
    backend = open_backend("neurochip", ("spiking_compute",), command="probe", option="--compute", cardinality=k)
    backend.connect()
    return backend


def headline(ev) -> dict:
    row = {(r["model"]): r for r in ev.rows if r["spatially_varying"] and r["cardinality"] == max(CARDINALITIES)}
    gain = ev.bootstrap["mrf - local"]
    return {
        "local": [row["local"]["precision"], row["local"]["recall"]],
        "local_validation_threshold": [ev.calibrated_local["precision"], ev.calibrated_local["recall"]],
        "mrf": [row["mrf"]["precision"], row["mrf"]["recall"]],
        "gain": [row["mrf"]["precision"] - row["local"]["precision"], row["mrf"]["recall"] - row["local"]["recall"]],
        "gain_ci95": {"precision": gain["precision_ci95"], "recall": gain["recall_ci95"]},
        "fillable_recall": ev.error_anatomy["local"]["all"]["fillable_recall"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default="out/avoid-data")
    ap.add_argument("--features", choices=("both", "cell", "neighbourhood"), default="both")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    sets = {"neighbourhood": ("neighbourhood (shipped)", F.region_features), "cell": ("cell only", cell_features)}
    try:
        results = {}
        for name, features in [v for k, v in sets.items() if args.features in (k, "both")]:
            frames = load_frames(Path(args.data), features=features)
            results[name] = headline(evaluate(frames, train_bundle(frames, chip(max(CARDINALITIES))), chip))
    except DlroboError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("| features | local P / R | local, val. threshold | MRF P / R | MRF - local (95%) | fillable recall |")
    print("|---|---|---|---|---|---|")
    for name, h in results.items():
        ci = h["gain_ci95"]
        print(
            f"| {name} | {h['local'][0]:.3f} / {h['local'][1]:.3f} | {h['local_validation_threshold'][0]:.3f} / "
            f"{h['local_validation_threshold'][1]:.3f} | {h['mrf'][0]:.3f} / {h['mrf'][1]:.3f} | "
            f"{h['gain'][0]:+.3f} ({ci['precision'][0]:+.3f} .. {ci['precision'][1]:+.3f}) / {h['gain'][1]:+.3f} "
            f"({ci['recall'][0]:+.3f} .. {ci['recall'][1]:+.3f}) | {h['fillable_recall']:.3f} |"
        )
    if args.json:
        atomic_write_json(
            args.json, {"data": str(args.data), "rows": [{"features": k, **v} for k, v in results.items()]}
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

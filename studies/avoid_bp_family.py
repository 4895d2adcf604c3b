"""Does some belief-propagation setting lift the local classifier's precision-recall curve, or do they all
only move the operating point along it?

    python studies/avoid_bp_family.py [DATA] [--models M] [--json J] [--flip P]

For each class's spatially varying, cardinality-110 model (as in the headline rows of Table 4.1), the
float BP of eq. 4.12 in rate units is run to its fixed point from mu = 0 (as `dlrobo_avoid.bp.float_bp`):

    mu_i <- clip(w_ii psi_i + sum_j w_ij mu_j - lambda, 0, 1)

over a family of settings: the smoothing eps; 4-way neighbours with the decay of sec. 4.4.5 (lambda 5-10%
of the threshold) or with the decay eq. 4.12 implies (w_ii = 1 and lambda = sum_j w_ij: a neighbour can
only lower a region's log-probability); vertical-only and anisotropic neighbours; 8-way neighbours. For
each setting and split (validation, test), class-averaged region precision-recall curves are swept over
read-out thresholds and compared with the local classifier's at its own operating point (probability
1/2): `lift` is the recall gain at the local classifier's precision, `at -0.03` the gain at a precision
0.03 lower (the issue's trade). Both pick the threshold on the split itself, so they describe the curves.
`chosen` applies the threshold that gives the highest validation recall at that precision cost to the
test images: an operating point. Not part of the benchmark; the chip's BP is the one `avoid eval` reports.

`--flip P` is a check of the method rather than of the data: it mirrors the local logit (z -> -z) of a
random fraction P of every image's regions (seeded per image), so that the local classification has the
scattered holes and specks of the thesis's Fig. 4.2, and reports the same figures against that degraded
local classifier. An MRF should lift the curve there.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from _probe import finish, log
from scipy.special import expit

from dlrobo_avoid.bp import psi_rates
from dlrobo_avoid.dataset import CLASSES
from dlrobo_avoid.experiment import Bundle, load_frames, recall_at_precision, region_pr, validation_split

SHIPPED = Path(__file__).resolve().parents[1] / "plugins" / "avoid" / "models" / "avoid.safetensors"
COST = 0.03
# name -> (eps, self weight, vertical, horizontal, diagonal neighbour weight, decay)
FAMILY = {
    "sec. 4.4.5, w 0.10, decay 0.10 (shipped tuned)": (0.1, 0.95, 0.1, 0.1, 0.0, 0.1),
    "sec. 4.4.5, w 0.15, decay 0.075 (shipped untuned)": (0.1, 0.95, 0.15, 0.15, 0.0, 0.075),
    "sec. 4.4.5, w 0.20, decay 0.10, eps 0.05": (0.05, 0.95, 0.2, 0.2, 0.0, 0.1),
    "sec. 4.4.5, w 0.05, decay 0.05": (0.1, 0.95, 0.05, 0.05, 0.0, 0.05),
    "eq. 4.12 decay, w 0.10, eps 0.01": (0.01, 1.0, 0.1, 0.1, 0.0, 0.4),
    "eq. 4.12 decay, w 0.15, eps 0.01": (0.01, 1.0, 0.15, 0.15, 0.0, 0.6),
    "eq. 4.12 decay, w 0.20, eps 0.05": (0.05, 1.0, 0.2, 0.2, 0.0, 0.8),
    "vertical only, w 0.25, decay 0.10": (0.1, 0.95, 0.25, 0.0, 0.0, 0.1),
    "anisotropic, w 0.20 / 0.05, decay 0.15": (0.1, 0.95, 0.2, 0.05, 0.0, 0.15),
    "8-way, w 0.10, decay 0.10, eps 0.2": (0.2, 0.95, 0.1, 0.1, 0.1, 0.1),
    "8-way, w 0.05, decay 0.05, eps 0.05": (0.05, 0.95, 0.05, 0.05, 0.05, 0.05),
}


def neighbours(mu: np.ndarray, vertical: float, horizontal: float, diagonal: float) -> np.ndarray:
    """Weighted sum over each region's neighbours on the grid (regions off the grid contribute nothing)."""
    out = np.zeros_like(mu)
    out[1:] += vertical * mu[:-1]
    out[:-1] += vertical * mu[1:]
    out[:, 1:] += horizontal * mu[:, :-1]
    out[:, :-1] += horizontal * mu[:, 1:]
    if diagonal:
        out[1:, 1:] += diagonal * mu[:-1, :-1]
        out[:-1, :-1] += diagonal * mu[1:, 1:]
        out[1:, :-1] += diagonal * mu[:-1, 1:]
        out[:-1, 1:] += diagonal * mu[1:, :-1]
    return out


def bp(logits: np.ndarray, setting: tuple, sweeps: int = 500) -> np.ndarray:
    eps, self_weight, vertical, horizontal, diagonal, decay = setting
    psi = psi_rates(logits, eps)
    mu = np.zeros_like(psi)
    for _ in range(sweeps):
        new = np.clip(self_weight * psi + neighbours(mu, vertical, horizontal, diagonal) - decay, 0.0, 1.0)
        if np.max(np.abs(new - mu)) < 1e-6:
            break
        mu = new
    return mu


def _gain(recall: float, base: float) -> float | None:
    """Recall gain over the local classifier; None where no threshold reaches the precision."""
    return None if not np.isfinite(recall) else float(recall - base)


def flip(logits: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Mirror the logits of a random `fraction` of the regions: isolated errors, as holes and specks."""
    picked = np.random.default_rng([seed, 4]).uniform(size=logits.shape) < fraction
    return np.where(picked, -logits, logits)


def study(data: Path, models: Path, log=print, flipped: float = 0.0) -> dict:
    frames = load_frames(data)
    bundle = Bundle.load(models)
    scaled = bundle.scaler(frames.features)
    _, val = validation_split(frames)
    splits = {"validation": val, "test": {c: frames.where(c, "test") for c in CLASSES}}
    logits = {c: {i: flip(bundle.model(c, 3, 110).logits(scaled[i]), flipped, i) for s in splits.values() for i in s[c]}
              for c in CLASSES}  # fmt: skip

    def curve(split: str, score) -> dict:
        images = splits[split]
        truth = {c: np.concatenate([frames.labels[i].ravel() for i in images[c]]) for c in CLASSES if images[c]}
        scores = {c: np.concatenate([score(logits[c][i]).ravel() for i in images[c]]) for c in truth}
        return region_pr(scores, truth)

    local = {split: curve(split, expit) for split in splits}
    half = local["test"]["thresholds"].index(0.5)
    point = {s: (local[s]["precision"][half], local[s]["recall"][half]) for s in splits}
    rows = []
    for name, setting in {"none: the local classifier's own curve": None, **FAMILY}.items():
        row: dict = {"name": name}
        if setting is None:
            curves = local
        else:
            row["setting"] = dict(zip(("eps", "w_ii", "w_up_down", "w_left_right", "w_diagonal", "decay"), setting,
                                      strict=True))  # fmt: skip
            curves = {split: curve(split, lambda z, s=setting: bp(z, s)) for split in splits}
        for split, (p0, r0) in point.items():
            row[split] = {
                "lift": _gain(recall_at_precision(curves[split], p0), r0),
                "at_cost": _gain(recall_at_precision(curves[split], p0 - COST), r0),
            }
        ok = [k for k, p in enumerate(curves["validation"]["precision"]) if p >= point["validation"][0] - COST]
        if ok:
            k = max(ok, key=lambda j: curves["validation"]["recall"][j])
            row["chosen"] = {
                "threshold": curves["test"]["thresholds"][k],
                "precision": curves["test"]["precision"][k] - point["test"][0],
                "recall": curves["test"]["recall"][k] - point["test"][1],
            }
        rows.append(row)
        log(name)
    return {"local": {s: {"precision": p, "recall": r} for s, (p, r) in point.items()}, "rows": rows,
            "data": str(data), "models": str(models), "flip": flipped}  # fmt: skip


def markdown(result: dict) -> str:
    def f(x):
        return "n/a" if x is None else f"{x:+.3f}"

    val, test = result["local"]["validation"], result["local"]["test"]
    lines = [
        f"Local classifier at 1/2: validation P {val['precision']:.3f} R {val['recall']:.3f}; "
        f"test P {test['precision']:.3f} R {test['recall']:.3f}.",
        "",
        "| BP setting | val lift | val at -0.03 | test lift | test at -0.03 | chosen on val: test dP | dR |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        chosen = r.get("chosen", {})
        lines.append(
            f"| {r['name']} | {f(r['validation']['lift'])} | {f(r['validation']['at_cost'])} | {f(r['test']['lift'])} "
            f"| {f(r['test']['at_cost'])} | {f(chosen.get('precision'))} | {f(chosen.get('recall'))} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default="out/avoid-data", type=Path)
    parser.add_argument("--models", type=Path, default=SHIPPED)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--flip", type=float, default=0.0, help="fraction of regions whose local logit is mirrored")
    args = parser.parse_args(argv)
    if not 0.0 <= args.flip < 0.5:
        parser.error("--flip must be in [0, 0.5)")
    return finish(lambda: study(args.data, args.models, log=log, flipped=args.flip), markdown, args.json)


if __name__ == "__main__":
    sys.exit(main())

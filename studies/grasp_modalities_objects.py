"""Table 2.2 (recognition by input modality) on two object sets of the same size, and the recognition ceiling.

For each dataset given: the image-wise 5-fold cross-validation of `grasp eval`, restricted to the
modality rows (the same folds, validation tenth, capped training cases, networks and settings as
`dlrobo_grasp.evaluate._recognition`), so the primitive library and the household set can be compared on
sets of equal size without the full five-hour evaluation. Then the recognition ceiling: labelled
rectangles replayed by the very trial that labelled them after a jitter of up to 2 px and 3 degrees, the
share that keeps its label (a recogniser cannot beat labels that flip under a shift a person's labelling
would not notice).

    python studies/grasp_modalities_objects.py OUT.json DATA [DATA ...] [--iterations 100] [--replays 150]
        [--folds-run 5]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from dlrobo.files import atomic_write_json
from dlrobo_grasp import cornell
from dlrobo_grasp.dataset import TrialJudge, object_set_of
from dlrobo_grasp.evaluate import LARGE, MODALITY_CHANNELS, Variant, _restrict, _splits, _subset, fit_network
from dlrobo_grasp.rectangles import GraspRectangle
from dlrobo_grasp.training import load_cases


def modalities(data: Path, iterations: int, folds: int = 5, seed: int = 0, run: int = 5) -> dict[str, list[float]]:
    """Each modality row's test accuracy on the first `run` of the `folds` image-wise folds."""
    index = cornell.scan(data)
    cases = load_cases(index)
    fold_of = _splits(index, folds, seed)["image"]
    out: dict[str, list[float]] = {}
    for fold in range(min(run, folds)):
        test_images = [i for i, f in enumerate(fold_of) if f == fold]
        train_images = [i for i, f in enumerate(fold_of) if f != fold]
        rng = np.random.default_rng([seed, fold])
        val_images = set(rng.choice(train_images, max(1, len(train_images) // 10), replace=False).tolist())
        train = _subset(cases, set(train_images) - val_images).capped(seed=seed)
        val, test = _subset(cases, val_images).capped(seed=seed), _subset(cases, set(test_images))
        rows = {**MODALITY_CHANNELS, "RGB + Depth + Surf. Normals": (0, 1, 2)}
        for name, channels in rows.items():
            scorer = fit_network(train, val, LARGE, Variant(modalities=channels), iterations, seed)
            seen = _restrict(test, scorer.variant)
            out.setdefault(name, []).append(float(((scorer.score(seen.values, seen.masks, seen.psi) > 0)
                                                   == test.labels).mean()))  # fmt: skip
        print(f"{data} fold {fold + 1}: " + ", ".join(f"{k} {v[-1]:.3f}" for k, v in out.items()), flush=True)
    return out


def ceiling(data: Path, replays: int, seed: int = 0) -> dict:
    """The share of `replays` labelled rectangles (half positive, half negative, drawn at random) whose
    executed outcome keeps its label after a uniform jitter of up to 2 px in the centre and 3 degrees."""
    judge = TrialJudge.for_data(data)
    if judge is None:
        return {"note": "not a dataset this project generated: no trial to replay"}
    index = cornell.scan(data)
    rng = np.random.default_rng(seed)
    labelled = [(image.number, rect, label) for image in index.images
                for path, label in ((image.cpos, True), (image.cneg, False))
                for rect in cornell.read_rectangles(path).rectangles]  # fmt: skip
    picks = rng.choice(len(labelled), min(replays, len(labelled)), replace=False)
    kept, exact = [], []
    for k in sorted(picks, key=lambda k: labelled[k][0]):  # image by image: one scene set-up each
        number, rect, label = labelled[k]
        exact.append(judge.executes(number, rect) == label)
        (cx, cy), shift = rect.center, rng.uniform(-2, 2, 2)
        turned = rect.angle + np.deg2rad(rng.uniform(-3, 3))
        moved = GraspRectangle.from_center(cx + shift[0], cy + shift[1], turned, rect.opening, rect.jaw)
        kept.append(judge.executes(number, moved) == label)
    return {"replays": len(kept), "unjittered_agreement": float(np.mean(exact)), "ceiling": float(np.mean(kept))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("data", type=Path, nargs="+")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--replays", type=int, default=150)
    parser.add_argument("--folds-run", type=int, default=5, help="how many of the 5 image-wise folds to run")
    args = parser.parse_args()
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for data in args.data:
        if str(data) in results:
            continue  # resumable: a dataset already measured is kept
        start = time.monotonic()
        accuracy = modalities(data, args.iterations, run=args.folds_run)
        results[str(data)] = {
            "object_set": object_set_of(data),
            "images": len(cornell.scan(data).images),
            "folds_run": f"{args.folds_run} of 5 image-wise",
            "modalities": {k: {"mean": float(np.mean(v)), "folds": v} for k, v in accuracy.items()},
            "ceiling": ceiling(data, args.replays),
            "seconds": round(time.monotonic() - start, 1),
        }
        atomic_write_json(args.out, results)
        print(json.dumps(results[str(data)], indent=1), flush=True)


if __name__ == "__main__":
    main()

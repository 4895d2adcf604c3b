"""How does the grasp network compare with the thesis's cascade on held-out images of a fresh set?

    python studies/grasp_grconvnet_heldout.py DATA [--train-fraction 0.75] [--iterations 3000]
                                               [--model M] [--out M] [--json J]

A quick look before the cross-validated row of `grasp eval`: the network is trained on the first
fraction of DATA's images (or read from `--model`), and both it and the shipped cascade (trained on
another set, seed 0) detect on the remaining images with the same object masks and search space; each
detection is scored by the rectangle and point metrics and executed by the trial that labelled the set.
Differences are paired over the images, with a 95% bootstrap interval. `--out` keeps the trained
network (it is what plugins/grasp/models/grconvnet ships). Not part of the benchmark.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from _probe import finish, log

from dlrobo_grasp import cornell
from dlrobo_grasp.dataset import TrialJudge
from dlrobo_grasp.detectors import GraspQuery, GRConvNetDetector, load_detector
from dlrobo_grasp.evaluate import POINT_PX, search_object
from dlrobo_grasp.grconvnet import GRConfig, GRModel, labelled_frames, train
from dlrobo_grasp.rectangles import point_metric, rectangle_metric
from dlrobo_grasp.report import paired_difference
from dlrobo_grasp.training import FOCAL_PX, labelled_images


def study(args) -> dict:
    index = cornell.scan(args.data)
    cut = int(round(len(index.images) * args.train_fraction))
    train_images, test_images = list(range(cut)), list(range(cut, len(index.images)))
    if args.model:
        network = GRConvNetDetector(GRModel.load(args.model), args.model)
    else:
        frames, skipped = labelled_frames(index, train_images)
        log(f"training on {len(frames)} frames ({skipped} skipped)")
        model = train(frames, GRConfig(seed=args.seed), args.iterations, work=args.work, log=log)
        if args.out:
            model.save(args.out, {"data": [str(args.data)], "images": f"the first {cut} of {len(index.images)}",
                                  "detector": "grconvnet", "command": " ".join(sys.argv)})  # fmt: skip
        network = GRConvNetDetector(model, Path("."))
    detectors = {"GR-ConvNet": network, "cascade (shipped)": load_detector("lenz2016")}
    judge = TrialJudge.for_data(args.data)
    per_image: dict[str, dict[str, list[float]]] = {n: {"rect": [], "point": [], "trial": []} for n in detectors}
    for n, (image, rgb, depth, truths) in enumerate(labelled_images(index, test_images)):
        if rgb is None:
            continue
        mask, rows = search_object(image, rgb, depth)
        for name, detector in detectors.items():
            found = None if rows is None else detector.detect(GraspQuery(rgb, depth, FOCAL_PX, rows, mask))
            r = None if found is None else found.rectangle
            per_image[name]["rect"].append(float(r is not None and rectangle_metric(r, truths)))
            per_image[name]["point"].append(float(r is not None and point_metric(r, truths, POINT_PX)))
            if judge is not None:
                per_image[name]["trial"].append(float(r is not None and judge.executes(image.number, r)))
        log(f"{n + 1}/{len(test_images)} test images")
    rng = np.random.default_rng(0)
    means = {name: {m: float(np.mean(v)) for m, v in metrics.items() if v} for name, metrics in per_image.items()}
    a, b = per_image["GR-ConvNet"], per_image["cascade (shipped)"]
    difference = {m: paired_difference(np.array(a[m]), np.array(b[m]), rng) for m in a if a[m]}
    return {"data": str(args.data), "train_images": cut, "test_images": len(per_image["GR-ConvNet"]["rect"]),
            "iterations": args.iterations, "means": means, "network_minus_cascade": difference}  # fmt: skip


def markdown(result: dict) -> str:
    metrics = list(result["means"]["GR-ConvNet"])
    lines = [f"Held-out {result['test_images']} images of {result['data']} (network trained on the first "
             f"{result['train_images']})", "", "| detector | " + " | ".join(metrics) + " |",
             "|---" * (len(metrics) + 1) + "|"]  # fmt: skip
    for name, values in result["means"].items():
        lines.append(f"| {name} | " + " | ".join(f"{values[m]:.3f}" for m in metrics) + " |")
    cells = []
    for m in metrics:
        d = result["network_minus_cascade"][m]
        cells.append(f"{d['difference']:+.3f} ({d['ci95'][0]:+.3f} .. {d['ci95'][1]:+.3f})")
    lines.append("| network - cascade | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--train-fraction", type=float, default=0.75)
    parser.add_argument("--iterations", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", type=Path)
    parser.add_argument("--out", type=Path, help="keep the trained network here")
    parser.add_argument("--work", type=Path, help="checkpoints (a rerun resumes)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    return finish(lambda: study(args), markdown, args.json)


if __name__ == "__main__":
    sys.exit(main())

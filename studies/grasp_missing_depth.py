"""Does mask-based scaling, or the structured regulariser, pay off once depth is missing as often as in
real Kinect frames?

    python studies/grasp_missing_depth.py [DATA] [--images N] [--missing F [F ...]] [--iterations I]
                                           [--detect K] [--shadow] [--json J]

On this project's renders the four regulariser variants of Table 2.3 recognise grasps equally well (0.81-0.82,
`dlrobo grasp eval`), whereas in the thesis, on Cornell, dropping mask-based scaling or learning separate
first-layer features per modality costs far more. One difference between the two data sets is how much
depth is missing: the renders lose depth on glossy and dark surfaces and at edges only. This probe removes
a further fraction F of every depth image in Kinect-like blobs (white noise blurred with a Gaussian of
`--blob` px, the pixels above its (1 - F) quantile set to NaN, seeded per image) and, with `--shadow`, the
depth in the projector's shadow (`projector_shadow`: the renders' Kinect model lacks it), computes the rectangles'
features from the holed frames, and trains the four large (200-unit) variants on the same images as the
eval does (`fit_network`: pre-training, fine-tuning, the validation choice of decay and iterations).
Images are split 70/10/20 into training, validation and test by a seeded permutation; the training
rectangles are capped per image and label as in the eval, the test rectangles are all of the test images'.
It reports the test recognition accuracy of each variant and the share of the grasp band's depth that is
visible, and, on the first K test images (`--detect`), each Table 2.3 row's rectangle metric with the
eval's own scoring (`_score_image`: the full search space on the holed frame, the PR2's gripper, the
small network and the SVM trained alongside). The thesis's ablations differ little in recognition (Table
2.1) and a lot in detection (Table 2.3), so detection is where missing depth would show. Not part of the
benchmark.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from _probe import finish, log

from dlrobo_grasp import cornell, training
from dlrobo_grasp.evaluate import HandSVM, Variant, _score_image, fit_network, search_image
from dlrobo_grasp.report import ORDERINGS, paired_difference
from dlrobo_grasp.training import FOCAL_PX, LARGE, SMALL

VARIANTS = {
    "SAE, struct. reg.": Variant(),
    "SAE, L1 reg.": Variant("l1"),
    "SAE, separate layer-1 feat.": Variant("separate"),
    "SAE, no mask-based scaling": Variant(mask_scaling=False),
}
# the thesis's order of the variants, better first (Tables 2.1 and 2.3)
RECOGNITION_ORDER = (
    ("SAE, separate layer-1 feat.", "SAE, no mask-based scaling"),
    ("SAE, L1 reg.", "SAE, separate layer-1 feat."),
    ("SAE, struct. reg.", "SAE, L1 reg."),
)


def holes(shape: tuple[int, int], fraction: float, blob_px: float, seed: int) -> np.ndarray:
    """A boolean mask of about `fraction` of the pixels in smooth blobs (True = depth removed)."""
    import cv2  # noqa: PLC0415

    if fraction <= 0:
        return np.zeros(shape, bool)
    noise = np.random.default_rng([seed, 5]).standard_normal(shape).astype(np.float32)
    field = cv2.GaussianBlur(noise, (0, 0), blob_px)
    return field > np.quantile(field, 1.0 - fraction)


def projector_shadow(depth_m: np.ndarray, focal_px: float = FOCAL_PX, baseline_m: float = 0.075) -> np.ndarray:
    """Pixels a structured-light camera sees but its projector does not light (True = no depth).

    The projector sits `baseline_m` to the camera's right (a Kinect's 7.5 cm), so a point at depth z lands
    in the projector's image at column q = u - f b / z. Along a row, a surface the projector lights has q
    increasing with u; where a nearer surface to the right maps to a smaller q, it hides the projector's
    ray, and the pixel lies in the object's shadow: the band of missing depth a Kinect leaves beside every
    object, on the side away from the projector (about f b (1/z_top - 1/z_table) px wide: 10 px for a
    10 cm tall object at 0.6 m). Pixels already without depth neither cast nor receive a shadow."""
    valid = np.isfinite(depth_m) & (depth_m > 0)
    q = np.arange(depth_m.shape[1])[None, :] - focal_px * baseline_m / np.where(valid, depth_m, np.inf)
    q = np.where(valid, q, np.inf)
    nearest_right = np.minimum.accumulate(q[:, ::-1], axis=1)[:, ::-1]  # min of q over columns >= u
    nearest_right = np.concatenate([nearest_right[:, 1:], np.full((len(q), 1), np.inf)], axis=1)  # > u only
    return valid & (nearest_right < q - 0.5)


def read_holed(image: cornell.CornellImage, fraction: float, blob_px: float, shadow: bool = False):
    """The image's colour and its depth with a further `fraction` removed in blobs, and with `shadow` the
    projector's shadow too (None if unreadable)."""
    got = training.read_image(image)
    if got is None:
        return None
    rgb, depth = got
    depth = depth.copy()
    removed = holes(depth.shape, fraction, blob_px, image.number)
    if shadow:
        removed |= projector_shadow(depth)
    depth[removed] = np.nan
    return rgb, depth


def load_holed(index: cornell.CornellIndex, images: list[int], fraction: float, blob_px: float,
               shadow: bool = False) -> training.Cases:  # fmt: skip
    return training.load_cases(index, images, read=lambda im: read_holed(im, fraction, blob_px, shadow))


def detect(index, images: list[int], fraction: float, blob_px: float, svm, large, small, seed: int,
           shadow: bool = False) -> dict:  # fmt: skip
    """Each Table 2.3 row's rectangle metric on each of `images` (1 or 0; chance: the share of its random
    candidates), searched and scored on the holed frames."""
    rng, hits = np.random.default_rng([seed, 6]), {}
    for k in images:
        image = index.images[k]
        read = read_holed(image, fraction, blob_px, shadow)
        truths = cornell.read_rectangles(image.cpos).rectangles
        if read is None or not truths:
            continue
        rgb, depth = read
        rows = search_image(image, rgb, depth)
        for name, (_, rect) in _score_image(rows, rgb, depth, truths, svm, large, small, rng)[0].items():
            hits.setdefault(name, []).append(rect)
    return hits


def visible_depth(cases: training.Cases) -> float:
    """Visible depth inside the rectangles' bands (the colour mask marks the band)."""
    return float(cases.masks[:, 0].sum() / max(cases.masks[:, 1].sum(), 1))


def study(data: Path, images: int, fractions: list[float], iterations: int, blob_px: float, seed: int,
          detected: int = 0, shadow: bool = False, log=print) -> dict:  # fmt: skip
    index = cornell.scan(data)
    order = np.random.default_rng(seed).permutation(len(index.images))[:images].tolist()
    n_train, n_val = int(0.7 * len(order)), int(0.1 * len(order))
    parts = {"train": order[:n_train], "val": order[n_train : n_train + n_val], "test": order[n_train + n_val :]}
    rows = []
    for fraction in fractions:
        start = time.perf_counter()
        cases = {k: load_holed(index, v, fraction, blob_px, shadow) for k, v in parts.items()}
        train, val, test = cases["train"].capped(seed=seed), cases["val"], cases["test"]
        row = {"missing": fraction, "visible_depth": visible_depth(test), "test_rectangles": int(len(test.labels)),
               "train_rectangles": int(len(train.labels)), "accuracy": {}}  # fmt: skip
        large = {name: fit_network(train, val, LARGE, v, iterations, seed) for name, v in VARIANTS.items()}
        owners, per_image = np.unique(test.image_of_case), {}
        for name, scorer in large.items():
            right = (scorer.score(test.values, test.masks, test.psi) > 0) == test.labels
            row["accuracy"][name] = float(right.mean())
            per_image[name] = np.array([right[test.image_of_case == k].mean() for k in owners])
            log(f"missing {fraction:.2f}: {name} {row['accuracy'][name]:.3f}")
        rng = np.random.default_rng(seed)
        row["recognition_differences"] = [  # per-image accuracies, paired over the test images
            {"better": a, "worse": b, **paired_difference(per_image[a], per_image[b], rng)}
            for a, b in RECOGNITION_ORDER
        ]
        if detected:
            small = fit_network(train, val, SMALL, Variant(), iterations, seed)
            svm = HandSVM().fit(train, val)
            hits = detect(index, parts["test"][:detected], fraction, blob_px, svm, large, small, seed, shadow)
            row["detect_images"] = len(next(iter(hits.values())))
            row["rect"] = {name: float(np.mean(v)) for name, v in hits.items()}
            row["rect_differences"] = [
                {"better": a, "worse": b, **paired_difference(hits[a], hits[b], rng)} for a, b in ORDERINGS
            ]
            log(f"missing {fraction:.2f}: rect " + ", ".join(f"{n} {v:.3f}" for n, v in row["rect"].items()))
        row["seconds"] = round(time.perf_counter() - start, 1)
        rows.append(row)
    return {"data": str(data), "images": len(order), "iterations": iterations, "blob_px": blob_px, "seed": seed,
            "projector_shadow": shadow, "rows": rows}  # fmt: skip


def markdown(result: dict) -> str:
    names = list(VARIANTS)
    lines = [
        f"{result['images']} images, {result['iterations']} iterations, blobs of {result['blob_px']} px"
        f"{', with the projector shadow' if result.get('projector_shadow') else ''}; test recognition accuracy.",
        "",
        "| depth removed | band depth visible | test rectangles | " + " | ".join(names) + " |",
        "|---" * (3 + len(names)) + "|",
    ]
    for r in result["rows"]:
        accs = " | ".join(f"{r['accuracy'][n]:.3f}" for n in names)
        lines.append(f"| {r['missing']:.2f} | {r['visible_depth']:.3f} | {r['test_rectangles']} | {accs} |")
    detected = [r for r in result["rows"] if "rect" in r]
    if detected:
        rows = list(detected[0]["rect"])
        heads = " | ".join(f"{r['missing']:.2f} removed ({r['detect_images']} images)" for r in detected)
        lines += ["", "Rectangle metric on the first test images (Table 2.3's rows):", "",
                  f"| row | {heads} |", "|---" * (1 + len(detected)) + "|"]  # fmt: skip
        lines += [f"| {n} | " + " | ".join(f"{r['rect'][n]:.3f}" for r in detected) + " |" for n in rows]
    heads = " | ".join(f"{r['missing']:.2f} removed" for r in result["rows"])
    lines += [
        "",
        "The thesis's orderings, better minus worse, with a 95% paired bootstrap interval over the test images:",
        "",
        f"| measure | better | worse | {heads} |",
        "|---" * (3 + len(result["rows"])) + "|",
    ]
    for key, measure in (("recognition_differences", "recognition"), ("rect_differences", "rect")):
        if key not in result["rows"][-1]:
            continue
        for k, d in enumerate(result["rows"][-1][key]):
            cells = []
            for r in result["rows"]:
                e = r[key][k]
                cells.append(f"{e['difference']:+.3f} ({e['ci95'][0]:+.3f} .. {e['ci95'][1]:+.3f})")
            lines.append(f"| {measure} | {d['better']} | {d['worse']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default="out/grasp-v4", type=Path)
    parser.add_argument("--images", type=int, default=300)
    parser.add_argument("--missing", type=float, nargs="+", default=[0.0, 0.3])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--blob", type=float, default=6.0, help="blob size: the Gaussian's sigma in px")
    parser.add_argument("--detect", type=int, default=0, help="test images to run detection on (0: none)")
    parser.add_argument("--shadow", action="store_true", help="also remove the depth in the projector's shadow")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if any(not 0.0 <= f < 1.0 for f in args.missing) or args.images < 10 or args.iterations < 1 or args.blob <= 0:
        parser.error("--missing must be in [0, 1), --images at least 10, --iterations and --blob positive")
    return finish(lambda: study(args.data, args.images, args.missing, args.iterations, args.blob, args.seed,
                                args.detect, args.shadow, log=log), markdown, args.json)  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

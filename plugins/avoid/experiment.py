"""Training, tuning and evaluation of the obstacle classifiers (Table 4.1, Fig. 4.4, Fig. 4.6).

Protocol. Images carry the dataset's 80/20 train/test split. Every fourth training image of each class
is held out for validation; the feature scaler and the 32 models (4 classes x {one band, three bands}
x cardinalities 110, 8, 5, 3) are fit on the rest, and 24 more that meet cardinalities 8, 5, 3 by weight
sharing (dlrobo_avoid.model.fit_band_shared; reported beside the thesis's rows, not among them). BP's
smoothing eps is chosen on the validation images (mean F2 over classes, which weighs recall over
precision as the thesis asks of obstacle avoidance; float BP as the chip computes it; spatially varying
cardinality-110 models). The label threshold is then
calibrated on the chip's own read-out (the validation F2 of spiking BP): reset-to-zero neurons fed by
psi spikes of almost a threshold each lose part of every surplus, so mid-range mu rates on the chip run
below the float BP's and a threshold chosen on the float BP would cost recall. The spike tuning of sec.
4.4.5 searches the neighbour weight, decay and run length (each with its own calibrated threshold) for
the fewest spikes per frame whose validation F2 on the chip stays within 0.005 of the untuned setting's.
Table rows are computed on the test images only, region by region (8x8 pixel cells, labelled obstacle
when at least half their pixels are); the "Full MRF" rows run the spiking network on the neurochip
backend.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from itertools import product
from pathlib import Path

import numpy as np
from scipy.special import expit

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo_avoid.bp import BPSettings, chip_reference_bp, float_bp, local_labels, psi_rates_ramp, spiking_bp
from dlrobo_avoid.dataset import CLASSES, Sample, load, read_sample
from dlrobo_avoid.features import N_FEATURES, feature_names, region_features, region_labels
from dlrobo_avoid.model import FeatureScaler, ObstacleModel, fit_model

CARDINALITIES = (110, 8, 5, 3)
SHARED_CARDINALITIES = (8, 5, 3)  # 110 is every feature: nothing to share
BAND_CHOICES = (1, 3)
EPSILONS = (0.05, 0.1, 0.2)
THRESHOLDS = tuple(np.round(np.arange(0.1, 0.951, 0.05), 2))
TUNING_GRID = {
    "neighbour_weight": (0.1, 0.15, 0.2),
    "decay": (0.05, 0.075, 0.1),
    "ticks": (90, 120, 180, 240),
}
Progress = Callable[[str, float], None]


@dataclass
class Frames:
    samples: list[Sample]
    features: np.ndarray  # (n, rows, cols, F) raw features
    labels: np.ndarray  # (n, rows, cols) bool region labels
    pixels: list[np.ndarray]  # (H, W) bool pixel labels
    images: list[np.ndarray]
    skipped: int = 0

    def where(self, cls: str, split: str) -> list[int]:
        return [i for i, s in enumerate(self.samples) if s.obstacle_class == cls and s.split == split]


def load_frames(
    root: Path, progress: Progress | None = None, features: Callable[[np.ndarray], np.ndarray] = region_features
) -> Frames:
    """Every readable image of a dataset with its region features (`features`, sec. 4.4.3's by default)."""
    samples = load(root)
    kept, feats, labs, pixels, images, skipped = [], [], [], [], [], 0
    for k, sample in enumerate(samples):
        read = read_sample(sample)
        if read is None:
            skipped += 1  # a missing or corrupt image: counted, not fatal
            continue
        rgb, obstacle = read
        kept.append(sample)
        feats.append(features(rgb))
        labs.append(region_labels(obstacle))
        pixels.append(obstacle)
        images.append(rgb)
        if progress:
            progress("features", (k + 1) / len(samples))
    if not kept:
        raise BadInputError(f"no readable images in {root}")
    return Frames(kept, np.stack(feats), np.stack(labs), pixels, images, skipped)


def validation_split(frames: Frames) -> tuple[dict[str, list[int]], dict[str, list[int]]]:
    fit, val = {}, {}
    for c in CLASSES:
        train = frames.where(c, "train")
        val[c] = train[3::4] if len(train) >= 4 else []
        fit[c] = [i for i in train if i not in set(val[c])]
    return fit, val


# -- the model bundle ---------------------------------------------------------------------------------------
@dataclass
class Bundle:
    scaler: FeatureScaler
    models: dict[tuple[str, int, int], ObstacleModel]
    untuned: BPSettings
    tuned: BPSettings
    card: dict = field(default_factory=dict)
    shared: dict[tuple[str, int, int], ObstacleModel] = field(default_factory=dict)  # weight-sharing models

    def model(self, cls: str, bands: int, cardinality: int) -> ObstacleModel:
        return self.models[(cls, bands, cardinality)]

    def save(self, path: Path, card: dict) -> Path:
        from safetensors.numpy import save  # noqa: PLC0415

        tensors = {"scaler.low": self.scaler.low, "scaler.high": self.scaler.high}
        for tag, group in (("", self.models), (".shared", self.shared)):
            for (cls, bands, k), m in group.items():
                tensors[f"{cls}.b{bands}.k{k}{tag}.weights"] = m.weights.astype(np.float32)
                tensors[f"{cls}.b{bands}.k{k}{tag}.bias"] = m.bias.astype(np.float32)
                tensors[f"{cls}.b{bands}.k{k}{tag}.beta"] = m.beta.astype(np.float32)
        path = Path(path)
        atomic_write_bytes(path.with_suffix(".safetensors"), save(tensors))
        full = {
            **card,
            "format": "dlrobo-avoid-models",
            "version": 1,
            "features": feature_names(),
            "models": [list(k) for k in self.models],
            "shared_models": [list(k) for k in self.shared],
            "bp_untuned": asdict(self.untuned),
            "bp_tuned": asdict(self.tuned),
        }
        atomic_write_json(path.with_suffix(".json"), full)
        return path.with_suffix(".safetensors")

    @classmethod
    def load(cls, path: Path) -> Bundle:
        from safetensors.numpy import load as load_tensors  # noqa: PLC0415

        path = Path(path)
        tensor_path, card_path = path.with_suffix(".safetensors"), path.with_suffix(".json")
        if not tensor_path.is_file() or not card_path.is_file():
            raise BadInputError(f"model bundle not found: {tensor_path} with its card {card_path.name}")
        try:
            card = json.loads(card_path.read_text())
            tensors = load_tensors(tensor_path.read_bytes())
            models, shared = {}, {}
            for tag, group, keys in (("", models, card["models"]), (".shared", shared, card.get("shared_models", []))):
                for cls_name, bands, k in keys:
                    key = f"{cls_name}.b{bands}.k{k}{tag}"
                    group[(cls_name, int(bands), int(k))] = ObstacleModel(
                        cls_name, int(k), tensors[f"{key}.weights"], tensors[f"{key}.bias"], tensors[f"{key}.beta"]
                    )
            scaler = FeatureScaler(tensors["scaler.low"], tensors["scaler.high"])
            if scaler.low.shape != (N_FEATURES,):
                raise ValueError("feature count differs from this dlrobo's")
            return cls(scaler, models, BPSettings(**card["bp_untuned"]), BPSettings(**card["bp_tuned"]), card, shared)
        except Exception as exc:  # corrupt safetensors, missing keys, wrong shapes
            raise BadInputError(f"model bundle {tensor_path} is corrupt or incompatible: {exc}") from None


def _fscore(pred: np.ndarray, gt: np.ndarray, beta: float = 2.0) -> float:
    """F_beta; beta = 2 weighs recall over precision, as obstacle avoidance needs (sec. 4.6.1)."""
    tp = float(np.sum(pred & gt))
    b2 = beta * beta
    return (1 + b2) * tp / max(float(b2 * gt.sum() + pred.sum()), 1.0)


def precision_recall(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    tp = float(np.sum(pred & gt))
    return tp / max(float(pred.sum()), 1.0), tp / max(float(gt.sum()), 1.0)


def train_bundle(frames: Frames, backend, progress: Progress | None = None) -> Bundle:
    """Fit the scaler and all models, choose BP's eps and threshold, then tune BP for fewer spikes.

    `backend` is a connected `spiking_compute` backend whose cardinality admits 110 distinct weights.
    """
    fit, val = validation_split(frames)
    fit_all = [i for c in CLASSES for i in fit[c]]
    scaler = FeatureScaler.fit(frames.features[fit_all])
    scaled = scaler(frames.features)
    models, shared = {}, {}
    jobs = [(False, *j) for j in product(CLASSES, BAND_CHOICES, CARDINALITIES)]
    jobs += [(True, *j) for j in product(CLASSES, BAND_CHOICES, SHARED_CARDINALITIES)]
    for n, (sharing, c, bands, k) in enumerate(jobs):
        if not fit[c]:
            raise BadInputError(f"no training images of class {c!r}; generate a larger dataset")
        x, y = [scaled[i] for i in fit[c]], [frames.labels[i] for i in fit[c]]
        (shared if sharing else models)[(c, bands, k)] = fit_model(c, x, y, k, bands, shared=sharing)
        if progress:
            progress("train", (n + 1) / len(jobs))
    untuned, tuned = _tune_for_spikes(
        frames, scaled, models, val, _choose_accuracy_settings(frames, scaled, models, val), backend, progress
    )
    return Bundle(scaler, models, untuned, tuned, shared=shared)


def _choose_accuracy_settings(frames, scaled, models, val) -> BPSettings:
    """eps by mean validation F2 (float BP as the chip computes it, spatially varying, cardinality 110),
    with the float BP's best threshold; `_tune_for_spikes` replaces that threshold by the chip's own."""
    best = (-1.0, BPSettings())
    for eps in EPSILONS:
        settings = BPSettings(epsilon=eps)
        values = {
            c: [chip_reference_bp(models[(c, 3, 110)].logits(scaled[i]), settings) for i in val[c]]
            for c in CLASSES
            if val[c]
        }
        for thr in THRESHOLDS:
            score = np.mean(
                [
                    _fscore(
                        np.concatenate([(v > thr).ravel() for v in values[c]]),
                        np.concatenate([frames.labels[i].ravel() for i in val[c]]),
                    )
                    for c in values
                ]
            )
            if score > best[0]:
                best = (float(score), settings.tuned(threshold=float(thr)))
    return best[1]


def _spiking_scores(frames, scaled, models, val, settings, backend) -> tuple[float, float, float]:
    """(best mean validation F2 over classes, the read-out threshold giving it, mean spikes per frame) of
    spiking BP with `settings`."""
    values: dict[str, list[np.ndarray]] = {}
    spikes = []
    for c in CLASSES:
        for i in val[c]:
            rates, run, _ = spiking_bp(backend, [models[(c, 3, 110)]], scaled[i], settings)
            values.setdefault(c, []).append(rates[0].ravel())
            spikes.append(run.neuron_spikes + run.axon_spikes)
    truth = {c: np.concatenate([frames.labels[i].ravel() for i in val[c]]) for c in values}
    mu = {c: np.concatenate(v) for c, v in values.items()}
    score, threshold = max(
        (float(np.mean([_fscore(mu[c] > thr, truth[c]) for c in mu])), float(thr)) for thr in THRESHOLDS
    )
    return score, threshold, float(np.mean(spikes))


def _tune_for_spikes(frames, scaled, models, val, untuned, backend, progress) -> tuple[BPSettings, BPSettings]:
    """Sec. 4.4.5: fewest spikes per frame at (nearly) the untuned setting's validation F2. Returns the
    untuned and the tuned settings, each with the read-out threshold calibrated on the chip."""
    base_score, base_threshold, _ = _spiking_scores(frames, scaled, models, val, untuned, backend)
    untuned = untuned.tuned(threshold=base_threshold)
    best = (np.inf, untuned)
    grid = list(product(*TUNING_GRID.values()))
    for n, values in enumerate(grid):
        candidate = untuned.tuned(**dict(zip(TUNING_GRID, values, strict=True)))
        score, threshold, spikes = _spiking_scores(frames, scaled, models, val, candidate, backend)
        if score >= base_score - 0.005 and spikes < best[0]:
            best = (spikes, candidate.tuned(threshold=threshold))
        if progress:
            progress("tune", (n + 1) / len(grid))
    return untuned, best[1]


# -- evaluation ----------------------------------------------------------------------------------------------
@dataclass
class Evaluation:
    rows: list[dict]
    occupancy: dict  # curves of Fig. 4.6
    energy: dict  # spikes and energy per frame, tuned and untuned
    agreement: dict  # fraction of test regions where spiking BP agrees with each float BP
    counts: dict
    calibrated_local: dict = field(default_factory=dict)  # local classifier at a validation-chosen threshold
    bootstrap: dict = field(default_factory=dict)  # 95% intervals of local vs MRF over resampled test images
    region_pr: dict = field(default_factory=dict)  # test precision-recall curves of both, thresholds swept
    shared_rows: list[dict] = field(default_factory=list)  # the rows again, cardinality met by weight sharing
    error_anatomy: dict = field(default_factory=dict)  # where local and MRF errors lie (spatially varying, 110)


def _row(model, sv, k, per_class) -> dict:
    from dlrobo_avoid.thesis import row_name  # noqa: PLC0415

    return {
        "name": row_name(model, sv, k),
        "model": model,
        "spatially_varying": sv,
        "cardinality": k,
        "per_class": {c: {"precision": p, "recall": r} for c, (p, r) in per_class.items()},
        "precision": float(np.mean([p for p, _ in per_class.values()])),
        "recall": float(np.mean([r for _, r in per_class.values()])),
    }


def evaluate(frames: Frames, bundle: Bundle, chip_for: Callable[[int], object], progress: Progress | None = None):
    """All rows of Table 4.1 on the test images; `chip_for(k)` gives a connected chip of cardinality k."""
    scaled = bundle.scaler(frames.features)
    fit, val = validation_split(frames)
    test = {c: frames.where(c, "test") for c in CLASSES}
    if not all(test.values()):
        raise BadInputError("every class needs test images; generate a larger dataset")
    gt = {c: np.concatenate([frames.labels[i].ravel() for i in test[c]]) for c in CLASSES}
    rng = np.random.default_rng(0)
    chance = {}
    for c in CLASSES:
        prior = float(np.mean([frames.labels[i].mean() for i in fit[c]]))
        chance[c] = precision_recall(rng.random(gt[c].size) < prior, gt[c])
    rows = [_row("chance", None, None, chance)]
    settings = bundle.tuned
    agree, agree_exact, total = 0, 0, 0
    keep: dict = {}
    scores: dict = {}
    jobs = [(m, sv, k) for m in ("local", "mrf") for sv in (False, True) for k in CARDINALITIES]
    shared_jobs = list(product(("local", "mrf"), (False, True), SHARED_CARDINALITIES if bundle.shared else ()))
    for n, (model_kind, sv, k) in enumerate(jobs):
        per_class = {}
        for c in CLASSES:
            model = bundle.model(c, 3 if sv else 1, k)
            preds = []
            for i in test[c]:
                pred, score = _predict(model_kind, model, scaled[i], chip_for(k), settings)
                if model_kind == "mrf":
                    logits = model.logits(scaled[i])
                    ref = chip_reference_bp(logits, settings) > settings.threshold
                    exact = float_bp(psi_rates_ramp(logits, settings.epsilon), settings) > settings.threshold
                    agree += int(np.sum(pred == ref))
                    agree_exact += int(np.sum(pred == exact))
                    total += pred.size
                preds.append(pred)
                if sv and k == max(CARDINALITIES):
                    keep[(model_kind, c, i)] = pred
                    scores[(model_kind, c, i)] = score
            per_class[c] = precision_recall(np.concatenate([p.ravel() for p in preds]), gt[c])
        rows.append(_row(model_kind, sv, k, per_class))
        if progress:
            progress("evaluate", (n + 1) / (len(jobs) + len(shared_jobs)))
    shared_rows = []
    for n, (model_kind, sv, k) in enumerate(shared_jobs, start=len(jobs)):
        per_class = {}
        for c in CLASSES:
            model = bundle.shared[(c, 3 if sv else 1, k)]
            preds = [_predict(model_kind, model, scaled[i], chip_for(k), settings)[0].ravel() for i in test[c]]
            per_class[c] = precision_recall(np.concatenate(preds), gt[c])
        row = _row(model_kind, sv, k, per_class)
        shared_rows.append(row | {"name": f"{row['name']}, shared weights", "weights": "shared"})
        if progress:
            progress("evaluate", (n + 1) / (len(jobs) + len(shared_jobs)))
    occupancy = {
        c: {
            kind: occupancy_curve([keep[(kind, c, i)] for i in test[c]], [frames.pixels[i] for i in test[c]])
            for kind in ("local", "mrf")
        }
        for c in CLASSES
    }
    energy = _energy(bundle, frames, scaled, test, chip_for)
    counts = {"test_images": {c: len(test[c]) for c in CLASSES}, "skipped_images": frames.skipped}
    agreement = {"chip_reference_bp": agree / max(total, 1), "eq_4_12": agree_exact / max(total, 1)}
    counts_of = {
        kind: {c: [_counts(keep[(kind, c, i)], frames.labels[i]) for i in test[c]] for c in CLASSES}
        for kind in ("local", "mrf")
    }
    curves = {
        kind: region_pr({c: np.concatenate([scores[(kind, c, i)].ravel() for i in test[c]]) for c in CLASSES}, gt)
        for kind in ("local", "mrf")
    }
    return Evaluation(
        rows,
        occupancy,
        energy,
        agreement,
        counts,
        _calibrated_local(frames, scaled, bundle, val, test),
        bootstrap_gain(counts_of["local"], counts_of["mrf"]),
        matched_operating_points(curves, rows),
        shared_rows,
        {
            kind: error_anatomy({c: [(keep[(kind, c, i)], frames.labels[i]) for i in test[c]] for c in CLASSES})
            for kind in ("local", "mrf")
        },
    )


def _predict(model_kind: str, model: ObstacleModel, scaled: np.ndarray, chip, settings: BPSettings):
    """(labels, scores) of one frame's regions: the local classifier, or spiking BP on `chip`."""
    if model_kind == "local":
        logits = model.logits(scaled)
        return local_labels(logits), expit(logits)
    rates, _, _ = spiking_bp(chip, [model], scaled, settings)
    return rates[0] > settings.threshold, rates[0]


def cardinality_spread(rows: list[dict]) -> list[dict]:
    """Per (model, spatially varying): the largest minus the smallest average precision and recall over the
    rows' cardinalities (the thesis's claim that with BP the results are comparable for all of them)."""
    out = []
    for kind, sv in product(("local", "mrf"), (False, True)):
        group = [r for r in rows if r["model"] == kind and r["spatially_varying"] == sv]
        if group:
            p, r = [g["precision"] for g in group], [g["recall"] for g in group]
            out.append({"model": kind, "spatially_varying": sv, "cardinalities": [g["cardinality"] for g in group],
                        "precision_spread": max(p) - min(p), "recall_spread": max(r) - min(r)})  # fmt: skip
    return out


def _counts(pred: np.ndarray, gt: np.ndarray) -> tuple[int, int, int]:
    """(true positives, predicted positives, actual positives) of one image's regions."""
    return int(np.sum(pred & gt)), int(pred.sum()), int(gt.sum())


def bootstrap_gain(local: dict, mrf: dict, resamples: int = 2000, seed: int = 0) -> dict:
    """95% percentile intervals of the class-averaged precision and recall of the local classifier, the
    MRF and their difference (MRF - local), resampling each class's test images with replacement (the
    same images for both: a paired bootstrap). `local`, `mrf`: per class, per image `_counts`."""
    rng = np.random.default_rng(seed)
    arrays = {
        k: {c: np.asarray(v, np.float64).reshape(-1, 3) for c, v in d.items()}
        for k, d in (("local", local), ("mrf", mrf))
    }
    draws = {k: np.zeros((resamples, 2)) for k in ("local", "mrf")}
    for c in arrays["local"]:
        n = len(arrays["local"][c])
        picks = rng.integers(0, n, (resamples, n))
        for k in draws:
            tp, pred, gt = (arrays[k][c][picks, j].sum(1) for j in range(3))
            draws[k][:, 0] += tp / np.maximum(pred, 1.0) / len(arrays["local"])
            draws[k][:, 1] += tp / np.maximum(gt, 1.0) / len(arrays["local"])
    draws["mrf - local"] = draws["mrf"] - draws["local"]

    def interval(x):
        return [float(v) for v in np.percentile(x, [2.5, 97.5])]

    return {k: {"precision_ci95": interval(d[:, 0]), "recall_ci95": interval(d[:, 1])} for k, d in draws.items()} | {
        "resamples": resamples,
        "rows": "spatially varying, cardinality 110",
    }


def _four_neighbours(grid: np.ndarray) -> np.ndarray:
    """(4, rows, cols) int: each region's up, down, left and right neighbour's value, -1 off the image."""
    pad = np.pad(grid.astype(np.int8), 1, constant_values=-1)
    return np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])


def error_anatomy(frames_of: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> dict:
    """Where a method's region errors lie, per class from lists of (prediction, ground truth) grids.

    Neighbours are the 4-way ones inside the image. A region is on the boundary when a neighbour has the
    other ground-truth label. A miss is fillable when at most one of its neighbours is not predicted
    obstacle (the holes that smoothing fills), a false alarm isolated when at most one is predicted
    obstacle (the specks it removes). `fillable_recall`: the recall that filling every fillable miss would
    add; under "all", the counts summed and `fillable_recall` averaged over the classes (as Table 4.1's
    averages are).
    """
    keys = ("positives", "misses", "misses_on_boundary", "fillable_misses",
            "false_alarms", "false_alarms_on_boundary", "isolated_false_alarms")  # fmt: skip
    per_class = {}
    for c, pairs in frames_of.items():
        total = dict.fromkeys(keys, 0)
        for pred, gt in pairs:
            truth_nb, pred_nb = _four_neighbours(gt), _four_neighbours(pred)
            inside = (truth_nb >= 0).sum(axis=0)
            boundary = np.any((truth_nb >= 0) & (truth_nb != gt), axis=0)
            predicted = (pred_nb == 1).sum(axis=0)
            miss, alarm = gt & ~pred, pred & ~gt
            counts = (gt.sum(), miss.sum(), (miss & boundary).sum(), (miss & (predicted >= inside - 1)).sum(),
                      alarm.sum(), (alarm & boundary).sum(), (alarm & (predicted <= 1)).sum())  # fmt: skip
            for k, v in zip(keys, counts, strict=True):
                total[k] += int(v)
        per_class[c] = total | {"fillable_recall": total["fillable_misses"] / max(total["positives"], 1)}
    summed = {k: sum(x[k] for x in per_class.values()) for k in keys}
    average = float(np.mean([x["fillable_recall"] for x in per_class.values()])) if per_class else 0.0
    return {"per_class": per_class, "all": summed | {"fillable_recall": average}}


PR_THRESHOLDS = tuple(np.round(np.linspace(0.01, 0.99, 99), 2))  # holds every read-out threshold


def region_pr(scores: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict:
    """Class-averaged region precision and recall of per-class continuous scores (a probability, or an
    MRF's mu value) thresholded at each of PR_THRESHOLDS."""
    precision, recall = [], []
    for t in PR_THRESHOLDS:
        per_class = [precision_recall(scores[c] > t, truth[c]) for c in scores]
        precision.append(float(np.mean([p for p, _ in per_class])))
        recall.append(float(np.mean([r for _, r in per_class])))
    return {"thresholds": list(PR_THRESHOLDS), "precision": precision, "recall": recall}


def recall_at_precision(curve: dict, precision: float) -> float:
    """The highest recall a curve of `region_pr` reaches at a precision of at least `precision` (nan if
    no threshold gets there)."""
    ok = [r for p, r in zip(curve["precision"], curve["recall"], strict=True) if p >= precision - 1e-12]
    return max(ok) if ok else float("nan")


def matched_operating_points(curves: dict, rows: list[dict]) -> dict:
    """Both test curves (spatially varying, cardinality 110) and each method's recall at the other's
    operating-point precision: whether BP moves the precision-recall curve or only the point on it. The
    thresholds are swept on the test images, so these are descriptions of the curves, not operating points."""
    point = {
        r["model"]: (r["precision"], r["recall"])
        for r in rows
        if r["spatially_varying"] and r["cardinality"] == max(CARDINALITIES)
    }
    return {
        "local": curves["local"],
        "mrf": curves["mrf"],
        "operating_points": {k: {"precision": p, "recall": r} for k, (p, r) in point.items()},
        "mrf_recall_at_local_precision": recall_at_precision(curves["mrf"], point["local"][0]),
        "local_recall_at_mrf_precision": recall_at_precision(curves["local"], point["mrf"][0]),
    }


def _calibrated_local(frames, scaled, bundle: Bundle, val, test) -> dict:
    """The local classifier (spatially varying, cardinality 110) with its probability threshold chosen by
    validation F2 like the MRF's read-out: separates what BP adds from what a lower threshold adds."""

    def probabilities(split):
        return {
            c: np.concatenate([expit(bundle.model(c, 3, 110).logits(scaled[i]).ravel()) for i in split[c]])
            for c in CLASSES
            if split[c]
        }

    def truth(split):
        return {c: np.concatenate([frames.labels[i].ravel() for i in split[c]]) for c in CLASSES if split[c]}

    pv, tv = probabilities(val), truth(val)
    _, threshold = max((float(np.mean([_fscore(pv[c] > t, tv[c]) for c in pv])), float(t)) for t in THRESHOLDS)
    pt, tt = probabilities(test), truth(test)
    per_class = {c: precision_recall(pt[c] > threshold, tt[c]) for c in pt}
    return {
        "threshold": threshold,
        "precision": float(np.mean([p for p, _ in per_class.values()])),
        "recall": float(np.mean([r for _, r in per_class.values()])),
    }


def _energy(bundle: Bundle, frames: Frames, scaled, test, chip_for) -> dict:
    """Spikes, energy and the test accuracy (class-averaged precision and recall) of spiking BP per frame,
    tuned and untuned (spatially varying, cardinality 110, one class model a frame)."""
    out = {}
    for name, settings in (("tuned", bundle.tuned), ("untuned", bundle.untuned)):
        spikes, joules, per_class = [], [], []
        for c in CLASSES:
            model = bundle.model(c, 3, max(CARDINALITIES))
            preds = []
            for i in test[c]:
                rates, run, _ = spiking_bp(chip_for(max(CARDINALITIES)), [model], scaled[i], settings)
                preds.append((rates[0] > settings.threshold).ravel())
                spikes.append(run.neuron_spikes + run.axon_spikes)
                joules.append(run.energy_j)
            truth = np.concatenate([frames.labels[i].ravel() for i in test[c]])
            per_class.append(precision_recall(np.concatenate(preds), truth))
        out[name] = {
            "spikes_per_frame": float(np.mean(spikes)),
            "uj_per_frame": float(np.mean(joules) * 1e6),
            "precision": float(np.mean([p for p, _ in per_class])),
            "recall": float(np.mean([r for _, r in per_class])),
            "ticks": settings.ticks,
            "settings": asdict(settings),
        }
    return out


OCCUPANCY_GRID = (3, 5)  # rows x columns of cells over the lower half of the image (sec. 4.6.1)


def occupancy_cells(mask: np.ndarray) -> np.ndarray:
    """Fraction of True in each of the 3x5 cells of the lower half of `mask`."""
    h, w = mask.shape
    lower = mask[h // 2 :].astype(np.float32)
    rows, cols = OCCUPANCY_GRID
    ys = np.linspace(0, lower.shape[0], rows + 1).astype(int)
    xs = np.linspace(0, w, cols + 1).astype(int)
    return np.array([[lower[ys[r] : ys[r + 1], xs[q] : xs[q + 1]].mean() for q in range(cols)] for r in range(rows)])


def occupancy_curve(preds: list[np.ndarray], pixels: list[np.ndarray]) -> dict:
    """Precision-recall of cell occupancy: ground truth occupied at >= 10 % obstacle pixels, the
    prediction's occupancy ratio swept as threshold (Fig. 4.6)."""
    truth = np.concatenate([(occupancy_cells(p) >= 0.10).ravel() for p in pixels])
    ratio = np.concatenate([occupancy_cells(p).ravel() for p in preds])
    precision, recall = [], []
    for t in np.linspace(0.0, 1.0, 41):
        occupied = ratio > t
        p, r = precision_recall(occupied, truth)
        if occupied.any():
            precision.append(p)
            recall.append(r)
    return {"precision": precision, "recall": recall, "cells": int(truth.size), "occupied": int(truth.sum())}

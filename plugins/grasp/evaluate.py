"""`dlrobo grasp eval`: Tables 2.1-2.3 by 5-fold cross-validation on a Cornell-format directory.

For every fold the other four folds train; a tenth of their images is held out as the validation set
that picks the hyper-parameters (the fine-tuning weight decay and number of iterations of each network,
the SVM's C).
Recognition (Tables 2.1, 2.2) is the large network's accuracy on the test fold's labelled rectangles;
detection (Table 2.3) takes the top-ranked candidate of the full search on each test image and scores it
with the point metric (centre within POINT_PX of a positive rectangle's centre) and the rectangle metric
(IoU > 0.25 and angle within 30 deg of a positive rectangle). Image-wise and object-wise folds are both
run for detection; recognition uses the image-wise folds.

The hand-designed baseline standing in for Jiang et al. scores a rectangle by a linear SVM over 77
features of its aligned patch: for each third along the opening axis (the two plate regions and the
centre) the masked mean and deviation of the 7 channels and 5-bin histograms of whitened depth and of
Y; the centre-minus-plates depth difference; the jaw band's share of the patch; and the visible
fraction of each modality.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import hashlib
import io
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numba
import numpy as np
import torch

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo.workers import Pool, map_jobs
from dlrobo_grasp import cornell
from dlrobo_grasp.dataset import TrialJudge
from dlrobo_grasp.detector import UNIT_MODALITY, InputScaler
from dlrobo_grasp.detectors import GraspQuery
from dlrobo_grasp.fast import patches, score_fast, windows
from dlrobo_grasp.features import MODALITY_OF_CHANNEL, PATCH, RectangleFeatures, prepare_frame
from dlrobo_grasp.network import GraspNetwork, NetworkConfig, finetune, pretrain
from dlrobo_grasp.rectangles import GraspRectangle, point_metric, rectangle_metric
from dlrobo_grasp.search import candidates, object_mask
from dlrobo_grasp.training import (
    FOCAL_PX,
    LARGE,
    SMALL,
    Cases,
    fingerprint,
    labelled_images,
    load_cases,
    load_weights,
    save_weights,
    skipped_note,
)

POINT_PX = 20.0
TOP = 100
CHUNK = 4000
FINETUNE_SEGMENTS = (0.5, 0.5, 1.0)  # x iterations: validation picks the best after 1/2, 1 or 2 x iterations
FINETUNE_DECAYS = (1e-6, 1e-3)  # per-case weight decays tried from the same pre-trained network (validation picks)
THESIS_RECOGNITION = {
    "Chance": 0.50,
    "Jiang et al. (hand-designed features + SVM)": 0.847,
    "Sparse AE, separate layer-1 feat.": 0.928,
    "Sparse AE, L1 reg.": 0.937,
    "Sparse AE, group reg.": 0.937,
}
THESIS_MODALITIES = {
    "Chance": 0.50,
    "RGB": 0.903,
    "Depth": 0.924,
    "Surf. Normals": 0.903,
    "Depth + Surf. Normals": 0.928,
    "RGB + Depth + Surf. Normals": 0.937,
}
THESIS_DETECTION = {  # image point, image rect, object point, object rect
    "Chance": (0.359, 0.067, 0.359, 0.067),
    "Jiang et al. (hand-designed features + SVM)": (0.753, 0.605, 0.749, 0.583),
    "SAE, no mask-based scaling": (0.621, 0.399, 0.562, 0.354),
    "SAE, separate layer-1 feat.": (0.703, 0.433, 0.707, 0.400),
    "SAE, L1 reg.": (0.872, 0.729, 0.887, 0.714),
    "SAE, struct. reg., 1st pass only": (0.864, 0.706, 0.852, 0.649),
    "SAE, struct. reg., 2nd pass only": (0.875, 0.738, 0.876, 0.732),
    "SAE, struct. reg. two-stage": (0.884, 0.739, 0.881, 0.756),
}
MODALITY_CHANNELS = {
    "RGB": (1,),
    "Depth": (0,),
    "Surf. Normals": (2,),
    "Depth + Surf. Normals": (0, 2),
}


# -- the hand-designed baseline -------------------------------------------------------------------------
def hand_features(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(K, 77) features of (K, 7, 24, 24) patches (module docstring)."""
    return _hand_features(np.ascontiguousarray(values, np.float32), np.ascontiguousarray(masks, np.bool_))


HIST_EDGES = np.array([[-1.2, -0.4, 0.4, 1.2], [0.2, 0.4, 0.6, 0.8]])  # inner edges: whitened depth, Y


@numba.njit(parallel=True, cache=True)
def _hand_features(values, masks):
    """hand_features patch by patch, patches in parallel: for each third of the columns the masked mean and
    deviation of every channel and the two 5-bin histograms, then the depth difference, the jaw band's
    share of the rows and each modality's visible fraction."""
    k, channels, size = values.shape[0], values.shape[1], values.shape[2]
    third = size // 3
    out = np.zeros((k, 77))
    for i in numba.prange(k):
        depth_mean = np.zeros(3)
        for t in range(3):
            base = t * (2 * channels + 10)  # per third: means, deviations, two 5-bin histograms
            for c in range(channels):
                total, n = 0.0, 0
                for r in range(size):
                    for q in range(t * third, (t + 1) * third):
                        if masks[i, c, r, q]:
                            total += values[i, c, r, q]
                            n += 1
                mean = total / max(n, 1)
                spread = 0.0
                for r in range(size):
                    for q in range(t * third, (t + 1) * third):
                        if masks[i, c, r, q]:
                            spread += (values[i, c, r, q] - mean) ** 2
                out[i, base + c] = mean
                out[i, base + channels + c] = np.sqrt(spread / max(n, 1))
                if c == 0:
                    depth_mean[t] = mean
            for h in range(2):  # histograms of channel 0 (whitened depth) and 1 (Y)
                counts, n = np.zeros(5), 0
                for r in range(size):
                    for q in range(t * third, (t + 1) * third):
                        if masks[i, h, r, q]:
                            x = values[i, h, r, q]
                            b = 4 if x != x else 0  # np.digitize puts NaN past the last edge
                            for e in range(4):
                                if x >= HIST_EDGES[h, e]:
                                    b = e + 1
                            counts[b] += 1
                            n += 1
                for b in range(5):
                    out[i, base + 2 * channels + 5 * h + b] = counts[b] / max(n, 1)
        out[i, 72] = depth_mean[1] - 0.5 * (depth_mean[0] + depth_mean[2])
        rows_seen = 0
        for r in range(size):
            for q in range(size):
                if masks[i, 1, r, q]:
                    rows_seen += 1
                    break
        out[i, 73] = rows_seen / size
        for m in range(3):
            seen, cells = 0, 0
            for c in range(channels):
                if MODALITY_OF_CHANNEL[c] == m:
                    for r in range(size):
                        for q in range(size):
                            seen += masks[i, c, r, q]
                    cells += size * size
            out[i, 74 + m] = seen / cells
    return out


@dataclass
class HandSVM:
    def fit(self, train: Cases, val: Cases) -> HandSVM:
        from sklearn.pipeline import make_pipeline  # noqa: PLC0415
        from sklearn.preprocessing import StandardScaler  # noqa: PLC0415
        from sklearn.svm import LinearSVC  # noqa: PLC0415

        x, xv = hand_features(train.values, train.masks), hand_features(val.values, val.masks)
        best = None
        for c in (0.01, 0.1, 1.0):
            model = make_pipeline(StandardScaler(), LinearSVC(C=c, max_iter=5000)).fit(x, train.labels)
            acc = float((model.predict(xv) == val.labels).mean())
            if best is None or acc > best[0]:
                best = (acc, model)
        self.model = best[1]
        return self

    def score(self, values: np.ndarray, masks: np.ndarray) -> np.ndarray:
        return self.model.decision_function(hand_features(values, masks))


# -- the deep variants --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    regulariser: str = "group_l0_max"
    mask_scaling: bool = True
    modalities: tuple[int, ...] = (0, 1, 2)


def _restrict(cases: Cases, variant: Variant) -> Cases:
    if variant.modalities == (0, 1, 2):
        return cases
    keep = np.isin(MODALITY_OF_CHANNEL, variant.modalities)
    masks = cases.masks & keep[None, :, None, None]
    values = np.where(masks, cases.values, 0.0).astype(np.float32)
    psi = np.stack([RectangleFeatures(v, m).scaling() for v, m in zip(values, masks, strict=True)])
    return replace(cases, values=values, masks=masks, psi=psi)


@dataclass
class Scorer:
    """A trained network with its scaler; scores (K, 7, 24, 24) patches."""

    net: GraspNetwork
    scaler: InputScaler
    variant: Variant

    def inputs(self, values: np.ndarray, masks: np.ndarray, psi: np.ndarray | None = None) -> torch.Tensor:
        x = self.scaler(values, masks)
        if self.variant.mask_scaling:
            if psi is None:
                psi = np.stack([RectangleFeatures(v, m).scaling() for v, m in zip(values, masks, strict=True)])
            x = x * psi.reshape(len(psi), -1)
        return torch.from_numpy(x)

    def score(self, values: np.ndarray, masks: np.ndarray, psi: np.ndarray | None = None) -> np.ndarray:
        with torch.no_grad():
            return self.net(self.inputs(values, masks, psi)).numpy()


@dataclass(frozen=True)
class NetworkStore:
    """The networks a fold has trained, kept in `directory` under the fold's `key` (about 30 MB a fold): a fold
    killed while training resumes at the network it was training, and a rerun that detects on another
    number of test images (--max-images) trains nothing."""

    directory: Path
    key: dict

    def entry(self, hidden, variant: Variant) -> tuple[Path, dict]:
        key = {**self.key, "hidden": list(hidden), "variant": asdict(variant)}
        name = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        return self.directory / f"{name}.safetensors", key


def fit_network(
    train: Cases, val: Cases, hidden, variant: Variant, iterations: int, seed: int, store: NetworkStore | None = None
) -> Scorer:
    train, val = _restrict(train, variant), _restrict(val, variant)
    scaler = InputScaler.fit(train.values, train.masks)
    cfg = NetworkConfig(hidden=hidden, regulariser=variant.regulariser, pretrain_iterations=iterations, seed=seed)
    net = GraspNetwork(7 * PATCH * PATCH, UNIT_MODALITY, cfg)
    scorer = Scorer(net, scaler, variant)
    path, key = store.entry(hidden, variant) if store is not None else (None, None)
    if path is not None and (kept := load_weights(path, net, key)) is not None:
        net.config = replace(cfg, **kept["chosen"])  # the fine-tuning validation chose
        return scorer
    x = torch.from_numpy(scaler(train.values, train.masks))
    psi = torch.from_numpy(train.psi.reshape(len(train.psi), -1)) if variant.mask_scaling else torch.ones_like(x)
    y = torch.from_numpy(train.labels).float()
    pretrain(net, x, psi)
    pretrained, best = copy.deepcopy(net.state_dict()), None
    for decay in FINETUNE_DECAYS:  # a weak decay can overfit, a strong one can flatten a weak modality
        net.load_state_dict(pretrained)
        for segment in FINETUNE_SEGMENTS:
            iters = max(1, int(segment * iterations))
            net.config = replace(net.config, finetune_iterations=iters, finetune_decay=decay)
            finetune(net, x, psi, y)
            acc = float(((scorer.score(val.values, val.masks, val.psi) > 0) == val.labels).mean())
            if best is None or acc > best[0]:
                best = (acc, copy.deepcopy(net.state_dict()), net.config)
    net.load_state_dict(best[1])
    net.config = best[2]
    if path is not None:
        chosen = {"finetune_iterations": net.config.finetune_iterations, "finetune_decay": net.config.finetune_decay}
        save_weights(path, net, key, {"chosen": chosen})
    return scorer


# -- folds ----------------------------------------------------------------------------------------------
def _subset(cases: Cases, images: set[int]) -> Cases:
    return cases.take(np.isin(cases.image_of_case, list(images)))


def _detect_metrics(rect: GraspRectangle, truths: list[GraspRectangle]) -> tuple[bool, bool]:
    return point_metric(rect, truths, POINT_PX), rectangle_metric(rect, truths)


def _splits(index, folds: int, seed: int) -> dict[str, list[int]]:
    return {
        "image": cornell.image_wise_folds(index, folds, seed),
        "object": cornell.object_wise_folds(index, folds, seed),
    }


def run(data: Path, iterations: int = 100, folds: int = 5, seed: int = 0, log: Callable[[str], None] = print,
        max_images: int | None = None, work: Path | None = None, workers: int | Pool = 1,
        network_iterations: int = 0) -> dict:  # fmt: skip
    """Both cross-validations; with `work`, each finished fold is kept there and a rerun with the same data
    and settings reads it back instead of recomputing it (a killed evaluation resumes). With several
    `workers` (or a Ray cluster) the folds left to do run side by side, each in its own process, and the
    tables are assembled in fold order as in a serial run. With `network_iterations`, each fold also trains
    the grasp network (`dlrobo_grasp.grconvnet`) on its training images for that many steps and detects
    with it on the same test images: the GR_ROW row."""
    index = cornell.scan(data)
    cases = load_cases(index)
    judge = TrialJudge.for_data(data)
    rectangles = len(cases.labels)
    log(f"{rectangles} rectangles from {len(index.images)} images ({skipped_note(index, cases)})"
        + ("; detections are also executed in simulation" if judge else ""))  # fmt: skip
    splits = _splits(index, folds, seed)
    recognition: dict[str, list[float]] = {}
    detection: dict[str, dict[str, list[float]]] = {}
    examples: list = []
    features = None
    key = {"data": fingerprint(index), "iterations": iterations, "folds": folds, "seed": seed, "max_images": max_images,
           "finetune_decays": list(FINETUNE_DECAYS)}  # fmt: skip
    if network_iterations:
        key["network_iterations"] = network_iterations
    by_number = {image.number: image for image in index.images}
    pool = workers if isinstance(workers, Pool) else Pool(workers)
    done = {(split, fold): _load_fold(work, split, fold, key) for split in splits for fold in range(folds)}
    computed: dict[tuple[str, int], dict | None] = {}
    if pool.processes > 1 or pool.ray:
        cases = None  # every fold left to do runs in a worker, which reads its own: free the parent's GBs
        _return_freed_memory()
        threads = 1 if pool.ray else max(1, torch.get_num_threads() // pool.processes)
        jobs = [(str(data), split, fold, folds, iterations, seed, max_images, threads,
                 None if work is None else _store(work, split, fold, key), network_iterations)
                for (split, fold), record in done.items() if record is None]  # fmt: skip
        start = time.monotonic()
        for split, fold, record, lines in map_jobs(_fold_job, jobs, pool):
            for line in lines:
                log(line)
            computed[(split, fold)] = record
            elapsed, left = time.monotonic() - start, len(jobs) - len(computed)
            log(f"{len(computed)} of {len(jobs)} folds computed after {elapsed / 60:.0f} min"
                + (f", about {elapsed / len(computed) * left / 60:.0f} min left" if left else ""))  # fmt: skip
            if record is not None and work is not None:
                _save_fold(work, split, fold, key, record)
    for split, fold_of in splits.items():
        for fold in range(folds):
            if (split, fold) in computed:
                record = computed[(split, fold)]
            elif (record := done[(split, fold)]) is not None:
                log(f"{split}-wise fold {fold + 1}/{folds}: read back from {work}")
            else:
                store = None if work is None else _store(work, split, fold, key)
                record = _fold(index, cases, split, fold_of, fold, folds, iterations, seed, max_images, judge, log,
                               store, network_iterations)  # fmt: skip
                if record is not None and work is not None:
                    _save_fold(work, split, fold, key, record)
            if record is None:
                continue
            for name, value in record["recognition"].items():
                recognition.setdefault(name, []).append(value)
            for name, metrics in record["detection"].items():
                for metric, values in metrics.items():
                    detection.setdefault(name, {}).setdefault(metric, []).extend(values)
            for number, corners in record["examples"]:
                if len(examples) < 6 and number in by_number:
                    examples.append((by_number[number], GraspRectangle(np.array(corners))))
            features = record["features"]
            so_far = detection.get("SAE, struct. reg. two-stage", {}).get(f"{split}_rect", [])
            if so_far:
                log(
                    f"  two-stage rectangle metric so far ({split}-wise): {np.mean(so_far):.3f} on {len(so_far)} images"
                )
    if features is None:
        raise BadInputError(f"{data}: no fold of the {folds}-fold cross-validation has enough data "
                            f"({len(index.images)} images, {rectangles} rectangles); every split needs "
                            "training, validation and test images with positive and negative rectangles")  # fmt: skip
    return {"recognition": recognition, "detection": detection, "examples": examples, "images": len(index.images),
            "rectangles": rectangles, "features": features}  # fmt: skip


GR_ROW = "GR-ConvNet"


def fit_grconvnet(index, train_images: list[int], iterations: int, seed: int, store: NetworkStore | None,
                  log: Callable[[str], None]):  # fmt: skip
    """The grasp network trained on a fold's training images (kept in the fold's store: a rerun reads it
    back, a killed one resumes from its checkpoint), as a detector."""
    from dlrobo_grasp.detectors import GRConvNetDetector  # noqa: PLC0415
    from dlrobo_grasp.grconvnet import GRConfig, GRModel, labelled_frames, train  # noqa: PLC0415

    key = {**(store.key if store is not None else {}), "network_iterations": iterations, "images": train_images}
    name = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    path = None if store is None else Path(store.directory) / f"grconvnet-{name}.safetensors"
    if path is not None and path.is_file():
        with contextlib.suppress(BadInputError):
            return GRConvNetDetector(GRModel.load(path), path)
    frames, _ = labelled_frames(index, train_images)
    work = None if path is None else path.with_suffix(".partial")
    model = train(frames, GRConfig(seed=seed), iterations, work=work, log=lambda line: log("  " + line))
    if path is not None:
        model.save(path, {"key": key})
    return GRConvNetDetector(model, path or Path("."))


def _return_freed_memory() -> None:
    """glibc keeps the freed heap of many small arrays (the features of every rectangle: GBs) for reuse;
    hand it back to the system instead (without glibc this does nothing)."""
    with contextlib.suppress(OSError, AttributeError):  # not glibc
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def _fold_job(job: tuple) -> tuple[str, int, dict | None, list[str]]:
    """One fold in a worker process: (split, fold, its record, its log lines)."""
    data, split, fold, folds, iterations, seed, max_images, threads, store, network_iterations = job
    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    index = cornell.scan(Path(data))
    lines: list[str] = []
    record = _fold(index, load_cases(index), split, _splits(index, folds, seed)[split], fold, folds, iterations, seed,
                   max_images, TrialJudge.for_data(Path(data)), lines.append, store, network_iterations)  # fmt: skip
    return split, fold, record, lines


def _store(work: Path, split: str, fold: int, key: dict) -> NetworkStore:
    """The fold's networks do not depend on how many test images it detects on: a rerun with another
    --max-images reuses them."""
    trained_by = {k: v for k, v in key.items() if k not in ("max_images", "network_iterations")}
    return NetworkStore(Path(work) / "networks" / f"{split}-{fold}", {**trained_by, "split": split, "fold": fold})


def _fold_paths(work: Path, split: str, fold: int) -> tuple[Path, Path]:
    return work / f"{split}-{fold}.json", work / f"{split}-{fold}-features.npz"


def _load_fold(work: Path | None, split: str, fold: int, key: dict) -> dict | None:
    """A fold finished by an earlier run with the same data and settings (the evaluation resumes)."""
    if work is None:
        return None
    record_path, features_path = _fold_paths(Path(work), split, fold)
    try:
        record = json.loads(record_path.read_text())
        if record.get("key") != key:
            return None
        with np.load(features_path) as f:
            record["features"] = {name: f[name] for name in ("w1", "w2", "w3")}
        return record
    except (OSError, ValueError, KeyError):
        return None


def _save_fold(work: Path, split: str, fold: int, key: dict, record: dict) -> None:
    record_path, features_path = _fold_paths(Path(work), split, fold)
    buffer = io.BytesIO()
    np.savez(buffer, **record["features"])
    atomic_write_bytes(features_path, buffer.getvalue())
    atomic_write_json(record_path, {"key": key, **{k: v for k, v in record.items() if k != "features"}})  # last


def _fold(index, cases, split, fold_of, fold, folds, iterations, seed, max_images, judge, log,
          store: NetworkStore | None = None, network_iterations: int = 0) -> dict | None:  # fmt: skip
    """One fold's recognition accuracies, detection outcomes, example detections and learned features."""
    test_images = [i for i, f in enumerate(fold_of) if f == fold]
    train_images = [i for i, f in enumerate(fold_of) if f != fold]
    if not test_images or len(train_images) < 2:
        log(f"{split}-wise fold {fold + 1}/{folds}: skipped, {len(test_images)} test and {len(train_images)} "
            "training images")  # fmt: skip
        return None
    rng = np.random.default_rng([seed, fold])
    val_images = set(rng.choice(train_images, max(1, len(train_images) // 10), replace=False).tolist())
    train = _subset(cases, set(train_images) - val_images).capped(seed=seed)
    val, test = _subset(cases, val_images).capped(seed=seed), _subset(cases, set(test_images))
    if len(set(train.labels)) < 2 or len(val.labels) == 0 or len(test.labels) == 0:
        log(f"{split}-wise fold {fold + 1}/{folds}: skipped, too few rectangles ({len(train.labels)} train with "
            f"{len(set(train.labels))} classes, {len(val.labels)} validation, {len(test.labels)} test)")  # fmt: skip
        return None
    log(f"{split}-wise fold {fold + 1}/{folds}: {len(train.labels)} train, {len(val.labels)} validation, "
        f"{len(test.labels)} test rectangles")  # fmt: skip
    svm = HandSVM().fit(train, val)
    variants = {
        "SAE, struct. reg.": Variant(),
        "SAE, L1 reg.": Variant("l1"),
        "SAE, separate layer-1 feat.": Variant("separate"),
        "SAE, no mask-based scaling": Variant(mask_scaling=False),
    }
    large = {n: fit_network(train, val, LARGE, v, iterations, seed, store) for n, v in variants.items()}
    small = fit_network(train, val, SMALL, Variant(), iterations, seed, store)
    network = None
    if network_iterations:
        network = fit_grconvnet(index, sorted(set(train_images) - val_images), network_iterations, seed, store, log)
    recognition: dict[str, float] = {}
    if split == "image":
        recognition = _recognition(train, val, test, svm, large, iterations, seed, store)
        log("  recognition: " + ", ".join(f"{n} {v:.3f}" for n, v in recognition.items()))
    detection: dict[str, dict[str, list[float]]] = {}
    examples = []
    for image, rgb, depth, truths in labelled_images(index, test_images[:max_images]):
        if rgb is None:
            continue
        mask, rows = search_object(image, rgb, depth)
        hits, rects = _score_image(rows, rgb, depth, truths, svm, large, small, rng)
        if network is not None:  # with the same object and search space: no candidate is a miss for it too
            found = None
            with contextlib.suppress(BadInputError):  # e.g. no valid depth where it looks: a miss
                if rows is not None:
                    found = network.detect(GraspQuery(rgb, depth, FOCAL_PX, rows, mask))
            hits[GR_ROW] = (False, False) if found is None else _detect_metrics(found.rectangle, truths)
            if found is not None:
                rects[GR_ROW] = [found.rectangle]
        trials = _execute(judge, image.number, hits, rects) if judge else {}
        for name, (p, r) in hits.items():
            metrics = detection.setdefault(name, {})
            metrics.setdefault(f"{split}_point", []).append(float(p))
            metrics.setdefault(f"{split}_rect", []).append(float(r))
            if name in trials:
                metrics.setdefault(f"{split}_trial", []).append(trials[name])
        if split == "image" and rows is not None:
            examples.append([image.number, rects["SAE, struct. reg. two-stage"][0].corners.tolist()])
    net = large["SAE, struct. reg."].net
    features = {
        "w1": (net.w1 * net.w1_mask).detach().numpy(),
        "w2": net.w2.detach().numpy(),
        "w3": net.w3.detach().numpy(),
    }
    return {"recognition": recognition, "detection": detection, "examples": examples[:6], "features": features}


RECOGNITION_ROWS = {  # Table 2.1 row -> the trained variant it reads (None: the SVM)
    "Jiang et al. (hand-designed features + SVM)": None,
    "Sparse AE, separate layer-1 feat.": "SAE, separate layer-1 feat.",
    "Sparse AE, L1 reg.": "SAE, L1 reg.",
    "Sparse AE, group reg.": "SAE, struct. reg.",
}


def _recognition(train: Cases, val: Cases, test: Cases, svm, large, iterations: int, seed: int,
                 store: NetworkStore | None = None) -> dict[str, float]:  # fmt: skip
    """Tables 2.1 and 2.2 on one fold: the test rectangles' accuracy of each model."""

    def accuracy(scores: np.ndarray) -> float:
        return float(((scores > 0) == test.labels).mean())

    out = {}
    for name, key in RECOGNITION_ROWS.items():
        scores = (
            svm.score(test.values, test.masks) if key is None else large[key].score(test.values, test.masks, test.psi)
        )
        out[name] = accuracy(scores)
    out["RGB + Depth + Surf. Normals"] = out["Sparse AE, group reg."]
    for name, modalities in MODALITY_CHANNELS.items():
        scorer = fit_network(train, val, LARGE, Variant(modalities=modalities), iterations, seed, store)
        seen = _restrict(test, scorer.variant)
        out[name] = accuracy(scorer.score(seen.values, seen.masks, seen.psi))
    return out


def _execute(judge: TrialJudge, number: int, hits: dict, rects: dict) -> dict[str, float]:
    """Each row's detection executed in simulation on the image's own scene (1 = lifted and held);
    chance: the success rate of its random candidates; nothing detected: every row fails."""
    if not rects:
        return dict.fromkeys(hits, 0.0)
    return {name: float(np.mean([judge.executes(number, r) for r in found])) for name, found in rects.items()}


def _object(image: cornell.CornellImage, rgb: np.ndarray, depth: np.ndarray):
    """The object the image shows (its background, where it has one, helps find it), or None."""
    import cv2  # noqa: PLC0415

    bg = None
    if image.background is not None:
        bgr = cv2.imread(str(image.background), cv2.IMREAD_COLOR)
        bg = None if bgr is None else np.ascontiguousarray(bgr[..., ::-1])
    try:
        return object_mask(rgb, bg, depth)
    except Exception:  # any failure to find it is a miss, as the search's own
        return None


def object_of(image: cornell.CornellImage, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray | None:
    """(H, W) bool mask of the object the image shows, or None where none is found."""
    found = _object(image, rgb, depth)
    return None if found is None else found.mask


def search_object(image: cornell.CornellImage, rgb: np.ndarray, depth: np.ndarray):
    """(the object's mask, the PR2 search space's candidates on it); None for what is not found (no object,
    or no fitting candidate), which the eval counts as a miss."""
    found = _object(image, rgb, depth)
    if found is None:
        return None, None
    try:
        return found.mask, candidates(found, depth, FOCAL_PX)
    except Exception:
        return found.mask, None


def search_image(image: cornell.CornellImage, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray | None:
    """The candidates of `search_object`."""
    return search_object(image, rgb, depth)[1]


def _score_image(rows, rgb, depth, truths, svm, large, small, rng) -> tuple[dict, dict]:
    """(point and rectangle metric of each Table 2.3 row, the rectangles each row detected)."""
    if rows is None:
        return dict.fromkeys(THESIS_DETECTION, (False, False)), {}
    frame = prepare_frame(rgb, depth, FOCAL_PX)
    win = windows(frame, rows)  # the lattices, sampled once for every model
    scores = {name: score_fast(s.net, s.scaler, frame, rows, s.variant.mask_scaling, win) for name, s in large.items()}
    scores["small"] = score_fast(small.net, small.scaler, frame, rows, cached=win)
    svm_scores = []
    for start in range(0, len(rows), CHUNK):  # whole patches for the hand features, in bounded memory
        part = np.arange(start, min(start + CHUNK, len(rows)))
        svm_scores.append(svm.score(*patches(frame, rows[part], win.subset(part))))
    scores["svm"] = np.concatenate(svm_scores)

    def best(scores: np.ndarray, subset: np.ndarray | None = None) -> GraspRectangle:
        k = int(np.argmax(scores)) if subset is None else int(subset[int(np.argmax(scores))])
        return GraspRectangle.from_center(*rows[k])

    first, second_all = scores["small"], scores["SAE, struct. reg."]
    top = np.argsort(-first, kind="stable")[:TOP]
    rects = {
        "Chance": [GraspRectangle.from_center(*rows[k]) for k in rng.choice(len(rows), 20)],
        "Jiang et al. (hand-designed features + SVM)": [best(scores["svm"])],
        **{n: [best(scores[n])] for n in ("SAE, no mask-based scaling", "SAE, separate layer-1 feat.", "SAE, L1 reg.")},
        "SAE, struct. reg., 1st pass only": [best(first)],
        "SAE, struct. reg., 2nd pass only": [best(second_all)],
        "SAE, struct. reg. two-stage": [best(second_all[top], top)],
    }
    hits = {}
    for name, found in rects.items():  # chance: the mean over its random candidates
        hits[name] = tuple(float(np.mean(m)) for m in zip(*(_detect_metrics(r, truths) for r in found), strict=True))
    return hits, rects

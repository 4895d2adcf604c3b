"""Training the detector pair on a Cornell-format directory (real Cornell or `grasp dataset generate`).

Every labelled rectangle of the training images gives one case: its 7-channel masked features (sec.
2.4) and its label. The input scaler is fit on them, then the small (50-unit) and the large (200-unit)
networks are pre-trained and fine-tuned separately with the same recipe (sec. 2.3). The pair is saved
as safetensors with a JSON card (config, data fingerprint, metrics, command).

Training sees at most TRAIN_PER_LABEL rectangles of each label per image (a seeded random choice):
this project's data labels the graspable regions densely (about 45 positives per image) for the
rectangle metric, and full-batch L-BFGS cost grows with the cases, so the cap keeps training at the
cost of a Cornell-sized set. Evaluation counts every labelled rectangle.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dlrobo import distributed
from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo_grasp import cornell
from dlrobo_grasp.detector import UNIT_MODALITY, InputScaler
from dlrobo_grasp.features import prepare_frame, rectangle_features
from dlrobo_grasp.network import GraspNetwork, NetworkConfig, finetune, pretrain

FOCAL_PX = 580.0  # a Kinect's (57 deg over 640 px), used for the normals' scale on Cornell images
SMALL, LARGE = (50, 50), (200, 200)
TRAIN_PER_LABEL = 8


@dataclass
class Cases:
    values: np.ndarray  # (M, 7, 24, 24)
    masks: np.ndarray
    psi: np.ndarray
    labels: np.ndarray  # (M,) 0/1
    image_of_case: np.ndarray  # (M,) index into the CornellIndex
    skipped_nan: int = 0
    skipped_images: int = 0
    skipped_featureless: int = 0

    def take(self, keep: np.ndarray) -> Cases:
        """The cases selected by a boolean mask or index array."""
        return Cases(self.values[keep], self.masks[keep], self.psi[keep], self.labels[keep], self.image_of_case[keep])

    def capped(self, per_label: int = TRAIN_PER_LABEL, seed: int = 0) -> Cases:
        """At most `per_label` cases of each label from each image, chosen at random (seeded)."""
        order = np.random.default_rng(seed).permutation(len(self.labels))
        seen: dict[tuple[int, int], int] = {}
        keep = []
        for k in order:
            group = (int(self.image_of_case[k]), int(self.labels[k]))
            if seen.get(group, 0) < per_label:
                seen[group] = seen.get(group, 0) + 1
                keep.append(k)
        return self.take(np.sort(np.array(keep, dtype=int)))


def read_image(image: cornell.CornellImage):
    import cv2  # noqa: PLC0415

    bgr = cv2.imread(str(image.rgb), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    if image.pcd.suffix.lower() in (".tif", ".tiff"):  # a Jacquard scene
        from dlrobo_grasp import jacquard  # noqa: PLC0415

        depth = jacquard.read_depth(image.pcd)
    else:
        depth = cornell.depth_image(image.pcd)
    if depth.shape != bgr.shape[:2]:
        raise BadInputError(f"{image.rgb.name}: colour {bgr.shape[:2]} and depth {depth.shape} differ in size")
    return np.ascontiguousarray(bgr[..., ::-1]), depth


def labelled_images(index: cornell.CornellIndex, images=None):
    """(image, rgb, depth, positive rectangles) of `images` of an index (all by default), in order; an
    image that is unreadable or has no positive rectangle comes as (image, None, None, [])."""
    for k in range(len(index.images)) if images is None else images:
        image = index.images[k]
        try:
            read = read_image(image)
            positives = cornell.read_rectangles(image.cpos).rectangles
        except BadInputError:
            read, positives = None, []
        if read is None or not positives:
            yield image, None, None, []
        else:
            yield image, read[0], read[1], positives


def load_cases(index: cornell.CornellIndex, images: list[int] | None = None, read=read_image) -> Cases:
    """The labelled rectangles' features of `images` (all by default); `read` gives an image's (rgb, depth)."""
    chosen = range(len(index.images)) if images is None else images
    vals, masks, psis, labels, owners = [], [], [], [], []
    skipped_nan = skipped_images = featureless = 0
    for k in chosen:
        image = index.images[k]
        try:
            frame_read = read(image)
            pos = cornell.read_rectangles(image.cpos)
            neg = cornell.read_rectangles(image.cneg) if image.cneg.is_file() else cornell.Rectangles([])
        except BadInputError:
            frame_read = None
        if frame_read is None:
            skipped_images += 1
            continue
        rgb, depth = frame_read
        frame = prepare_frame(rgb, depth, FOCAL_PX)  # once per image, shared by its rectangles
        skipped_nan += pos.skipped_nan + neg.skipped_nan
        for label, rects in ((1, pos.rectangles), (0, neg.rectangles)):
            for r in rects:
                try:
                    f = rectangle_features(rgb, depth, r, FOCAL_PX, frame)
                except BadInputError:
                    featureless += 1
                    continue
                vals.append(f.values), masks.append(f.mask), psis.append(f.scaling())
                labels.append(label), owners.append(k)
    if not labels or len(set(labels)) < 2:
        positives = sum(labels)
        raise BadInputError(
            f"training needs both positive and negative rectangles; read {positives} positive and "
            f"{len(labels) - positives} negative from {len(chosen) - skipped_images} of {len(chosen)} images "
            f"({skipped_images} unreadable: a corrupt image, point cloud or rectangle file; {skipped_nan} "
            f"rectangles with NaN corners and {featureless} without features skipped)"
        )
    return Cases(
        np.stack(vals),
        np.stack(masks),
        np.stack(psis),
        np.array(labels),
        np.array(owners),
        skipped_nan,
        skipped_images,
        featureless,
    )


def skipped_note(index: cornell.CornellIndex, cases: Cases) -> str:
    """Everything reading a Cornell directory skipped, counted, for the train and eval logs."""
    parts = [f"{cases.skipped_nan} NaN rectangles", f"{cases.skipped_images} unreadable images"]
    if cases.skipped_featureless:
        parts.append(f"{cases.skipped_featureless} rectangles without features (off the frame or no depth)")
    if index.missing:
        parts.append(f"{len(index.missing)} images lacking their point cloud or cpos file")
    if index.skipped_lines:
        parts.append(f"{index.skipped_lines} malformed lines of z.txt or backgroundMapping.txt")
    return "skipped " + ", ".join(parts)


@dataclass
class DetectorPair:
    scaler: InputScaler
    small: GraspNetwork
    large: GraspNetwork

    def save(self, path: Path, card: dict) -> Path:
        from safetensors.torch import save  # noqa: PLC0415

        tensors = {
            "scaler.mean": torch.from_numpy(self.scaler.mean),
            "scaler.channel_std": torch.from_numpy(self.scaler.channel_std),
        }
        for name, net in (("small", self.small), ("large", self.large)):
            for key, value in net.named_parameters():  # buffers (modality matrix, masks) follow from the config
                tensors[f"{name}.{key}"] = value.detach().contiguous()
        path = Path(path)
        atomic_write_bytes(path.with_suffix(".safetensors"), save(tensors))
        atomic_write_json(
            path.with_suffix(".json"),
            {
                **card,
                "format": "dlrobo-grasp-detector",
                "version": 1,
                "small": asdict(self.small.config),
                "large": asdict(self.large.config),
            },
        )
        return path.with_suffix(".safetensors")

    @classmethod
    def load(cls, path: Path) -> DetectorPair:
        from safetensors.torch import load  # noqa: PLC0415

        path = Path(path)
        if not path.with_suffix(".safetensors").is_file() or not path.with_suffix(".json").is_file():
            raise BadInputError(f"detector not found: {path.with_suffix('.safetensors')} with its .json card")
        try:
            card = json.loads(path.with_suffix(".json").read_text())
            tensors = load(path.with_suffix(".safetensors").read_bytes())
            nets = []
            for name in ("small", "large"):
                cfg = card[name]
                net = GraspNetwork(
                    tensors["scaler.mean"].numel(),
                    UNIT_MODALITY,
                    NetworkConfig(**{**cfg, "hidden": tuple(cfg["hidden"])}),
                )
                params = {k.split(".", 1)[1]: v for k, v in tensors.items() if k.startswith(name + ".")}
                missing = set(dict(net.named_parameters())) - set(params)
                if missing:
                    raise KeyError(f"{name} network lacks {sorted(missing)}")
                net.load_state_dict(params, strict=False)
                nets.append(net)
            scaler = InputScaler(tensors["scaler.mean"].numpy(), tensors["scaler.channel_std"].numpy())
        except Exception as exc:  # corrupt file, missing keys, wrong shapes
            raise BadInputError(f"detector {path} is corrupt or incompatible: {exc}") from None
        return cls(scaler, *nets)


def fingerprint(index: cornell.CornellIndex) -> str:
    h = hashlib.sha256()
    for image in index.images:
        h.update(image.cpos.read_bytes())
        h.update(image.cneg.read_bytes() if image.cneg.is_file() else b"")
    return h.hexdigest()[:16]


def train_pair(
    cases: Cases,
    regulariser: str = "group_l0_max",
    iterations: int = 200,
    seed: int = 0,
    work: Path | None = None,
    log: Callable[[str], None] = lambda _: None,
    write: bool = True,
) -> DetectorPair:
    """Pre-train and fine-tune the small, then the large network. With `work`, each finished phase's weights
    are kept there (`write`: this process writes them; under torchrun rank 0 alone), and a rerun on the same
    cases with the same settings reads the finished phases back instead of recomputing them."""
    scaler = InputScaler.fit(cases.values, cases.masks)
    x = torch.from_numpy(scaler(cases.values, cases.masks))
    psi = torch.from_numpy(cases.psi.reshape(len(cases.psi), -1))
    y = torch.from_numpy(cases.labels).float()
    digest = hashlib.sha256()
    for t in (x, psi, y):
        digest.update(t.numpy().tobytes())
    nets = []
    for name, hidden in (("small", SMALL), ("large", LARGE)):
        cfg = NetworkConfig(
            hidden=hidden,
            regulariser=regulariser,
            pretrain_iterations=iterations,
            finetune_iterations=iterations,
            seed=seed,
        )
        net = GraspNetwork(x.shape[1], UNIT_MODALITY, cfg)
        key = {"cases": digest.hexdigest(), "config": asdict(cfg), "ranks": distributed.rank_and_world()[1]}
        for phase, run, data in (("pretrain", pretrain, (x, psi)), ("finetune", finetune, (x, psi, y))):
            path = None if work is None else Path(work) / f"{name}-{phase}.safetensors"
            if path is not None and load_weights(path, net, key) is not None:
                log(f"{name} network: {phase} read back from {path}")
                continue
            run(net, *data)
            if path is not None and write:
                save_weights(path, net, key)
        nets.append(net)
    return DetectorPair(scaler, *nets)


def save_weights(path: Path, net: GraspNetwork, key: dict, extra: dict | None = None) -> None:
    """A network's parameters (atomically) with the key of what decided them and `extra` facts about them."""
    from safetensors.torch import save  # noqa: PLC0415

    tensors = {k: v.detach().contiguous() for k, v in net.named_parameters()}
    metadata = {"key": json.dumps(key, sort_keys=True), "extra": json.dumps(extra or {})}
    atomic_write_bytes(path, save(tensors, metadata=metadata))


def load_weights(path: Path, net: GraspNetwork, key: dict) -> dict | None:
    """Load what `save_weights` wrote for `key` into `net` and return its `extra`; None when the file is
    absent, was written for another key, or is corrupt (the caller then computes the network anew)."""
    from safetensors import safe_open  # noqa: PLC0415

    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            if metadata.get("key") != json.dumps(key, sort_keys=True):
                return None
            params = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is no mapping
        own = dict(net.named_parameters())
        if set(params) != set(own) or any(params[k].shape != v.shape for k, v in own.items()):
            return None  # checked first: nothing is half loaded
        net.load_state_dict(params, strict=False)
        return json.loads(metadata.get("extra", "{}"))
    except Exception:
        return None

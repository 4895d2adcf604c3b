"""A generative residual grasp network of the GR-ConvNet kind (Kumra et al. 2020; GG-CNN, Morrison et al.
2018), written here in torch: one RGB-D crop in, three maps out (grasp quality; the angle as cos 2θ and
sin 2θ; the opening), the best grasp read off the quality map's peaks.

Inputs as the papers normalise them: the depth (missing returns inpainted) minus its mean, clipped to
±1 m, and the colour scaled to [0, 1] minus its mean. The maps are drawn from the labelled rectangles as
GG-CNN draws them: quality 1 on the centre third of each positive rectangle (a third of its opening, its
whole jaw), the angle and the opening (divided by WIDTH_SCALE px) of that rectangle there. Training draws
random crops, rotations and zooms of the labelled frames; it is seeded (batch k draws from the generator
(seed, k)) and resumable (a checkpoint every CHECKPOINT_EVERY iterations). Weights are safetensors with a
JSON card, as the cascade's.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo_grasp.rectangles import GraspRectangle

WIDTH_SCALE = 150.0  # px: the opening map holds opening / WIDTH_SCALE (GG-CNN's normalisation)
CHECKPOINT_EVERY = 100
PEAK_DISTANCE = 10  # px of the network's input between two peaks read off the quality map
SHIPPED = Path(__file__).resolve().parent / "models" / "grconvnet.safetensors"


@dataclass(frozen=True)
class GRConfig:
    channels: int = 16  # of the first layer; the residual blocks have 4x as many
    blocks: int = 3
    kernel: int = 5  # of the first and last convolutions (GR-ConvNet: 9)
    input_px: int = 160  # side of the network's input
    region_px: int = 224  # side of the frame region it sees at zoom 1 (GR-ConvNet: a 224 px crop)
    region_m: float = 0.0  # that side in metres at the object's depth (set from the training frames; 0: pixels)
    jaw_ratio: float = 0.5  # a detection's jaw / opening (set from the training rectangles)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.input_px % 4 or self.input_px < 32 or self.kernel % 2 == 0:
            raise BadInputError("input_px must be a multiple of 4 (at least 32) and the kernel odd")


class _Residual(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))


def _block(conv: nn.Module, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.BatchNorm2d(channels), nn.ReLU(inplace=True))


class GRConvNet(nn.Module):
    """Encoder (three convolutions, two of stride 2), residual blocks, decoder (two transposed
    convolutions back to the input's size and one convolution), and a 1x1 head per map."""

    def __init__(self, config: GRConfig) -> None:
        super().__init__()
        c, k = config.channels, config.kernel
        self.config = config
        self.encoder = nn.Sequential(
            _block(nn.Conv2d(4, c, k, padding=k // 2, bias=False), c),
            _block(nn.Conv2d(c, 2 * c, 4, stride=2, padding=1, bias=False), 2 * c),
            _block(nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1, bias=False), 4 * c),
        )
        self.residual = nn.Sequential(*(_Residual(4 * c) for _ in range(config.blocks)))
        self.decoder = nn.Sequential(
            _block(nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, bias=False), 2 * c),
            _block(nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=1, bias=False), c),
            _block(nn.Conv2d(c, c, k, padding=k // 2, bias=False), c),
        )
        self.heads = nn.Conv2d(c, 4, 1)  # quality, cos 2θ, sin 2θ, opening

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.heads(self.decoder(self.residual(self.encoder(x))))


# --- inputs and maps ---------------------------------------------------------------------------------


def view(centre: Sequence[float], region_px: float, input_px: int, angle_rad: float = 0.0) -> np.ndarray:
    """The 2x3 affine map from frame pixels to the network's input: the square region of side `region_px`
    centred at `centre`, rotated by `angle_rad`, onto input_px x input_px."""
    s = input_px / region_px
    c, n = np.cos(angle_rad) * s, np.sin(angle_rad) * s
    rot = np.array([[c, n], [-n, c]])
    t = np.array([input_px / 2, input_px / 2]) - rot @ np.asarray(centre, float)
    return np.hstack([rot, t[:, None]])


def network_input(rgb: np.ndarray, depth_m: np.ndarray, affine: np.ndarray, input_px: int) -> np.ndarray:
    """(4, input_px, input_px) float32: depth, then red, green, blue, normalised as the papers do; the
    missing depth (NaN) inpainted in the warped view."""
    import cv2  # noqa: PLC0415

    size = (input_px, input_px)
    missing = ~np.isfinite(depth_m)
    depth = np.where(missing, 0.0, depth_m).astype(np.float32)
    d = cv2.warpAffine(depth, affine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    hole = cv2.warpAffine(missing.astype(np.uint8), affine, size, flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    if hole.any():
        if hole.all():
            raise BadInputError("no valid depth in the region the grasp network looks at")
        d = cv2.inpaint(d, hole, 3, cv2.INPAINT_NS)
    colour = cv2.warpAffine(rgb, affine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    colour = colour.astype(np.float32) / 255.0
    out = np.empty((4, input_px, input_px), np.float32)
    out[0] = np.clip(d - d.mean(), -1.0, 1.0)
    out[1:] = (colour - colour.mean()).transpose(2, 0, 1)
    return out


def transform(rect: GraspRectangle, affine: np.ndarray) -> GraspRectangle:
    return GraspRectangle(rect.corners @ affine[:, :2].T + affine[:, 2])


def grasp_maps(positives: Sequence[GraspRectangle], input_px: int) -> np.ndarray:
    """(4, n, n) float32 targets: quality, cos 2θ, sin 2θ and opening / WIDTH_SCALE, drawn on the centre
    third of each positive rectangle (given in the network's input pixels); later rectangles overwrite."""
    import cv2  # noqa: PLC0415

    maps = np.zeros((4, input_px, input_px), np.float32)
    for r in positives:
        x, y = r.center
        centre = GraspRectangle.from_center(x, y, r.angle, r.opening / 3, r.jaw)
        mask = np.zeros((input_px, input_px), np.uint8)
        cv2.fillPoly(mask, [np.round(centre.corners).astype(np.int32)], 1)
        on = mask.astype(bool)
        maps[0][on] = 1.0
        maps[1][on] = np.cos(2 * r.angle)
        maps[2][on] = np.sin(2 * r.angle)
        maps[3][on] = min(r.opening, WIDTH_SCALE) / WIDTH_SCALE
    return maps


# --- the trained model -------------------------------------------------------------------------------


@dataclass
class GraspMaps:
    quality: np.ndarray  # (n, n) in the network's input pixels, smoothed
    angle: np.ndarray  # rad, the opening axis's direction in the input (= in the frame: no rotation)
    opening: np.ndarray  # px of the input
    affine: np.ndarray  # frame -> input


class GRModel:
    """A trained network with its card; `maps` and `grasps` run it on one frame."""

    def __init__(self, net: GRConvNet, card: dict) -> None:
        self.net = net.eval()
        self.card = card
        self.config = net.config
        self._fast: nn.Module | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network's maps, batch-norm folded into the convolutions and channels last (the same maps to
        about 1e-6, in about 60% of the time on 2 cores: `dlrobo grasp bench --detector grconvnet`)."""
        if self._fast is None:
            with warnings.catch_warnings():  # the module's import warns of torch.jit's deprecation
                warnings.simplefilter("ignore", DeprecationWarning)
                from torch.fx.experimental.optimization import fuse  # noqa: PLC0415

            self._fast = fuse(self.net).to(memory_format=torch.channels_last)
        with torch.no_grad():
            return self._fast(x.contiguous(memory_format=torch.channels_last))

    def region(self, mask: np.ndarray | None, depth_m: np.ndarray, focal_px: float | None = None):
        """Centre and side (frame px) of the region to look at: the object's box centre; region_m metres at
        the object's depth where the model knows it and the focal length is given (so a camera farther
        away than the training one's sees the object at the size it was trained on), else region_px;
        never smaller than the object's box."""
        h, w = depth_m.shape
        if mask is None or not mask.any():
            return np.array([w / 2, h / 2]), float(self.config.region_px)
        ys, xs = np.nonzero(mask)
        side = float(self.config.region_px)
        if self.config.region_m > 0 and focal_px:
            z = depth_m[mask]
            z = z[np.isfinite(z)]
            if z.size:
                side = self.config.region_m * focal_px / float(np.median(z))
        fit = max(xs.max() - xs.min(), ys.max() - ys.min()) * 1.25
        return np.array([(xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2]), max(side, float(fit))

    def maps(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None = None,
             focal_px: float | None = None) -> GraspMaps:  # fmt: skip
        import cv2  # noqa: PLC0415

        n = self.config.input_px
        centre, side = self.region(mask, depth_m, focal_px)
        affine = view(centre, side, n)
        out = self.forward(torch.from_numpy(network_input(rgb, depth_m, affine, n))[None])[0].numpy()
        blur = lambda m, s: cv2.GaussianBlur(m, (0, 0), s)  # noqa: E731  (GR-ConvNet's post-processing)
        quality = blur(out[0], 2.0)
        angle = (0.5 * np.arctan2(blur(out[2], 2.0), blur(out[1], 2.0))) % np.pi
        return GraspMaps(quality, angle, blur(out[3], 1.0) * WIDTH_SCALE, affine)

    def grasps(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None = None, top: int = 5,
               opening_px: tuple[float, float] | None = None,
               focal_px: float | None = None) -> tuple[list[GraspRectangle], np.ndarray]:  # fmt: skip
        """Up to `top` rectangles (frame px) at the quality map's highest local maxima, best first, and
        their quality; peaks off the object's mask (dilated) are left out; openings clipped to
        `opening_px` (the gripper's range in the frame's pixels)."""
        import cv2  # noqa: PLC0415

        m = self.maps(rgb, depth_m, mask, focal_px)
        n = self.config.input_px
        q = m.quality
        k = 2 * PEAK_DISTANCE + 1
        peaks = (q >= cv2.dilate(q, np.ones((k, k), np.uint8))) & (q > 0)
        if mask is not None and mask.any():
            seen = cv2.warpAffine(mask.astype(np.uint8), m.affine, (n, n), flags=cv2.INTER_NEAREST)
            peaks &= cv2.dilate(seen, np.ones((5, 5), np.uint8)).astype(bool)
        ys, xs = np.nonzero(peaks)
        if xs.size == 0:  # no peak on the object: the map's maximum
            ys, xs = (np.array([v]) for v in np.unravel_index(int(np.argmax(q)), q.shape))
        order = np.argsort(-q[ys, xs], kind="stable")[:top]
        inverse = cv2.invertAffineTransform(m.affine)
        scale = float(np.hypot(*m.affine[0, :2]))  # input px per frame px
        rects, scores = [], []
        for j in order:
            y, x = int(ys[j]), int(xs[j])
            cx, cy = inverse @ np.array([x + 0.5, y + 0.5, 1.0])
            opening = float(m.opening[y, x]) / scale
            if opening_px is not None:
                opening = float(np.clip(opening, *opening_px))
            opening = max(opening, 1.0)
            rects.append(GraspRectangle.from_center(cx, cy, float(m.angle[y, x]), opening,
                                                    opening * self.config.jaw_ratio))  # fmt: skip
            scores.append(float(np.clip(q[y, x], 0.0, 1.0)))
        return rects, np.array(scores)

    def save(self, path: Path, card: dict | None = None) -> Path:
        from safetensors.torch import save  # noqa: PLC0415

        path = Path(path).with_suffix(".safetensors")
        tensors = {k: v.detach().contiguous() for k, v in self.net.state_dict().items()}
        atomic_write_bytes(path, save(tensors))
        atomic_write_json(path.with_suffix(".json"), {**self.card, **(card or {}), "config": asdict(self.config)})
        return path

    @classmethod
    def load(cls, path: Path) -> GRModel:
        from safetensors.torch import load  # noqa: PLC0415

        path = Path(path).with_suffix(".safetensors")
        if not path.is_file() or not path.with_suffix(".json").is_file():
            raise BadInputError(f"grasp network not found: {path} with its .json card")
        try:
            card = json.loads(path.with_suffix(".json").read_text())
            net = GRConvNet(GRConfig(**card["config"]))
            net.load_state_dict(load(path.read_bytes()))
        except (ValueError, KeyError, TypeError, RuntimeError, OSError) as exc:
            raise BadInputError(
                f"{path}: not a grasp network of this kind ({type(exc).__name__}: {exc})"[:300]
            ) from None
        return cls(net, card)


# --- training ----------------------------------------------------------------------------------------


@dataclass
class LabelledFrame:
    rgb: np.ndarray
    depth: np.ndarray
    positives: list[GraspRectangle]
    focal_px: float = 580.0  # the datasets' Kinect at 640 px (dlrobo_grasp.training.FOCAL_PX)


def metric_region(frames: Sequence[LabelledFrame], region_px: float) -> float:
    """region_px in metres at the median depth of the frames' positive rectangles' centres."""
    depths = []
    for f in frames:
        for r in f.positives:
            x, y = (int(v) for v in np.clip(np.round(r.center), 0, np.array(f.depth.shape[::-1]) - 1))
            if np.isfinite(f.depth[y, x]):
                depths.append(f.depth[y, x] / f.focal_px)
    return float(region_px * np.median(depths)) if depths else 0.0


def labelled_frames(index, images: Sequence[int] | None = None) -> tuple[list[LabelledFrame], int]:
    """The frames (colour, depth, positive rectangles) of `images` of a dataset index (all by default), and
    how many were skipped (unreadable, or no positive rectangle)."""
    from dlrobo_grasp.training import labelled_images  # noqa: PLC0415

    frames, skipped = [], 0
    for _, rgb, depth, positives in labelled_images(index, images):
        if rgb is None:
            skipped += 1
        else:
            frames.append(LabelledFrame(rgb, depth, positives))
    return frames, skipped


def _sample(frame: LabelledFrame, config: GRConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One augmented (input, maps) pair: a region around the positives' centre, shifted, rotated, zoomed."""
    corners = np.concatenate([r.corners for r in frame.positives])
    centre = (corners.min(axis=0) + corners.max(axis=0)) / 2 + rng.uniform(-25, 25, 2)
    side = float(config.region_px)
    if config.region_m > 0:  # the same metric size at every frame's depth (viewpoints that vary)
        depth = metric_region([frame], 1.0)
        side = config.region_m / depth if depth > 0 else side
    side = max(side, float(np.ptp(corners, axis=0).max()) * 1.25) / rng.uniform(0.8, 1.25)
    affine = view(centre, side, config.input_px, float(rng.uniform(0, 2 * np.pi)))
    x = network_input(frame.rgb, frame.depth, affine, config.input_px)
    return x, grasp_maps([transform(r, affine) for r in frame.positives], config.input_px)


def _loss(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return sum(F.smooth_l1_loss(out[:, k], target[:, k]) for k in range(4))


def train(frames: list[LabelledFrame], config: GRConfig, iterations: int, batch: int = 8,
          work: Path | None = None, log: Callable[[str], None] = print, lr: float = 1e-3) -> GRModel:  # fmt: skip
    """Adam on smooth-L1 losses of the four maps. With `work`, a checkpoint is kept there every
    CHECKPOINT_EVERY iterations and a rerun with the same settings resumes from it."""
    from safetensors.torch import load, save  # noqa: PLC0415

    frames = [f for f in frames if f.positives]
    if not frames:
        raise BadInputError("no labelled frame with a positive rectangle to train the grasp network on")
    ratio = float(np.median([r.jaw / max(r.opening, 1e-6) for f in frames for r in f.positives]))
    config = GRConfig(**{**asdict(config), "jaw_ratio": round(ratio, 4),
                         "region_m": round(metric_region(frames, config.region_px), 4)})  # fmt: skip
    torch.manual_seed(config.seed)
    net = GRConvNet(config)
    optimiser = torch.optim.Adam(net.parameters(), lr=lr)
    key = {"config": asdict(config), "iterations": iterations, "batch": batch, "lr": lr, "frames": len(frames)}
    start_it = 0
    checkpoint = None if work is None else Path(work) / "grconvnet-checkpoint.safetensors"
    if checkpoint is not None and checkpoint.is_file() and checkpoint.with_suffix(".json").is_file():
        try:
            meta = json.loads(checkpoint.with_suffix(".json").read_text())
            if meta.get("key") == key:
                tensors = load(checkpoint.read_bytes())
                net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
                optimiser.load_state_dict(meta["optimiser"] | {"state": _optimiser_state(tensors)})
                start_it = int(meta["iteration"])
                log(f"grasp network: resumed at iteration {start_it} from {checkpoint}")
        except (ValueError, KeyError, RuntimeError, OSError) as exc:
            log(f"grasp network: checkpoint {checkpoint} unreadable ({type(exc).__name__}), starting over")
            start_it = 0
    net.train()
    started, recent = time.perf_counter(), []
    for it in range(start_it, iterations):
        rng = np.random.default_rng([config.seed, it])
        picks = rng.integers(len(frames), size=batch)
        xs, ys = zip(*(_sample(frames[int(k)], config, rng) for k in picks), strict=True)
        out = net(torch.from_numpy(np.stack(xs)))
        loss = _loss(out, torch.from_numpy(np.stack(ys)))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        recent.append(loss.item())
        done = it + 1
        if done % CHECKPOINT_EVERY == 0 or done == iterations:
            log(f"grasp network: iteration {done}/{iterations}, loss {np.mean(recent):.4f} "
                f"({time.perf_counter() - started:.0f} s)")  # fmt: skip
            recent = []
            if checkpoint is not None and done < iterations:
                state = optimiser.state_dict()
                tensors = {f"net.{k}": v.detach().contiguous() for k, v in net.state_dict().items()}
                for pid, s in state["state"].items():
                    for name, value in s.items():
                        tensors[f"opt.{pid}.{name}"] = torch.as_tensor(value).contiguous()
                atomic_write_bytes(checkpoint, save(tensors))
                meta = {"key": key, "iteration": done, "optimiser": {"param_groups": state["param_groups"]}}
                atomic_write_json(checkpoint.with_suffix(".json"), meta)
    card = {"iterations": iterations, "batch": batch, "lr": lr, "frames": len(frames),
            "train_seconds": round(time.perf_counter() - started, 1)}  # fmt: skip
    return GRModel(net, card)


def _optimiser_state(tensors: dict[str, torch.Tensor]) -> dict[int, dict[str, torch.Tensor]]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    return state

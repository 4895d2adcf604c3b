"""Three-phase learning of DeepMPC (sec. 3.5), resumable through per-phase checkpoints, and the model file.

`prepare` turns the train / validation / test cuts into scaled tensors: windows (for phase 3 and every
rollout), and block pairs of whole training cuts (phases 1 and 2). `train_deepmpc` runs the phases,
writing `<work>/phase{1,2,3}.safetensors` atomically after each, so a killed run resumes at the first
missing phase. The model file is safetensors (weights with the input scaling folded in, eq. sec. 3.6)
plus a JSON card (config, scaling, data fingerprint, metrics, command).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dlrobo import distributed
from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json
from dlrobo_cut.collect import RATE_HZ
from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, B, Cut, Scaling, chain, split, to_blocks, windows
from dlrobo_cut.model import DeepMPC, lbfgs, rollout_loss, weight_decay

FORMAT, VERSION = "dlrobo-deepmpc", 1
DECAY, SPARSITY = 1e-4, 0.05


@dataclass
class Tensors:
    v: torch.Tensor  # (W, K, 60) scaled visible blocks
    u: torch.Tensor  # (W, K, 30) scaled force blocks
    target: torch.Tensor  # (W, FUTURE, 30) scaled relative future positions
    anchor: np.ndarray  # (W, K, 3) absolute anchor of each block (m)
    position: np.ndarray  # (W, 130, 3) absolute positions (m)
    force: np.ndarray  # (W, 130, 3) forces (N)
    owner: np.ndarray  # (W,) index of the cut


@dataclass
class Prepared:
    scaling: Scaling
    train: Tensors
    val: Tensors
    test: Tensors
    pairs: tuple[torch.Tensor, ...]  # (v_prev, v_cur, u_next, x_next) over the training cuts' blocks
    split: tuple[list[Cut], list[Cut], list[Cut]]
    fingerprint: str


def fingerprint(cuts: list[Cut]) -> str:
    h = hashlib.sha256()
    for cut in sorted(cuts, key=lambda c: c.index):
        h.update(np.ascontiguousarray(cut.position, dtype=np.float32).tobytes())
        h.update(np.ascontiguousarray(cut.force, dtype=np.float32).tobytes())
    return h.hexdigest()[:16]


def scaled(rel: np.ndarray, forces: np.ndarray, scaling: Scaling) -> tuple[torch.Tensor, torch.Tensor]:
    xs = rel / scaling.vector("position")
    us = forces / scaling.vector("force")
    v = torch.from_numpy(np.concatenate([xs, us], axis=-1)).float()
    return v, torch.from_numpy(us).float()


def _tensors(cuts: list[Cut], scaling: Scaling, stride: int) -> Tensors:
    position, force, owner = windows(cuts, stride)
    rel, forces, anchor = to_blocks(position, force)
    v, u = scaled(rel, forces, scaling)
    target = v[:, PAST_BLOCKS : PAST_BLOCKS + FUTURE_BLOCKS, : 3 * B].clone()
    return Tensors(v, u, target, anchor, position, force, owner)


def prepare(cuts: list[Cut], seed: int = 0, train_stride: int = 3, test_stride: int = 5) -> Prepared:
    parts = split(cuts, seed)
    if min(len(p) for p in parts) == 0:
        raise BadInputError(f"too few cuts to split 70/10/20 per material ({len(cuts)} usable)")
    pair_blocks = [to_blocks(c.position[None, : len(c.position) // B * B], c.force[None, : len(c.force) // B * B])
                   for c in parts[0]]  # fmt: skip
    scaling = Scaling.fit(
        np.concatenate([r[0][0] for r in pair_blocks]), np.concatenate([r[1][0] for r in pair_blocks])
    )
    vs = [scaled(r[0][0], r[1][0], scaling) for r in pair_blocks]
    pairs = (
        torch.cat([v[:-2] for v, _ in vs]),
        torch.cat([v[1:-1] for v, _ in vs]),
        torch.cat([u[2:] for _, u in vs]),
        torch.cat([v[2:, : 3 * B] for v, _ in vs]),
    )
    strides = (train_stride, test_stride, test_stride)
    train, val, test = (_tensors(p, scaling, s) for p, s in zip(parts, strides, strict=True))
    if min(len(t.v) for t in (train, val, test)) == 0:
        raise BadInputError(f"too few prediction windows in some split ({len(cuts)} usable cuts)")
    return Prepared(
        scaling,
        train,
        val,
        test,
        pairs,
        parts,
        fingerprint(cuts),
    )


def absolute(pred_scaled: np.ndarray, data: Prepared, part: Tensors) -> np.ndarray:
    """(W, FUTURE*B, 3) absolute positions (m) of scaled relative block predictions, chained."""
    return chain(pred_scaled * data.scaling.vector("position"), part.anchor[:, PAST_BLOCKS])


def errors_mm(predicted: np.ndarray, part: Tensors) -> np.ndarray:
    """(W, FUTURE*B) L2 distance in mm between predicted and true future positions."""
    truth = part.position[:, (PAST_BLOCKS + 1) * B : (PAST_BLOCKS + 1 + FUTURE_BLOCKS) * B]
    return np.linalg.norm(predicted - truth, axis=-1) * 1000.0


def _save_state(path: Path, model: torch.nn.Module, extra: dict | None = None) -> None:
    from safetensors.torch import save  # noqa: PLC0415

    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    atomic_write_bytes(path, save(tensors, metadata={"extra": json.dumps(extra or {})}))


def _load_state(path: Path, model: torch.nn.Module, key: dict | None = None) -> dict | None:
    """The metadata saved with a checkpoint, its weights loaded into `model`; with `key`, None (and the
    model untouched) when the checkpoint was trained with other settings (its extra's "key")."""
    from safetensors import safe_open  # noqa: PLC0415
    from safetensors.torch import load  # noqa: PLC0415

    try:
        with safe_open(str(path), "pt") as fh:
            extra = json.loads((fh.metadata() or {}).get("extra", "{}"))
        if key is not None and extra.get("key") != key:
            return None
        model.load_state_dict(load(path.read_bytes()))
        return extra
    except Exception as exc:  # corrupt or incompatible checkpoint
        raise BadInputError(f"checkpoint {path} is corrupt or incompatible: {exc}") from None


def resume_or_train(ckpt: Path, model: torch.nn.Module, key: dict, train: Callable[[], dict], log, name: str) -> dict:
    """Read `model` back from `ckpt` when it was trained with these settings (`key`: data fingerprint,
    iterations, seed); else train it and write the checkpoint atomically. Returns the fit's metrics."""
    if ckpt.exists():
        done = _load_state(ckpt, model, key)
        if done is not None:
            log(f"{name}: resumed from {ckpt}")
            return done
        log(f"{name}: {ckpt} was trained with other settings; training again")
    result = {**train(), "key": key}
    if distributed.is_main():  # under torchrun every rank holds the same weights; one writes them
        _save_state(ckpt, model, result)
    return result


def train_rollout(model: torch.nn.Module, data: Prepared, iterations: int, log: Callable[[str], None]) -> dict:
    """Phase 3 (and the recurrent baselines): the horizon's chained error; the iterate with the lowest mean
    validation error at the horizon's end (mm, the benchmark's metric) is kept, and that error's curve
    over the iterations is returned with the fit."""
    params = [p for n, p in model.named_parameters() if not n.startswith("D_")]
    val = data.val
    share, (v, u, target) = distributed.share(data.train.v, data.train.u, data.train.target)

    def objective():
        return rollout_loss(model, v, u, target) + DECAY * weight_decay(model, ("D_",))

    def validate():
        with torch.no_grad():
            return float(errors_mm(absolute(model(val.v, val.u).numpy(), data, val), val)[:, -1].mean())

    fit = lbfgs(
        params,
        objective,
        iterations,
        validate=validate,
        on_progress=lambda i, loss: log(f"  iteration {i}: objective {loss:.4f}"),
        state_of=model.state_dict,
        restore=model.load_state_dict,
        share=share,
    )
    return {
        "iterations": fit.iterations,
        "train_objective": fit.train_loss,
        "val_error_mm": fit.val_loss,
        "val_curve_mm": [[i, round(v, 4)] for i, v in fit.val_curve],
    }


def train_deepmpc(
    data: Prepared,
    work: Path,
    iterations: tuple[int, int, int] = (200, 200, 200),
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> tuple[DeepMPC, DeepMPC, dict]:
    """Phases 1-3; returns (the recurrent model, its non-recurrent phase-2 self, per-phase metrics)."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    model = DeepMPC()
    metrics: dict = {}
    share, (v_prev, v_cur, u_next, x_next) = distributed.share(*data.pairs)  # all of them unless torchrun
    progress = lambda i, loss: log(f"  iteration {i}: objective {loss:.4f}")  # noqa: E731

    def pretrain(which: int) -> dict:
        if which == 1:  # eq. 3.10 on the TRU's non-recurrent weights and the decoder
            params = [p for n, p in model.named_parameters() if n.startswith(("W_lc", "W_lp", "W_lo", "D_"))]

            def objective():
                return model.reconstruction_loss(v_prev, v_cur, SPARSITY) + DECAY * weight_decay(model)
        else:  # eq. 3.14, W_ll held at zero
            params = [p for n, p in model.named_parameters() if not n.startswith(("D_", "W_ll"))]

            def objective():
                return model.one_step_loss(v_prev, v_cur, u_next, x_next) + DECAY * weight_decay(model, ("D_",))

        fit = lbfgs(params, objective, iterations[which - 1], on_progress=progress, share=share)
        return {"iterations": fit.iterations, "objective": fit.train_loss}

    names = {1: "unsupervised TRU pre-training", 2: "one-step prediction", 3: "warm-latent recurrent training"}
    for phase in (1, 2, 3):
        # a phase's key names every phase up to it, so changing phase 1 retrains all three
        key = {"data": data.fingerprint, "seed": seed, "iterations": list(iterations[:phase])}

        def fit(phase=phase):
            log(f"phase {phase}: {names[phase]}")
            return pretrain(phase) if phase < 3 else train_rollout(model, data, iterations[2], log)

        metrics[f"phase{phase}"] = resume_or_train(work / f"phase{phase}.safetensors", model, key, fit, log,
                                                   f"phase {phase}")  # fmt: skip
        if phase == 2:
            nonrecurrent = _clone(model, recurrent=False)
    return model, nonrecurrent, metrics


def _clone(model: DeepMPC, recurrent: bool) -> DeepMPC:
    twin = DeepMPC(**model.sizes, recurrent=recurrent)
    twin.load_state_dict(model.state_dict())
    return twin


def save_model(path: Path, model: DeepMPC, scaling: Scaling, card: dict) -> Path:
    """Weights with the per-channel input scaling folded into the input layers (sec. 3.6): the saved
    model takes unscaled relative positions (m) and forces (N) and predicts metres."""
    from safetensors.torch import save  # noqa: PLC0415

    inv_v = torch.from_numpy(1.0 / np.concatenate([scaling.vector("position"), scaling.vector("force")])).float()
    inv_u = torch.from_numpy(1.0 / scaling.vector("force")).float()
    out_scale = torch.from_numpy(scaling.vector("position")).float()
    state = {k: v.detach().clone() for k, v in model.state_dict().items() if not k.startswith("D_")}
    for key in ("W_c.weight", "W_lc.weight", "W_lp.weight"):
        state[key] = state[key] * inv_v[None, :]
    state["W_f.weight"] = state["W_f.weight"] * inv_u[None, :]
    state["W_o.weight"] = state["W_o.weight"] * out_scale[:, None]
    path = Path(path).with_suffix(".safetensors")
    atomic_write_bytes(path, save({k: v.contiguous() for k, v in state.items()}))
    atomic_write_json(
        path.with_suffix(".json"),
        {**card, "format": FORMAT, "version": VERSION, "sizes": model.sizes, "rate_hz": RATE_HZ, "block": B,
         "past_blocks": PAST_BLOCKS, "future_blocks": FUTURE_BLOCKS, "scaling": scaling.to_dict(),
         "units": "inputs: positions relative to the previous block's last (m), forces (N); outputs: m"},
    )  # fmt: skip
    return path


def load_card(path: Path) -> dict:
    """A saved model's JSON card alone (no torch): what the model expects of its inputs."""
    path = Path(path).with_suffix(".safetensors")
    card_path = path.with_suffix(".json")
    if not path.is_file() or not card_path.is_file():
        raise BadInputError(f"model not found: {path} with its .json card")
    try:
        card = json.loads(card_path.read_text())
        if not isinstance(card, dict) or card.get("format") != FORMAT:
            raise ValueError(f"format {card.get('format') if isinstance(card, dict) else None!r} is not {FORMAT}")
    except (ValueError, UnicodeDecodeError) as exc:
        raise BadInputError(f"model {path} is corrupt or incompatible: {exc}") from None
    return card


def load_model(path: Path) -> tuple[DeepMPC, dict]:
    """A saved model (scaling folded in: it takes metres and newtons) and its card."""
    from safetensors.torch import load  # noqa: PLC0415

    card = load_card(path)
    path = Path(path).with_suffix(".safetensors")
    try:
        model = DeepMPC(**card["sizes"])
        state = load(path.read_bytes())
        missing = [k for k in model.state_dict() if not k.startswith("D_") and k not in state]
        if missing:
            raise KeyError(f"missing {missing}")
        model.load_state_dict(state, strict=False)
    except Exception as exc:  # corrupt file, wrong shapes, missing keys
        raise BadInputError(f"model {path} is corrupt or incompatible: {exc}") from None
    return model.eval(), card

"""Scoring every candidate of a frame at once, with the same numbers as the per-rectangle definition.

Candidates sharing an angle and a lattice step (dlrobo_grasp.features) share one rotated, rescaled
lattice image, sampled once; those that also share a centre share one 24x24 window (they differ only
in their jaw band). The first layer is linear in the window's pixels once the per-patch quantities
are factored out, so for window w and unit j, with W' = W1 / (channel deviation) and K = W' * (feature
mean) (the input scaler folded into the weights):

  a_j = psi_d [ (S_rows(W'_d . m_d (d - d0)) - (mu - d0) S_rows(W'_d . m_d)) / sigma - S_rows(K_d . m_d) ]
      + psi_c S_rows(W'_c . x_c - K_c . m_c) + psi_n S_rows(W'_n . x_n - K_n . m_n) + b_j

where S_rows sums the rows of the candidate's jaw band. Each term is computed once per window as a row
by row product with the weights (one batched matrix product per term), cumulated over rows, and read
off per candidate; the depth mean mu, deviation sigma and the visible fractions behind psi come from
row sums of the masks the same way. d0 is a per-frame depth offset that keeps float32 sums exact.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
import torch

from dlrobo_grasp.features import (
    MIN_DEPTH_STD_MM,
    MIN_VISIBLE_FRACTION,
    PATCH,
    Frame,
    bands,
    features_at,
    lattice_centre,
    lattice_normals,
    sample_lattice,
)
from dlrobo_grasp.network import GraspNetwork

HALF = PATCH // 2
AREA = PATCH * PATCH


#: planes sampled on a lattice: 0 d, 1 valid, 2-4 Y U V, 5 inside, 6-8 normals, 9 normal_mask, 10 d^2;
#: which of them each first-layer term multiplies; each term also carries plain row sums of some of its
#: planes (the band statistics), as extra output columns
TERMS = {"depth": (0, 10), "depth_mask": (1,), "colour": (2, 3, 4, 5), "normals": (6, 7, 8, 9)}
SUMMED = {"depth": (0, 1), "depth_mask": (0,), "colour": (3,), "normals": (3,)}  # image positions in the term


def _kernels(net: GraspNetwork, scaler) -> dict[str, torch.Tensor]:
    """Per term, the right-hand side of the row products: (24 rows, 24 cols * images, outputs)."""
    w = (net.w1 * net.w1_mask).detach()  # (7*24*24, k)
    k = w.shape[1]
    std = torch.from_numpy(np.repeat(scaler.channel_std, AREA))
    ws = (w / std[:, None]).reshape(7, PATCH, PATCH, k)  # W'
    mk = ws * torch.from_numpy(scaler.mean).reshape(7, PATCH, PATCH, 1)  # K = W' * mean
    per_term = {  # (images, r, c, outputs)
        "depth": torch.stack([ws[0], torch.zeros_like(ws[0])]),  # d (and d^2, for its sum only)
        "depth_mask": torch.cat([ws[0], mk[0]], dim=-1)[None],  # one image, W'_d and K_d
        "colour": torch.cat([ws[1:4], -mk[1:4].sum(0, keepdim=True)]),
        "normals": torch.cat([ws[4:7], -mk[4:7].sum(0, keepdim=True)]),
    }
    out = {}
    for name, kern in per_term.items():
        ones = torch.zeros(*kern.shape[:3], len(SUMMED[name]))
        for col, image in enumerate(SUMMED[name]):
            ones[image, ..., col] = 1.0
        kern = torch.cat([kern, ones], dim=-1)
        i, r, c, n = kern.shape
        out[name] = kern.permute(1, 2, 0, 3).reshape(r, c * i, n).contiguous()  # rows of the lhs: (c, image)
    return out


def _windows(planes: torch.Tensor, ys: np.ndarray, xs: np.ndarray, which: tuple[int, ...]) -> torch.Tensor:
    """The windows of the planes `which`, gathered straight into the row-product layout (24, Kw, 24 * i)."""
    _, height, width = planes.shape
    sub = planes[list(which)].reshape(len(which), -1).T.contiguous()  # (H*W, i)
    r = np.arange(PATCH)
    flat = (ys[None, :, None] + r[:, None, None]) * width + xs[None, :, None] + r[None, None, :]  # (r, Kw, c)
    picked = sub.index_select(0, torch.from_numpy(flat.reshape(-1)))
    return picked.reshape(PATCH, len(ys), PATCH * len(which))


def _band_sums(lhs: torch.Tensor, rhs: torch.Tensor, window_of, y0, h) -> torch.Tensor:
    """Sums over each candidate's band rows of the per-row products of its window: (K, outputs)."""
    per_row = torch.bmm(lhs, rhs)  # (r, Kw, outputs)
    cum = torch.cat([torch.zeros_like(per_row[:1]), torch.cumsum(per_row, dim=0)])  # (25, Kw, outputs)
    return cum[y0 + h, window_of] - cum[y0, window_of]


@dataclass
class Group:
    """The candidates of one (angle, lattice step): their shared lattice planes and windows."""

    members: np.ndarray  # indices into the frame's rows
    planes: torch.Tensor  # (11, H, W) the planes above (depth offset by d0)
    ys: np.ndarray  # (Kw,) window origins in the planes
    xs: np.ndarray
    window_of: np.ndarray  # (K,) each candidate's window
    y0: np.ndarray  # (K,) its band rows y0 .. y0 + h
    h: np.ndarray


def groups(frame: Frame, rows: np.ndarray) -> Iterator[Group]:
    """The frame's candidate rows (cx, cy, angle, opening, jaw), opening >= jaw, grouped by lattice."""
    rows = np.asarray(rows, np.float64)
    finite = frame.depth_mm[np.isfinite(frame.depth_mm)]
    d0 = np.float32(np.median(finite) if finite.size else 0.0)
    steps = np.maximum(rows[:, 3], rows[:, 4]) / PATCH  # lattice_step, vectorised
    keys, group_of = np.unique(np.stack([rows[:, 2], steps], 1), axis=0, return_inverse=True)
    group_of = group_of.ravel()
    for g, (angle, step) in enumerate(keys):
        members = np.flatnonzero(group_of == g)
        sub = rows[members]
        box = bands(sub[:, 3], sub[:, 4])
        if np.any(box[:, 1] != PATCH):
            raise ValueError("the fast path needs opening >= jaw")
        a_c, b_c = lattice_centre(sub[:, 0], sub[:, 1], angle, step)
        centres, window_of = np.unique(np.stack([a_c, b_c], 1), axis=0, return_inverse=True)
        a0, b0 = int(centres[:, 0].min()) - HALF - 1, int(centres[:, 1].min()) - HALF - 1
        width = int(centres[:, 0].max()) - a0 + HALF + 1
        height = int(centres[:, 1].max()) - b0 + HALF + 1
        yuv, depth = sample_lattice(frame, angle, step, a0, b0, width, height)
        normals, normal_ok = lattice_normals(depth, step, frame.focal_px)
        yuv, depth = yuv[1:-1, 1:-1], depth[1:-1, 1:-1]
        inside = np.isfinite(yuv).all(axis=2)
        valid = np.isfinite(depth) & inside
        normal_mask = normal_ok & valid
        d = np.where(valid, depth - d0, 0.0).astype(np.float32)
        planes = np.concatenate(
            [
                d[None],
                valid[None],
                np.where(inside[..., None], np.nan_to_num(yuv), 0.0).transpose(2, 0, 1),
                inside[None],
                np.where(normal_mask, normals, 0.0),
                normal_mask[None],
                (d * d)[None],
            ]
        ).astype(np.float32)
        yield Group(
            members,
            torch.from_numpy(planes),
            centres[:, 1] - HALF - (b0 + 1),
            centres[:, 0] - HALF - (a0 + 1),
            window_of.ravel(),
            box[:, 2],
            box[:, 3],
        )


def _group_pre(g: Group, kernels: dict, k: int, mask_scaling: bool) -> torch.Tensor:
    """(len(g.members), k) first-layer pre-activations (without the bias) of one group's candidates."""
    window_of, y0, h = g.window_of, g.y0, g.h
    sums = {
        name: _band_sums(_windows(g.planes, g.ys, g.xs, which), kernels[name], window_of, y0, h)
        for name, which in TERMS.items()
    }
    n_d = sums["depth_mask"][:, 2 * k].double().numpy()
    sum_d, sum_d2 = (sums["depth"][:, k + j].double().numpy() for j in (0, 1))
    mu = np.where(n_d > 0, sum_d / np.maximum(n_d, 1), 0.0)
    var = np.where(n_d > 0, sum_d2 / np.maximum(n_d, 1) - mu**2, 0.0)
    sigma = np.maximum(np.sqrt(np.maximum(var, 0.0)), MIN_DEPTH_STD_MM)
    seen = np.stack([n_d, sums["colour"][:, k].numpy(), sums["normals"][:, k].numpy()], 1)  # visible pixels
    psi = 1.0 / np.maximum(seen / AREA, MIN_VISIBLE_FRACTION) if mask_scaling else np.ones_like(seen)

    def col(a):
        return torch.from_numpy(np.asarray(a, np.float32))[:, None]

    masked = sums["depth_mask"]
    depth_term = (sums["depth"][:, :k] - col(mu) * masked[:, :k]) / col(sigma) - masked[:, k : 2 * k]
    depth_term = torch.where(col(n_d) > 0, depth_term, torch.zeros_like(depth_term))
    return (
        col(psi[:, 0]) * depth_term + col(psi[:, 1]) * sums["colour"][:, :k] + col(psi[:, 2]) * sums["normals"][:, :k]
    )


def _subgroup(g: Group, keep: np.ndarray) -> Group:
    """The candidates `keep` (positions in g.members) of a group, with only the windows they use."""
    used, window_of = np.unique(g.window_of[keep], return_inverse=True)
    return Group(g.members[keep], g.planes, g.ys[used], g.xs[used], window_of.ravel(), g.y0[keep], g.h[keep])


def first_layer(
    net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, mask_scaling: bool = True, cached=None
) -> torch.Tensor:
    """(K, k1) first-layer pre-activations of candidate rows (cx, cy, angle, opening, jaw), opening >= jaw;
    without `mask_scaling` psi is 1 (the ablation of Table 2.3). `cached`: the frame's groups, if known."""
    kernels, k = _kernels(net, scaler), net.w1.shape[1]
    out = torch.zeros(len(rows), k)
    for g in cached if cached is not None else groups(frame, rows):
        out[torch.from_numpy(g.members)] = _group_pre(g, kernels, k, mask_scaling)
    return out + net.b1.detach()


def _head(net: GraspNetwork, pre: torch.Tensor) -> np.ndarray:
    h2 = torch.sigmoid(torch.sigmoid(pre) @ net.w2 + net.b2)
    return torch.sigmoid(h2 @ net.w3 + net.b3).numpy()


def score_two_stage(
    small: GraspNetwork, large: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, top: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first-pass probabilities of all rows, the top rows' indices, their large-network probabilities):
    the lattice planes are sampled once and serve both passes."""
    with torch.no_grad():
        cached = list(groups(frame, rows))
        first = _head(small, first_layer(small, scaler, frame, rows, cached=cached))
        keep = np.argsort(-first, kind="stable")[:top]
        chosen = np.zeros(len(rows), bool)
        chosen[keep] = True
        position = np.full(len(rows), -1)
        position[keep] = np.arange(len(keep))
        subgroups = []
        for g in cached:
            inside = np.flatnonzero(chosen[g.members])
            if len(inside):
                sub = _subgroup(g, inside)
                subgroups.append(replace(sub, members=position[sub.members]))
        second = _head(large, first_layer(large, scaler, frame, rows[keep], cached=subgroups))
    return first, keep, second


def patches(frame: Frame, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, masks), each (K, 7, 24, 24), of every candidate, built from the shared lattice windows:
    the same features as `features_at` rectangle by rectangle (for baselines that need whole patches)."""
    values = np.zeros((len(rows), 7, PATCH, PATCH), np.float32)
    masks = np.zeros((len(rows), 7, PATCH, PATCH), bool)
    order = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9)  # planes d, valid, Y, U, V, inside, nx, ny, nz, normal_mask
    for g in groups(frame, rows):
        win = _windows(g.planes, g.ys, g.xs, order).reshape(PATCH, len(g.ys), PATCH, len(order))
        win = win.permute(1, 3, 0, 2).numpy()[g.window_of]  # (K, planes, r, c)
        in_band = np.arange(PATCH)[None, :] >= g.y0[:, None]
        in_band &= np.arange(PATCH)[None, :] < (g.y0 + g.h)[:, None]
        band_mask = np.broadcast_to(in_band[:, :, None], (len(g.members), PATCH, PATCH))
        valid = (win[:, 1] > 0) & band_mask
        inside = (win[:, 5] > 0) & band_mask
        normal_mask = (win[:, 9] > 0) & band_mask
        n = valid.sum((1, 2))
        d = win[:, 0].astype(np.float64)
        mu = np.where(n > 0, (d * valid).sum((1, 2)) / np.maximum(n, 1), 0.0)
        var = np.where(n > 0, ((d - mu[:, None, None]) ** 2 * valid).sum((1, 2)) / np.maximum(n, 1), 0.0)
        sigma = np.maximum(np.sqrt(var), MIN_DEPTH_STD_MM)
        v = np.zeros((len(g.members), 7, PATCH, PATCH), np.float32)
        v[:, 0] = np.where(valid, (d - mu[:, None, None]) / sigma[:, None, None], 0.0)
        v[:, 1:4] = np.where(inside[:, None], win[:, 2:5], 0.0)
        v[:, 4:7] = np.where(normal_mask[:, None], win[:, 6:9], 0.0)
        values[g.members] = v
        masks[g.members] = np.concatenate([valid[:, None], np.repeat(inside[:, None], 3, 1),
                                           np.repeat(normal_mask[:, None], 3, 1)], 1)  # fmt: skip
    return values, masks


def score_fast(net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, mask_scaling: bool = True) -> np.ndarray:
    """P(graspable) of every candidate, the frame's candidates together."""
    with torch.no_grad():
        return _head(net, first_layer(net, scaler, frame, rows, mask_scaling=mask_scaling))


def score_reference(net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray) -> np.ndarray:
    """The plain per-rectangle path: features, scaling and the network, one rectangle at a time."""
    out = np.empty(len(rows), np.float32)
    with torch.no_grad():
        for i, (cx, cy, angle, opening, jaw) in enumerate(np.asarray(rows, np.float64)):
            f = features_at(frame, cx, cy, angle, opening, jaw)
            x = scaler(f.values[None], f.mask[None]) * f.scaling().reshape(1, -1)
            out[i] = torch.sigmoid(net(torch.from_numpy(x))).item()
    return out

"""Scoring every candidate of a frame at once, with the same numbers as the per-rectangle definition.

Candidates sharing an angle and a lattice step (dlrobo_grasp.features) share one rotated, rescaled
lattice image; those that also share a centre share one 24x24 window (they differ only in their jaw
band). Each lattice is the block of points its windows cover; all blocks of a frame are sampled by one
cv2.remap call, and a numba kernel turns the samples of each window into its planes (masks, whitening
sums, normals) as the products need them.

The first layer is linear in the window's pixels once the per-patch quantities are factored out, so
for window w and unit j, with W' = W1 / (channel deviation) and K = W' * (feature
mean) (the input scaler folded into the weights):

  a_j = psi_d [ (S_rows(W'_d . m_d (d - d0)) - (mu - d0) S_rows(W'_d . m_d)) / sigma - S_rows(K_d . m_d) ]
      + psi_c S_rows(W'_c . x_c - K_c . m_c) + psi_n S_rows(W'_n . x_n - K_n . m_n) + b_j

where S_rows sums the rows of the candidate's jaw band. All windows of a frame are gathered together
(`Windows`); each term is computed per window and per run of rows between band edges (one matrix
product each), cumulated over the runs, and read off per candidate; the depth mean mu, deviation
sigma and the visible fractions behind psi come from row sums of the masks the same way. d0 is a
per-frame depth offset that keeps float32 sums exact.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numba
import numpy as np
import torch

from dlrobo_grasp.features import (
    MIN_DEPTH_STD_MM,
    MIN_VISIBLE_FRACTION,
    PATCH,
    Frame,
    bands,
    features_at,
    remap,
)
from dlrobo_grasp.network import GraspNetwork

# numba's default "omp" threading layer sets the OpenMP thread count that torch shares at every parallel
# launch: after a kernel, torch.set_num_threads(1) had become 2 (an eval worker then ran two threads on
# its one core, and summed floats in another order than the serial eval). Its own thread pool leaves
# torch alone; a layer the user chose wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

HALF = PATCH // 2
AREA = PATCH * PATCH
OUTPUT_MULTIPLE = 16  # products run at up to twice the rate with a multiple of this many output columns


#: the planes of each first-layer term (built per window by `_window_planes`); each term's kernel also carries
#: plain row sums of some of its planes (the band statistics) as extra output columns; "depth_sq" is only summed
TERMS = {"depth": ("d",), "depth_mask": ("valid",), "colour": ("Y", "U", "V", "inside"),
         "normals": ("nx", "ny", "nz", "normal_mask"), "depth_sq": ("d^2",)}  # fmt: skip
SUMMED = {"depth": (0,), "depth_mask": (0,), "colour": (3,), "normals": (3,), "depth_sq": (0,)}  # planes of the term


def _kernels(net: GraspNetwork, scaler) -> dict[str, torch.Tensor]:
    """Per term, the right-hand side of the row products: (24 rows, 24 cols * planes, outputs)."""
    w = (net.w1 * net.w1_mask).detach()  # (7*24*24, k)
    k = w.shape[1]
    std = torch.from_numpy(np.repeat(scaler.channel_std, AREA))
    ws = (w / std[:, None]).reshape(7, PATCH, PATCH, k)  # W'
    mk = ws * torch.from_numpy(scaler.mean).reshape(7, PATCH, PATCH, 1)  # K = W' * mean
    per_term = {  # (planes, r, c, outputs)
        "depth": ws[:1],
        "depth_mask": torch.cat([ws[0], mk[0]], dim=-1)[None],  # W'_d and K_d
        "colour": torch.cat([ws[1:4], -mk[1:4].sum(0, keepdim=True)]),
        "normals": torch.cat([ws[4:7], -mk[4:7].sum(0, keepdim=True)]),
        "depth_sq": torch.zeros(1, PATCH, PATCH, 0),  # summed only
    }
    out = {}
    for name, kern in per_term.items():
        ones = torch.zeros(*kern.shape[:3], len(SUMMED[name]))
        for col, plane in enumerate(SUMMED[name]):
            ones[plane, ..., col] = 1.0
        kern = torch.cat([kern, ones], dim=-1)
        i, r, c, n = kern.shape
        kern = torch.cat([kern, torch.zeros(i, r, c, -n % OUTPUT_MULTIPLE)], dim=-1)  # zero columns: faster products
        out[name] = kern.permute(1, 2, 0, 3).reshape(r, c * i, -1).contiguous()  # rows of the lhs: (c, plane)
    return out


CHUNK_WINDOWS = 1024  # windows gathered and multiplied at a time (bounds the working memory)
DIRECT_MAX = 256  # at most this many candidates are scored by `_masked_sums`, in one product


@dataclass
class Windows:
    """Every 24x24 lattice window a frame's candidates use: the lattice blocks of every (angle, lattice
    step), sampled with a one-point border (for the normals) into one list of points, and each window an
    origin and a row stride in it. `gather` turns windows into planes (masks, whitening sums, normals)
    straight from those samples, so that the whole frame goes through a few large matrix products."""

    yuv: np.ndarray  # (N, 3) float32: the bordered lattice blocks' colour samples, block after block
    depth: np.ndarray  # (N,) float32: their depth samples (mm)
    d0: np.float32  # the frame's depth offset
    origin: np.ndarray  # (Kw,) flat index of each window's top-left (inner) point
    stride: np.ndarray  # (Kw,) the row length of its bordered block
    scale: np.ndarray  # (Kw,) float32, mm per lattice pixel per mm of depth (for the normals)
    step_of: np.ndarray  # (Kw,) its lattice step (windows are sorted by it)
    window_of: np.ndarray  # (K,) each candidate's window, in the order of the rows
    y0: np.ndarray  # (K,) its band rows y0 .. y0 + h
    h: np.ndarray

    def planes(self, windows: slice) -> tuple[np.ndarray, ...]:
        """The windows' planes: depth, its mask, colour (Y, U, V, mask), normals (3 + mask), depth squared."""
        o, st, sc = self.origin[windows], self.stride[windows], self.scale[windows]
        return _window_planes(self.yuv, self.depth, o, st, sc, self.d0)

    def gather(self, windows: slice) -> dict[str, torch.Tensor]:
        """Per term, the windows `windows` as (n, 24 rows, 24 cols * its planes)."""
        planes = dict(zip(("depth", "depth_mask", "colour", "normals", "depth_sq"), self.planes(windows), strict=True))
        return {name: torch.from_numpy(a.reshape(len(a), PATCH, -1)) for name, a in planes.items()}

    def subset(self, keep: np.ndarray) -> Windows:
        """The candidates `keep` (indices into the rows), in that order, with only the windows they use."""
        used, window_of = np.unique(self.window_of[keep], return_inverse=True)
        per_window = {name: getattr(self, name)[used] for name in ("origin", "stride", "scale", "step_of")}
        return replace(self, **per_window, window_of=window_of.ravel(), y0=self.y0[keep], h=self.h[keep])

    def chunks(self) -> Iterator[tuple[slice, np.ndarray]]:
        """(a slice of windows of one lattice step, the candidates whose windows lie in it), at most
        CHUNK_WINDOWS windows at a time (one step has few distinct bands, so few row segments)."""
        order = np.argsort(self.window_of, kind="stable")
        sorted_windows = self.window_of[order]
        edges = [0, *(np.flatnonzero(np.diff(self.step_of)) + 1), len(self.origin)]
        for run_start, run_end in zip(edges[:-1], edges[1:], strict=True):
            for start in range(run_start, run_end, CHUNK_WINDOWS):
                span = slice(start, min(start + CHUNK_WINDOWS, run_end))
                a, b = np.searchsorted(sorted_windows, [span.start, span.stop])
                yield span, order[a:b]


ZERO_F32, HALF_F32, ONE_F32 = np.float32(0.0), np.float32(0.5), np.float32(1.0)


@numba.njit(cache=True)
def _lattice_maps(a0, b0, width, height, cos_a, sin_a, step):
    """cv2.remap coordinates of lattice blocks (corner a0, b0 and size width x height per lattice), one
    block after another, row by row: features.lattice_to_image, point by point."""
    map_x = np.empty(int((width * height).sum()), np.float32)
    map_y = np.empty_like(map_x)
    i = 0
    for g in range(len(a0)):
        for row in range(height[g]):
            b = (b0[g] + row) + 0.5
            for col in range(width[g]):
                a = (a0[g] + col) + 0.5
                map_x[i] = (a * cos_a[g] - b * sin_a[g]) * step[g] - 0.5
                map_y[i] = (a * sin_a[g] + b * cos_a[g]) * step[g] - 0.5
                i += 1
    return map_x, map_y


@numba.njit(parallel=True, cache=True)
def _window_planes(yuv, depth, origin, stride, scale, d0):
    """The planes of TERMS at every point of the windows (origin, stride, scale per window) of bordered
    lattice samples yuv (N, 3) and depth (N,), in float32: features.surface_normals (scale: mm per
    lattice pixel per mm of depth) and the masks of features_at. Windows are filled in parallel."""
    n = len(origin)
    shape = (n, PATCH, PATCH)
    d, valid, d2 = np.empty(shape, np.float32), np.empty(shape, np.float32), np.empty(shape, np.float32)
    colour, normal = np.empty((n, PATCH, PATCH, 4), np.float32), np.empty((n, PATCH, PATCH, 4), np.float32)
    for w in numba.prange(n):
        st = stride[w]
        for row in range(PATCH):
            for col in range(PATCH):
                q = origin[w] + row * st + col
                z = depth[q]
                y, u, v = yuv[q, 0], yuv[q, 1], yuv[q, 2]
                inside = np.isfinite(y) and np.isfinite(u) and np.isfinite(v)
                seen = inside and np.isfinite(z)
                dz, n0, n1, n2, nm = ZERO_F32, ZERO_F32, ZERO_F32, ZERO_F32, ZERO_F32
                if seen:
                    dz = z - d0
                    mm = scale[w] * z
                    nx = -((depth[q + 1] - depth[q - 1]) * HALF_F32) / mm
                    ny = -((depth[q + st] - depth[q - st]) * HALF_F32) / mm
                    norm = np.sqrt(nx * nx + ny * ny + ONE_F32)
                    a0, a1, a2 = nx / norm, ny / norm, ONE_F32 / norm
                    if np.isfinite(a0) and np.isfinite(a1) and np.isfinite(a2):
                        n0, n1, n2, nm = a0, a1, a2, ONE_F32
                if not inside:
                    y, u, v = ZERO_F32, ZERO_F32, ZERO_F32
                d[w, row, col] = dz
                valid[w, row, col] = ONE_F32 if seen else ZERO_F32
                d2[w, row, col] = dz * dz
                colour[w, row, col, 0], colour[w, row, col, 1], colour[w, row, col, 2] = y, u, v
                colour[w, row, col, 3] = ONE_F32 if inside else ZERO_F32
                normal[w, row, col, 0], normal[w, row, col, 1], normal[w, row, col, 2] = n0, n1, n2
                normal[w, row, col, 3] = nm
    return d, valid, colour, normal, d2


def windows(frame: Frame, rows: np.ndarray) -> Windows:
    """The frame's candidate rows (cx, cy, angle, opening, jaw), opening >= jaw, on their lattices: every
    (angle, step) lattice is the block of lattice points its windows cover, sampled with a one-point border
    (for the normals) by one remap call for the whole frame."""
    rows = np.asarray(rows, np.float64)
    finite = frame.depth_mm[np.isfinite(frame.depth_mm)]
    d0 = np.float32(np.median(finite) if finite.size else 0.0)
    box = bands(rows[:, 3], rows[:, 4])
    if np.any(box[:, 1] != PATCH):
        raise ValueError("the fast path needs opening >= jaw")
    steps = np.maximum(rows[:, 3], rows[:, 4]) / PATCH  # lattice_step, vectorised
    # the (step, angle) lattices in lexicographic order, through integer codes (np.unique over rows is slow)
    step_values, step_of = np.unique(steps, return_inverse=True)
    angle_values, angle_of = np.unique(rows[:, 2], return_inverse=True)
    codes, group_of = np.unique(step_of.ravel() * len(angle_values) + angle_of.ravel(), return_inverse=True)
    keys = np.stack([step_values[codes // len(angle_values)], angle_values[codes % len(angle_values)]], 1)
    group_of = group_of.ravel()
    n_groups = len(keys)
    cos_a = np.array([np.cos(angle) for angle in keys[:, 1]])  # as lattice_centre and sample_lattice do it
    sin_a = np.array([np.sin(angle) for angle in keys[:, 1]])
    a_c = np.rint((rows[:, 0] * cos_a[group_of] + rows[:, 1] * sin_a[group_of]) / steps).astype(np.int64)
    b_c = np.rint((-rows[:, 0] * sin_a[group_of] + rows[:, 1] * cos_a[group_of]) / steps).astype(np.int64)
    # windows: distinct (group, centre); groups in (step, angle) order
    lo_a, lo_b = a_c.min(), b_c.min()
    span_a, span_b = a_c.max() - lo_a + 1, b_c.max() - lo_b + 1
    ids, window_of = np.unique((group_of * span_a + (a_c - lo_a)) * span_b + (b_c - lo_b), return_inverse=True)
    w_group = ids // (span_a * span_b)
    w_a, w_b = (ids // span_b) % span_a + lo_a, ids % span_b + lo_b
    a_min, b_min = np.full(n_groups, w_a.max()), np.full(n_groups, w_b.max())
    a_max, b_max = np.full(n_groups, w_a.min()), np.full(n_groups, w_b.min())
    np.minimum.at(a_min, w_group, w_a)
    np.minimum.at(b_min, w_group, w_b)
    np.maximum.at(a_max, w_group, w_a)
    np.maximum.at(b_max, w_group, w_b)
    width, height = a_max - a_min + PATCH, b_max - b_min + PATCH  # each lattice block, windows' points only
    # the lattice blocks with a one-point border, all in one list of points, sampled by one remap call
    map_x, map_y = _lattice_maps(a_min - HALF - 1, b_min - HALF - 1, width + 2, height + 2, cos_a, sin_a, keys[:, 0])
    n_points = len(map_x)
    cols = 4096  # cv2.remap wants both sides of its maps below 32767
    padded = -(-n_points // cols) * cols
    maps = [np.pad(m, (0, padded - n_points), constant_values=-1e6).reshape(-1, cols) for m in (map_x, map_y)]
    yuv = remap(frame.yuv, *maps).reshape(-1, 3)[:n_points]
    depth = remap(frame.depth_mm, *maps).reshape(-1)[:n_points]
    scale = (keys[:, 0] / frame.focal_px).astype(np.float32)
    stride = width + 2
    base = np.cumsum(stride * (height + 2)) - stride * (height + 2)
    origin = base[w_group] + (w_b - b_min[w_group] + 1) * stride[w_group] + (w_a - a_min[w_group] + 1)
    return Windows(yuv, depth, d0, origin.astype(np.int64), stride[w_group].astype(np.int64), scale[w_group],
                   keys[w_group, 0], window_of.ravel(), box[:, 2], box[:, 3])  # fmt: skip


def _band_sums(lhs: torch.Tensor, rhs: torch.Tensor, window_of, y0, h) -> torch.Tensor:
    """Sums over each candidate's band rows of the products of its window with the kernel: (K, outputs).

    lhs (Kw, 24 rows, 24 cols * planes), rhs (24 rows, 24 cols * planes, outputs). The band edges of the
    candidates cut the 24 rows into segments; each segment is one matrix product over all its rows (a
    view of lhs, no copy) added to the sum of the segments above it, and a band is the difference of
    two of those running sums."""
    kw, _, width = lhs.shape
    edges = np.unique(np.concatenate([y0, y0 + h]))
    running = torch.empty(len(edges), kw, rhs.shape[2])
    running[0].zero_()
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        part = lhs[:, a:b].reshape(kw, (b - a) * width)
        torch.addmm(running[i], part, rhs[a:b].reshape((b - a) * width, -1), out=running[i + 1])
    flat = running.view(-1, rhs.shape[2])  # (segment end, window) -> one row

    def at(rows: np.ndarray) -> torch.Tensor:
        return flat.index_select(0, torch.from_numpy(np.searchsorted(edges, rows) * kw + np.asarray(window_of)))

    return at(y0 + h) - at(y0)


def _masked_sums(lhs: torch.Tensor, rhs: torch.Tensor, window_of, y0, h) -> torch.Tensor:
    """What `_band_sums` computes, as one product of every candidate's window with its band rows kept and the
    others zeroed: cheaper for a few candidates (the re-ranked top ones), whose row segments would be many
    small products."""
    rows = np.arange(PATCH)
    band = torch.from_numpy(((rows >= y0[:, None]) & (rows < (y0 + h)[:, None])).astype(np.float32))
    picked = lhs[torch.from_numpy(np.asarray(window_of))] * band[:, :, None]
    return picked.reshape(len(band), -1) @ rhs.reshape(-1, rhs.shape[2])


def _chunk_pre(
    picked: dict[str, torch.Tensor], kernels: dict, k: int, mask_scaling: bool, window_of, y0, h, sums_of=_band_sums
) -> torch.Tensor:
    """(len(window_of), k) first-layer pre-activations (without the bias) of candidates of gathered windows."""
    sums = {name: sums_of(lhs, kernels[name], window_of, y0, h) for name, lhs in picked.items()}
    sum_d2 = sums["depth_sq"][:, 0].double().numpy()
    n_d = sums["depth_mask"][:, 2 * k].double().numpy()
    sum_d = sums["depth"][:, k].double().numpy()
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


def first_layer(
    net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, mask_scaling: bool = True, cached=None
) -> torch.Tensor:
    """(K, k1) first-layer pre-activations of candidate rows (cx, cy, angle, opening, jaw), opening >= jaw;
    without `mask_scaling` psi is 1 (the ablation of Table 2.3). `cached`: the rows' Windows, if known."""
    kernels, k = _kernels(net, scaler), net.w1.shape[1]
    win = cached if cached is not None else windows(frame, rows)
    if len(win.window_of) <= DIRECT_MAX:
        everything = slice(0, len(win.origin))
        pre = _chunk_pre(win.gather(everything), kernels, k, mask_scaling, win.window_of, win.y0, win.h, _masked_sums)
        return pre + net.b1.detach()
    out = torch.zeros(len(win.window_of), k)
    for span, members in win.chunks():
        local = win.window_of[members] - span.start
        out[torch.from_numpy(members)] = _chunk_pre(
            win.gather(span), kernels, k, mask_scaling, local, win.y0[members], win.h[members]
        )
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
        win = windows(frame, rows)
        first = _head(small, first_layer(small, scaler, frame, rows, cached=win))
        keep = np.argsort(-first, kind="stable")[:top]
        second = _head(large, first_layer(large, scaler, frame, rows[keep], cached=win.subset(keep)))
    return first, keep, second


def patches(frame: Frame, rows: np.ndarray, cached: Windows | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(values, masks), each (K, 7, 24, 24), of every candidate, built from the shared lattice windows:
    the same features as `features_at` rectangle by rectangle (for baselines that need whole patches)."""
    values = np.zeros((len(rows), 7, PATCH, PATCH), np.float32)
    masks = np.zeros((len(rows), 7, PATCH, PATCH), bool)
    win = cached if cached is not None else windows(frame, rows)
    for span, members in win.chunks():
        d, valid, colour, normal, _ = win.planes(span)
        _patch_values(d, valid, colour, normal, win.window_of[members] - span.start, win.y0[members],
                      win.h[members], members, values, masks)  # fmt: skip
    return values, masks


@numba.njit(parallel=True, cache=True)
def _patch_values(d, valid, colour, normal, window, y0, h, members, values, masks):
    """Each candidate's patch from its window's planes, within its jaw band: whitened depth (mean and
    deviation over the band's valid depth, deviation at least MIN_DEPTH_STD_MM), colour and normals."""
    for j in numba.prange(len(members)):
        w, k, lo, hi = window[j], members[j], y0[j], y0[j] + h[j]
        n, total = 0, 0.0
        for r in range(lo, hi):
            for c in range(PATCH):
                if valid[w, r, c] > 0:
                    n += 1
                    total += np.float64(d[w, r, c])
        mu = total / max(n, 1)
        spread = 0.0
        for r in range(lo, hi):
            for c in range(PATCH):
                if valid[w, r, c] > 0:
                    spread += (np.float64(d[w, r, c]) - mu) ** 2
        sigma = max(np.sqrt(spread / max(n, 1)), MIN_DEPTH_STD_MM)
        for r in range(lo, hi):
            for c in range(PATCH):
                if valid[w, r, c] > 0:
                    values[k, 0, r, c] = (np.float64(d[w, r, c]) - mu) / sigma
                    masks[k, 0, r, c] = True
                if colour[w, r, c, 3] > 0:
                    for p in range(3):
                        values[k, 1 + p, r, c] = colour[w, r, c, p]
                        masks[k, 1 + p, r, c] = True
                if normal[w, r, c, 3] > 0:
                    for p in range(3):
                        values[k, 4 + p, r, c] = normal[w, r, c, p]
                        masks[k, 4 + p, r, c] = True


def score_fast(
    net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, mask_scaling: bool = True, cached=None
) -> np.ndarray:
    """P(graspable) of every candidate, the frame's candidates together (`cached`: their Windows)."""
    with torch.no_grad():
        return _head(net, first_layer(net, scaler, frame, rows, mask_scaling=mask_scaling, cached=cached))


def score_reference(net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray) -> np.ndarray:
    """The plain per-rectangle path: features, scaling and the network, one rectangle at a time."""
    out = np.empty(len(rows), np.float32)
    with torch.no_grad():
        for i, (cx, cy, angle, opening, jaw) in enumerate(np.asarray(rows, np.float64)):
            f = features_at(frame, cx, cy, angle, opening, jaw)
            x = scaler(f.values[None], f.mask[None]) * f.scaling().reshape(1, -1)
            out[i] = torch.sigmoid(net(torch.from_numpy(x))).item()
    return out

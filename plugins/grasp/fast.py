"""Scoring every candidate of a frame at once, with the same numbers as the per-rectangle definition.

Candidates sharing an angle and a lattice step (dlrobo_grasp.features) share one rotated, rescaled
lattice image; those that also share a centre share one 24x24 window (they differ only in their jaw
band). Each lattice is the block of points its windows cover; all blocks of a frame are sampled by one
cv2.remap call, the surface normals and mask gaps of every block point are computed once, and a numba
kernel copies each window's planes out of them as the products need them.

The first layer is linear in the window's pixels once the per-patch quantities are factored out, so
for window w and unit j, with W' = W1 / (channel deviation) and K = W' * (feature
mean) (the input scaler folded into the weights):

  a_j = psi_d [ (S_rows(W'_d . m_d (d - d0)) - (mu - d0) S_rows(W'_d . m_d)) / sigma - S_rows(K_d . m_d) ]
      + psi_c S_rows(W'_c . x_c - K_c . m_c) + psi_n S_rows(W'_n . x_n - K_n . m_n) + b_j

where S_rows sums the rows of the candidate's jaw band. A band of h rows is centred, so it holds the
first h rows of the centre-out order 11, 12, 10, 13, ... (`CENTRE_OUT`), and the planes and kernels
of the products keep their rows in that order: every band is a prefix. All windows of a frame are
gathered together (`Windows`). The three products with the data (S_rows(W' . m (d - d0)), W'_c . x_c
and W'_n . x_n, zero where masked) are computed per window and per run of rows between band heights
(one matrix product each), cumulated over the runs, and read off per candidate. The masks are no
planes: a full mask's sums S_rows(W'_d), S_rows(K) depend on the band height only, and the few points
where a mask has a gap (about 3% on the sample frame) are subtracted one by one, in the kernel that
also forms mu, sigma and psi (`_band_terms`). d0 is a per-frame depth offset that keeps float32 sums
exact.
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Iterator
from dataclasses import dataclass, replace

import cv2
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
#: the patch rows from the centre out: a centred band of h rows (features.bands) is CENTRE_OUT[:h]
CENTRE_OUT = np.array([(PATCH - h) // 2 if h % 2 else (PATCH - h) // 2 + h - 1 for h in range(1, PATCH + 1)])
IN_ORDER = np.arange(PATCH)


#: the planes of each first-layer term (built per window by `_window_planes`), one matrix product per term. The
#: masks (depth seen, colour inside the image, normal defined) are no planes: a full mask's band sums depend on
#: the band's height only (`Kernels.full`), and the few points of a window where a mask is 0 are subtracted one
#: by one (`_band_terms`).
TERMS = {"depth": ("d - d0",), "colour": ("Y", "U", "V"), "normals": ("nx", "ny", "nz")}
DEPTH_GAP, COLOUR_GAP, NORMAL_GAP = 1, 2, 4  # the bits of a lattice point's gaps (`_point_normals`)


@dataclass(frozen=True)
class Kernels:
    """A network's first layer with the input scaler folded in, as the products and the mask sums need it."""

    products: dict[str, torch.Tensor]  # per term (24 rows in CENTRE_OUT order, 24 cols * planes, k)
    masked: np.ndarray  # (24 rows in CENTRE_OUT order, 24 cols, 4, k): W'_d, K_d, K_c and K_n (summed over channels)
    full: np.ndarray  # (25, 4, k): the sums of `masked` over the first h rows, h = 0 .. 24


_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # net -> (its weights' versions, scaler, kernels)


def _kernels(net: GraspNetwork, scaler) -> Kernels:
    """The network's Kernels, kept until its first-layer weights change (their in-place version counters)
    or another scaler comes."""
    versions = (net.w1._version, net.w1_mask._version)
    known = _KERNELS.get(net)
    if known is not None and known[0] == versions and known[1] is scaler:
        return known[2]
    kernels = _build_kernels(net, scaler)
    _KERNELS[net] = (versions, scaler, kernels)
    return kernels


def _build_kernels(net: GraspNetwork, scaler) -> Kernels:
    w = (net.w1 * net.w1_mask).detach().double()  # (7*24*24, k)
    k = w.shape[1]
    std = torch.from_numpy(np.repeat(scaler.channel_std, AREA)).double()
    ws = (w / std[:, None]).reshape(7, PATCH, PATCH, k)[:, torch.from_numpy(CENTRE_OUT)]  # W'
    mk = ws * torch.from_numpy(scaler.mean).double().reshape(7, PATCH, PATCH, 1)[:, torch.from_numpy(CENTRE_OUT)]
    products = {}
    for name, kern in {"depth": ws[:1], "colour": ws[1:4], "normals": ws[4:7]}.items():  # (planes, r, c, k)
        i, r, c, _ = kern.shape
        products[name] = kern.permute(1, 2, 0, 3).reshape(r, c * i, -1).float().contiguous()  # lhs rows: (c, plane)
    masked = torch.stack([ws[0], mk[0], mk[1:4].sum(0), mk[4:7].sum(0)], dim=2).numpy()
    full = np.zeros((PATCH + 1, 4, k))
    full[1:] = np.cumsum(masked.sum(1), axis=0)
    return Kernels(products, masked, full)


CHUNK_WINDOWS = 1024  # windows gathered and multiplied at a time (bounds the working memory)
DIRECT_MAX = 256  # at most this many candidates are scored by `_masked_sums`, in one product


@dataclass(frozen=True)
class Gathered:
    """Windows ready for the products: their rows are in CENTRE_OUT order, so a band of h rows is a prefix."""

    lhs: dict[str, torch.Tensor]  # per term (n, 24 rows, 24 cols * its planes)
    gaps: np.ndarray  # (n, 24, 24) uint8: the masks' gap bits
    row_gaps: np.ndarray  # (n, 24): how many points of each row have a gap
    prefix: np.ndarray  # (n, 24, 2): the sums of d - d0 and of its square over the first 1 .. 24 rows


@dataclass
class Windows:
    """Every 24x24 lattice window a frame's candidates use: the lattice blocks of every (angle, lattice
    step), sampled with a one-point border (for the normals) into one list of points whose normals and
    mask gaps are computed once (`_point_normals`), and each window an origin and a row stride in it.
    `gather` copies the windows' planes out of them, so that the whole frame goes through a few large
    matrix products."""

    samples: np.ndarray  # (N, 4) float32: the bordered lattice blocks' samples, block after block: Y, U, V, depth (mm)
    depth: np.ndarray  # (N,) float32: their depth again, contiguous
    d0: np.float32  # the frame's depth offset
    normal: np.ndarray  # (N, 3) float32: their surface normals, zero where undefined
    gaps: np.ndarray  # (N,) uint8: their masks' gap bits
    origin: np.ndarray  # (Kw,) flat index of each window's top-left (inner) point
    stride: np.ndarray  # (Kw,) the row length of its bordered block
    step_of: np.ndarray  # (Kw,) its lattice step (windows are sorted by it)
    window_of: np.ndarray  # (K,) each candidate's window, in the order of the rows
    y0: np.ndarray  # (K,) its band rows y0 .. y0 + h
    h: np.ndarray

    def planes(self, windows: slice, rows: np.ndarray = IN_ORDER) -> tuple[np.ndarray, ...]:
        """The windows' planes and gaps (`_window_planes`); their row i is the window's row rows[i]."""
        o, st = self.origin[windows], self.stride[windows]
        return _window_planes(self.samples, self.depth, self.d0, self.normal, self.gaps, o, st, rows)

    def gather(self, windows: slice) -> Gathered:
        """The windows `windows` with their rows in CENTRE_OUT order, as the products need them."""
        d, colour, normal, gaps, row_gaps, row_sums = self.planes(windows, CENTRE_OUT)
        planes = zip(TERMS, (d, colour, normal), strict=True)
        lhs = {name: torch.from_numpy(a.reshape(len(a), PATCH, -1)) for name, a in planes}
        return Gathered(lhs, gaps, row_gaps, np.cumsum(row_sums, axis=1))

    def subset(self, keep: np.ndarray) -> Windows:
        """The candidates `keep` (indices into the rows), in that order, with only the windows they use."""
        used, window_of = np.unique(self.window_of[keep], return_inverse=True)
        per_window = {name: getattr(self, name)[used] for name in ("origin", "stride", "step_of")}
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
def _lattice_maps(a0, b0, width, height, cos_a, sin_a, step, length):
    """cv2.remap coordinates of lattice blocks (corner a0, b0 and size width x height per lattice), one
    block after another, row by row: features.lattice_to_image, point by point; the maps are `length`
    long, their tail far outside the image."""
    map_x = np.full(length, -1e6, np.float32)
    map_y = np.full(length, -1e6, np.float32)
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


@numba.njit(cache=True)
def _used_columns(first_row, group, a, b, n_rows):
    """Per block row (the blocks' rows one after another, block g's from first_row[g]), the range of
    columns [first, end) that windows hold (window w: block group[w], top-left inner point at column
    a[w], row b[w] of its block); empty where none does (the border rows)."""
    first, end = np.full(n_rows, np.iinfo(np.int64).max), np.zeros(n_rows, np.int64)
    for w in range(len(group)):
        for r in range(PATCH):
            i = first_row[group[w]] + b[w] + r
            first[i], end[i] = min(first[i], a[w]), max(end[i], a[w] + PATCH)
    return first, end


@numba.njit(parallel=True, cache=True)
def _point_normals(samples, depth, row_start, stride, first, end, scale, normal, gaps):
    """features.surface_normals (scale: mm per lattice pixel per mm of depth) at the points of the
    bordered lattice blocks of samples (N, 4: Y, U, V, depth) and depth (N,) that windows hold, zero
    where undefined, into normal (N, 3), and the masks' gaps (those of features_at) as bits into gaps
    (N,). Per block row: its first point, its length (stride), the columns [first, end) windows hold
    (`_used_columns`; the other points are left as they are: nothing reads them) and its block's scale.
    Rows are filled in parallel."""
    for row in numba.prange(len(row_start)):
        if first[row] >= end[row]:
            continue
        st, q0, mm_per = stride[row], row_start[row] + first[row], scale[row]
        n = end[row] - first[row]
        n0, n1, n2 = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
        for i in range(n):  # contiguous and branch-free, so the compiler vectorises it
            q = q0 + i
            mm = mm_per * depth[q]
            nx = -((depth[q + 1] - depth[q - 1]) * HALF_F32) / mm
            ny = -((depth[q + st] - depth[q - st]) * HALF_F32) / mm
            norm = np.sqrt(nx * nx + ny * ny + ONE_F32)
            n0[i], n1[i], n2[i] = nx / norm, ny / norm, ONE_F32 / norm
        for i in range(n):
            q = q0 + i
            inside = np.isfinite(samples[q, 0]) and np.isfinite(samples[q, 1]) and np.isfinite(samples[q, 2])
            seen = inside and np.isfinite(depth[q])
            gap = (0 if inside else COLOUR_GAP) | (0 if seen else DEPTH_GAP)
            if seen and np.isfinite(n0[i]) and np.isfinite(n1[i]) and np.isfinite(n2[i]):
                normal[q, 0], normal[q, 1], normal[q, 2] = n0[i], n1[i], n2[i]
            else:
                normal[q, 0], normal[q, 1], normal[q, 2], gap = ZERO_F32, ZERO_F32, ZERO_F32, gap | NORMAL_GAP
            gaps[q] = gap


@numba.njit(parallel=True, cache=True)
def _window_planes(samples, depth, d0, normal, gaps, origin, stride, rows):
    """The planes of the windows (origin and row stride per window) from the points' samples, normals and
    gaps (`_point_normals`), each zero where its mask has a gap: d - d0 (n, 24, 24), colour (n, 24, 24, 3),
    normals (n, 24, 24, 3); the gap bits (n, 24, 24), the number of points with a gap in each row (n, 24)
    and the row sums of d - d0 and of its square in float64 (n, 24, 2). Row i is the window's row
    rows[i]. Windows are copied in parallel."""
    n = len(origin)
    wd, wgaps = np.empty((n, PATCH, PATCH), np.float32), np.empty((n, PATCH, PATCH), np.uint8)
    wcolour, wnormal = np.empty((n, PATCH, PATCH, 3), np.float32), np.empty((n, PATCH, PATCH, 3), np.float32)
    row_gaps, row_sums = np.empty((n, PATCH), np.int32), np.empty((n, PATCH, 2))
    for w in numba.prange(n):
        for row in range(PATCH):
            q = origin[w] + rows[row] * stride[w]
            sum_d, sum_d2, gapped = 0.0, 0.0, 0
            for col in range(PATCH):
                gap = gaps[q + col]
                dz = ZERO_F32 if gap & DEPTH_GAP else depth[q + col] - d0
                inside = not gap & COLOUR_GAP
                wd[w, row, col], wgaps[w, row, col] = dz, gap
                for p in range(3):
                    wcolour[w, row, col, p] = samples[q + col, p] if inside else ZERO_F32
                    wnormal[w, row, col, p] = normal[q + col, p]
                sum_d += np.float64(dz)
                sum_d2 += np.float64(dz * dz)
                gapped += gap != 0
            row_gaps[w, row] = gapped
            row_sums[w, row, 0], row_sums[w, row, 1] = sum_d, sum_d2
    return wd, wcolour, wnormal, wgaps, row_gaps, row_sums


@numba.njit(cache=True)  # serial: faster here than two threads (docs/notes/grasp.md)
def _band_terms(gaps, row_gaps, prefix, masked, full, order, offsets, h, mask_scaling):
    """Everything of each candidate's first-layer input but the three products P_d = S(W'_d (d - d0)),
    P_c, P_n: a = scale_d P_d + scale_c P_c + scale_n P_n + offset, as (K, 3) scales and (K, k) offsets
    in float32 (the module's formula, computed in float64).

    The masked sums S(W'_d m_d), S(K_d m_d), S(K_c m_c), S(K_n m_n) of a band (`Kernels`) are those of a
    full mask less the terms of the band's gap points; the depth mean and deviation come from the row
    sums of d - d0 (prefix: (windows, 24, 2) over the first 1 .. 24 rows) and the visible point counts.
    order, offsets: the candidates of window w are order[offsets[w]:offsets[w + 1]]; per window the gap
    terms are cumulated row by row and read off at each of its candidates' band heights."""
    k = masked.shape[3]
    scales, offset = np.empty((len(h), 3), np.float32), np.empty((len(h), k), np.float32)
    gap = np.zeros((len(offsets) - 1, 4, k))
    for w in range(len(offsets) - 1):
        mine = order[offsets[w] : offsets[w + 1]]
        missing_d, missing_c, missing_n = 0, 0, 0
        for r in range(PATCH if len(mine) else 0):
            for c in range(PATCH if row_gaps[w, r] else 0):
                bits = gaps[w, r, c]
                if bits & DEPTH_GAP:
                    missing_d += 1
                    for i in range(k):
                        gap[w, 0, i] += masked[r, c, 0, i]
                        gap[w, 1, i] += masked[r, c, 1, i]
                if bits & COLOUR_GAP:
                    missing_c += 1
                    for i in range(k):
                        gap[w, 2, i] += masked[r, c, 2, i]
                if bits & NORMAL_GAP:
                    missing_n += 1
                    for i in range(k):
                        gap[w, 3, i] += masked[r, c, 3, i]
            for j in mine:
                if h[j] != r + 1:
                    continue
                n_d, n_c, n_n = PATCH * h[j] - missing_d, PATCH * h[j] - missing_c, PATCH * h[j] - missing_n
                psi_d, psi_c, psi_n = 1.0, 1.0, 1.0
                if mask_scaling:
                    psi_d = 1.0 / max(n_d / AREA, MIN_VISIBLE_FRACTION)
                    psi_c = 1.0 / max(n_c / AREA, MIN_VISIBLE_FRACTION)
                    psi_n = 1.0 / max(n_n / AREA, MIN_VISIBLE_FRACTION)
                mu, depth_scale = 0.0, 0.0  # no depth seen: no depth term
                if n_d > 0:
                    mu = prefix[w, r, 0] / n_d
                    sigma = max(np.sqrt(max(prefix[w, r, 1] / n_d - mu * mu, 0.0)), MIN_DEPTH_STD_MM)
                    depth_scale = psi_d / sigma
                scales[j, 0], scales[j, 1], scales[j, 2] = depth_scale, psi_c, psi_n
                for i in range(k):
                    value = -psi_c * (full[r + 1, 2, i] - gap[w, 2, i]) - psi_n * (full[r + 1, 3, i] - gap[w, 3, i])
                    if n_d > 0:
                        value -= depth_scale * mu * (full[r + 1, 0, i] - gap[w, 0, i])
                        value -= psi_d * (full[r + 1, 1, i] - gap[w, 1, i])
                    offset[j, i] = value
    return scales, offset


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
    n_points = int(((width + 2) * (height + 2)).sum())
    cols = 4096  # cv2.remap wants both sides of its maps below 32767
    padded = -(-n_points // cols) * cols
    maps = _lattice_maps(a_min - HALF - 1, b_min - HALF - 1, width + 2, height + 2, cos_a, sin_a, keys[:, 0], padded)
    maps = [m.reshape(-1, cols) for m in maps]
    samples = remap(cv2.merge([frame.yuv, frame.depth_mm]), *maps).reshape(-1, 4)[:n_points]  # 4 channels: 3x faster
    depth = np.ascontiguousarray(samples[:, 3])
    scale = (keys[:, 0] / frame.focal_px).astype(np.float32)
    stride = width + 2
    base = np.cumsum(stride * (height + 2)) - stride * (height + 2)
    normal, gaps = np.empty((n_points, 3), np.float32), np.empty(n_points, np.uint8)
    rows_of = height + 2  # each block's rows, border included
    block_of = np.repeat(np.arange(n_groups), rows_of)
    first_row = np.cumsum(rows_of) - rows_of
    row_start = base[block_of] + (np.arange(len(block_of)) - first_row[block_of]) * stride[block_of]
    a_in, b_in = w_a - a_min[w_group] + 1, w_b - b_min[w_group] + 1  # each window's top-left inner point
    first, end = _used_columns(first_row, w_group, a_in, b_in, len(block_of))
    _point_normals(samples, depth, row_start, stride[block_of], first, end, scale[block_of], normal, gaps)
    origin = base[w_group] + b_in * stride[w_group] + a_in
    return Windows(samples, depth, d0, normal, gaps, origin.astype(np.int64), stride[w_group].astype(np.int64),
                   keys[w_group, 0], window_of.ravel(), box[:, 2], box[:, 3])  # fmt: skip


def _band_sums(lhs: torch.Tensor, rhs: torch.Tensor, window_of, h) -> torch.Tensor:
    """Sums over each candidate's band rows (the first h of CENTRE_OUT) of the products of its window with
    the kernel: (K, outputs).

    lhs (Kw, 24 rows, 24 cols * planes), rhs (24 rows, 24 cols * planes, outputs), rows in CENTRE_OUT
    order. The band heights of the candidates cut the 24 rows into segments; each segment is one matrix
    product over all its rows (a view of lhs, no copy) added to the sum of the segments before it, and a
    band is one of those running sums."""
    kw, _, width = lhs.shape
    edges = np.unique(h)
    running = torch.empty(len(edges), kw, rhs.shape[2])
    start = 0
    for i, b in enumerate(edges):
        part = lhs[:, start:b].reshape(kw, (b - start) * width)
        weights = rhs[start:b].reshape((b - start) * width, -1)
        if i == 0:
            torch.mm(part, weights, out=running[i])
        else:
            torch.addmm(running[i - 1], part, weights, out=running[i])
        start = b
    flat = running.view(-1, rhs.shape[2])  # (band height, window) -> one row
    return flat.index_select(0, torch.from_numpy(np.searchsorted(edges, h) * kw + np.asarray(window_of)))


def _masked_sums(lhs: torch.Tensor, rhs: torch.Tensor, window_of, h) -> torch.Tensor:
    """What `_band_sums` computes, as one product of every candidate's window with its band rows kept and the
    others zeroed: cheaper for a few candidates (the re-ranked top ones), whose row segments would be many
    small products."""
    band = torch.from_numpy((np.arange(PATCH) < h[:, None]).astype(np.float32))
    picked = lhs[torch.from_numpy(np.asarray(window_of))] * band[:, :, None]
    return picked.reshape(len(band), -1) @ rhs.reshape(-1, rhs.shape[2])


def _chunk_pre(
    gathered: Gathered, kernels: Kernels, mask_scaling: bool, window_of, h, sums_of=_band_sums
) -> torch.Tensor:
    """(len(window_of), k) first-layer pre-activations (without the bias) of candidates of gathered windows."""
    window_of = np.asarray(window_of, np.int64)
    order = np.argsort(window_of, kind="stable")
    offsets = np.searchsorted(window_of[order], np.arange(len(gathered.gaps) + 1))
    scales, offset = _band_terms(gathered.gaps, gathered.row_gaps, gathered.prefix, kernels.masked, kernels.full,
                                 order, offsets, h, mask_scaling)  # fmt: skip
    scales, pre = torch.from_numpy(scales), torch.from_numpy(offset)
    for i, name in enumerate(TERMS):
        pre.addcmul_(scales[:, i : i + 1], sums_of(gathered.lhs[name], kernels.products[name], window_of, h))
    return pre


def first_layer(
    net: GraspNetwork, scaler, frame: Frame, rows: np.ndarray, mask_scaling: bool = True, cached=None
) -> torch.Tensor:
    """(K, k1) first-layer pre-activations of candidate rows (cx, cy, angle, opening, jaw), opening >= jaw;
    without `mask_scaling` psi is 1 (the ablation of Table 2.3). `cached`: the rows' Windows, if known."""
    kernels, k = _kernels(net, scaler), net.w1.shape[1]
    win = cached if cached is not None else windows(frame, rows)
    if len(win.window_of) <= DIRECT_MAX:
        everything = slice(0, len(win.origin))
        pre = _chunk_pre(win.gather(everything), kernels, mask_scaling, win.window_of, win.h, _masked_sums)
        return pre + net.b1.detach()
    out = torch.empty(len(win.window_of), k)  # every candidate lies in one chunk
    for span, members in win.chunks():
        local = win.window_of[members] - span.start
        out[torch.from_numpy(members)] = _chunk_pre(win.gather(span), kernels, mask_scaling, local, win.h[members])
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
        d, colour, normal, gaps, _, _ = win.planes(span)
        _patch_values(d, colour, normal, gaps, win.window_of[members] - span.start, win.y0[members],
                      win.h[members], members, values, masks)  # fmt: skip
    return values, masks


@numba.njit(parallel=True, cache=True)
def _patch_values(d, colour, normal, gaps, window, y0, h, members, values, masks):
    """Each candidate's patch from its window's planes, within its jaw band: whitened depth (mean and
    deviation over the band's valid depth, deviation at least MIN_DEPTH_STD_MM), colour and normals."""
    for j in numba.prange(len(members)):
        w, k, lo, hi = window[j], members[j], y0[j], y0[j] + h[j]
        n, total = 0, 0.0
        for r in range(lo, hi):
            for c in range(PATCH):
                if not gaps[w, r, c] & DEPTH_GAP:
                    n += 1
                    total += np.float64(d[w, r, c])
        mu = total / max(n, 1)
        spread = 0.0
        for r in range(lo, hi):
            for c in range(PATCH):
                if not gaps[w, r, c] & DEPTH_GAP:
                    spread += (np.float64(d[w, r, c]) - mu) ** 2
        sigma = max(np.sqrt(spread / max(n, 1)), MIN_DEPTH_STD_MM)
        for r in range(lo, hi):
            for c in range(PATCH):
                if not gaps[w, r, c] & DEPTH_GAP:
                    values[k, 0, r, c] = (np.float64(d[w, r, c]) - mu) / sigma
                    masks[k, 0, r, c] = True
                if not gaps[w, r, c] & COLOUR_GAP:
                    for p in range(3):
                        values[k, 1 + p, r, c] = colour[w, r, c, p]
                        masks[k, 1 + p, r, c] = True
                if not gaps[w, r, c] & NORMAL_GAP:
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

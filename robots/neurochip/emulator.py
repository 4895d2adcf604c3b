"""Emulator of a digital linear-leak integrate-and-fire (LLIF) neuromorphic chip (thesis eq. 4.1).

Each tick t, for every neuron i (integer arithmetic throughout):

    Z+      = Z_t + sum_j w_ij * Y_t^j - lambda_i           (Y: spikes of axons and neurons at t)
    S_{t+1} = 1{Z+ >= alpha_i}
    Z_{t+1} = 0 if S_{t+1} else max(Z+, floor_i)           (reset to zero; floor None: unbounded)

Input axons are rate coded (eq. 4.2) with a deterministic integer phase accumulator: an axon with
rate q / Q spikes exactly q times in every Q ticks, evenly spread. Spike delivery is event driven
(only the fan-out of the axons and neurons that spiked is touched). Axons with one target (a feature
axon of one psi unit) are kept apart as a grid of steps and weights (`_Programme`), and add
`weight * spike` without a branch; integer sums do not depend on the order, so this changes no
potential. What the chip derives from a network (the checks, that layout) is kept for the next run of
the same network object, as a chip is programmed once and then fed new inputs. Inputs are added to
the potentials themselves, so the neuron update (leak, threshold, reset or floor, as a product rather
than a select, which vectorises) reads and writes one 32-bit word per neuron; the chip check bounds a
potential plus one tick's input within 32 bits. The neurons that fired are listed eight flags at a
time (a quiet word costs one test), and spike counts are kept from that list. A parallel loop over one
tick's neurons was slower on 2 cores: the per-tick thread hand-off costs more than it saves. A network
that falls into independent parts (no synapse between them) instead runs as two halves, each on a
thread for the whole run (`_parts`).

Energy model: every spike (neuron or input axon) costs `pj_per_spike` (45 pJ on the cited chip).
"""

from __future__ import annotations

import os
import threading
import weakref
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.spiking import SpikingNetwork, SpikingRun

RATE_RESOLUTION = 256  # Q: axon rates are q / Q, q in 0..Q
NO_FLOOR = np.iinfo(np.int32).min // 2


@dataclass(frozen=True)
class ChipSpec:
    """The limits and costs of the emulated chip (defaults: the cited 45 nm IBM core, 2011)."""

    cardinality: int = 4  # distinct non-zero weights per neuron
    weight_min: int = -256
    weight_max: int = 255
    max_neurons: int = 1 << 20
    pj_per_spike: float = 45.0
    tick_s: float = 1e-3

    def reach(self, net: SpikingNetwork) -> int:
        """The largest input one tick can bring a neuron (its fan-in times the largest weight magnitude)."""
        fan_in = int(np.bincount(net.weights.indices).max()) if net.weights.nnz else 0
        return fan_in * max(abs(self.weight_min), abs(self.weight_max))

    def distinct_weights(self, net: SpikingNetwork) -> np.ndarray:
        """SpikingNetwork.distinct_weights_per_neuron, in one pass over the synapses when the chip's weight
        range is narrow enough for a bit set per neuron (the weights must already lie in that range)."""
        span = self.weight_max - self.weight_min + 1
        if span > 4096 or not net.weights.nnz:
            return net.distinct_weights_per_neuron()
        w = net.weights
        offset = w.data.astype(np.int64) - self.weight_min
        return _distinct(w.indices, offset, -self.weight_min, net.n_neurons, (span + 63) // 64)

    def check(self, net: SpikingNetwork) -> None:
        """Refuse a network that breaks the chip's limits, saying which limit and where."""
        if net.n_neurons > self.max_neurons:
            raise BadInputError(f"network has {net.n_neurons} neurons; the chip holds at most {self.max_neurons}")
        weights = net.weights
        w = weights.data
        if w.size and (w.min() < self.weight_min or w.max() > self.weight_max):
            raise BadInputError(
                f"synaptic weights span [{w.min()}, {w.max()}]; the chip allows [{self.weight_min}, {self.weight_max}]"
            )
        fan_in = np.bincount(weights.indices, minlength=net.n_neurons) if w.size else np.zeros(1, np.int64)
        if self.reach(net) + _span(net) >= 1 << 31:
            worst = int(np.argmax(fan_in))
            raise BadInputError(
                f"neuron {worst} has {int(fan_in[worst])} synapses: one tick's input could overflow the chip's "
                "32-bit potential"
            )
        distinct = self.distinct_weights(net)
        if distinct.size and distinct.max() > self.cardinality:
            worst = int(np.argmax(distinct))
            raise BadInputError(
                f"neuron {worst} receives {int(distinct[worst])} distinct non-zero weights; the chip allows "
                f"{self.cardinality} per neuron (raise --cardinality or retrain with fewer weights)"
            )


@numba.njit(cache=True)
def _distinct(target, offset, zero, n, words):
    """Distinct non-zero weights per target neuron, from each synapse's target and weight - weight_min
    (`zero`: that of a zero weight), with one bit per possible weight and neuron."""
    seen = np.zeros((n, words), np.uint64)
    count = np.zeros(n, np.int64)
    for k in range(target.shape[0]):
        b = offset[k]
        if b == zero:
            continue
        t = target[k]
        bit = np.uint64(1) << np.uint64(b & 63)
        if (seen[t, b >> 6] & bit) == 0:
            seen[t, b >> 6] |= bit
            count[t] += 1
    return count


@numba.njit(cache=True)
def _deliver(z, ptr, idx, w, source):
    for k in range(ptr[source], ptr[source + 1]):
        z[idx[k]] += w[k]
    return ptr[source + 1] - ptr[source]


@numba.njit(cache=True)
def _update(z, thr, leak, floor, spiked, unit):
    """Leak, threshold, reset or floor, branch-free (a product, not a select): it vectorises. `unit` is 1
    in the potentials' type (float32 keeps the lanes 32 bits wide)."""
    for i in range(z.shape[0]):
        v = z[i] - leak[i]
        fire = v >= thr[i]
        z[i] = max(v, floor[i]) * (unit - fire)
        spiked[i] = fire


@numba.njit(cache=True)
def _how_many(spiked):
    """The number of set flags: eight at a time, as 64-bit words added bytewise (at most 255 words before
    the bytes are folded, so no byte carries), which vectorises."""
    n = spiked.shape[0]
    words = spiked[: n - n % 8].view(np.uint64)
    total = 0
    for start in range(0, words.shape[0], 255):
        acc = np.uint64(0)
        for b in range(start, min(start + 255, words.shape[0])):
            acc += words[b]
        for _ in range(8):
            total += int(acc & np.uint64(0xFF))
            acc >>= np.uint64(8)
    for i in range(n - n % 8, n):
        total += spiked[i]
    return total


@numba.njit(cache=True)
def _list_fired(spiked, fired):
    """Write the indices of the neurons that fired into `fired`, return how many: eight flags at a time
    (as one 64-bit word), so that the quiet ones cost one test; within a word, branch-free."""
    n = spiked.shape[0]
    words = spiked[: n - n % 8].view(np.uint64)
    n_fired = 0
    for b in range(words.shape[0]):
        if words[b] != 0:
            for i in range(8 * b, 8 * b + 8):
                fired[n_fired] = i
                n_fired += spiked[i]
    for i in range(n - n % 8, n):
        fired[n_fired] = i
        n_fired += spiked[i]
    return n_fired


@numba.njit(cache=True, nogil=True)
def _run(ticks, count_from, z, thr, leak, floor, ptr, idx, w, resolution, rec, pot_trace, spk_trace, one, other, unit):
    """`one`: the one-target axons as (steps, weights) grids (ranks, columns) and each column's target;
    `other`: (axon, step) of the rest (no target or several). Phases start at zero. Inputs are added to the
    potentials themselves (Z + sum w Y, then the leak): the chip check keeps that sum within 32 bits. The
    one-target axons' spikes are not counted here: each spikes (ticks * step) // resolution times."""
    one_q, one_w, one_target = one
    other_axon, other_q = other
    n_axons = ptr.shape[0] - 1 - z.shape[0]
    n = z.shape[0]
    recurrent = ptr[n_axons + n] > ptr[n_axons]  # any synapse from a neuron: only then list who fired
    spiked = np.zeros(n, np.uint8)  # S_t, as flags
    fired = np.empty(n, np.int32)  # the neurons of S_t, so that delivery and counting touch only those
    n_fired = 0
    counts = np.zeros(n, np.int32)
    one_phase = np.zeros_like(one_q)
    column_in = np.zeros(one_q.shape[1], z.dtype)
    res = np.int32(resolution)
    zero = unit - unit
    other_phase = np.zeros(other_q.shape[0], np.int32)
    axon_spikes = 0
    neuron_spikes = 0
    events = 0
    for t in range(ticks):
        for r in range(one_q.shape[0]):  # Y_t of the one-target axons, rank by rank, without a branch
            for c in range(one_q.shape[1]):
                p = one_phase[r, c] + one_q[r, c]
                spike = p >= res
                one_phase[r, c] = p - res * spike
                column_in[c] += one_w[r, c] * (unit * spike)
        for c in range(one_q.shape[1]):  # ... and their inputs, one add per column
            z[one_target[c]] += column_in[c]
            column_in[c] = zero
        for j in range(other_q.shape[0]):  # Y_t of the other axons
            p = other_phase[j] + other_q[j]
            spike = p >= resolution
            other_phase[j] = p - resolution * spike
            if spike:
                axon_spikes += 1
                events += _deliver(z, ptr, idx, w, other_axon[j])
        for f in range(n_fired):  # Y_t of the neurons (S_t, fired last tick)
            events += _deliver(z, ptr, idx, w, n_axons + fired[f])
        _update(z, thr, leak, floor, spiked, unit)
        now = _how_many(spiked)
        neuron_spikes += now
        n_fired = _list_fired(spiked, fired) if recurrent and now else 0  # the sources of the next tick
        if t >= count_from and now:
            if n_fired and n_fired * 16 < n:  # few: count them one by one
                for f in range(n_fired):
                    counts[fired[f]] += 1
            else:  # many: one pass over the flags
                for i in range(n):
                    counts[i] += spiked[i]
        for r in range(rec.shape[0]):
            pot_trace[t, r] = z[rec[r]]
            spk_trace[t, r] = spiked[rec[r]]
    return counts, neuron_spikes, axon_spikes, events


def _span(net: SpikingNetwork) -> int:
    """The largest magnitude a stored potential takes (it lies in [min(floor, 0), max(threshold, floor)])."""
    floor = np.full(1, NO_FLOOR) if net.floor is None else net.floor
    lo = min(int(floor.min(initial=0)), 0)
    hi = max(int(net.threshold.max(initial=0)), int(floor.max(initial=0)))
    return max(-lo, hi)


EXACT_FLOAT32 = 1 << 24  # float32 holds every integer of at most this magnitude


def _exact_type(net: SpikingNetwork, reach: int, z0: np.ndarray, floor: np.ndarray, ticks: int) -> type:
    """float32 where no potential of this run can leave +-2^24 (so float32 arithmetic is the integer
    arithmetic, in SIMD lanes as wide as int32's without widening), else int32. A potential lies in
    [lowest, highest] (a floor below what `ticks` of inputs and leak can reach does not count), and the
    input and leak of one tick are added to it before the threshold."""
    if net.n_neurons == 0:
        return np.float32
    leak = net.leak.astype(np.int64)
    lowest = np.maximum(floor, np.minimum(z0, 0) - ticks * (reach + np.maximum(leak, 0)))
    highest = np.maximum(np.maximum(net.threshold.astype(np.int64), floor), z0)
    bound = max(-int(lowest.min()), int(highest.max())) + reach + int(np.abs(leak).max())
    return np.float32 if bound <= EXACT_FLOAT32 else np.int32


@numba.njit(cache=True)
def _interleaved(targets, n_targets):
    """An order of the one-target axons in rounds, each round in target order with at most one axon per
    target: one target's adds then never follow each other (a chain of dependent adds is what a sorted
    order costs) and each round walks the potentials in order. Two counting sorts (by target, then by
    rank within the target), both stable."""
    n = targets.shape[0]
    start = np.zeros(n_targets + 1, np.int64)
    for j in range(n):
        start[targets[j] + 1] += 1
    most = start.max() if n else 0
    start = np.cumsum(start)
    by_target = np.empty(n, np.int64)
    fill = start.copy()
    for j in range(n):
        by_target[fill[targets[j]]] = j
        fill[targets[j]] += 1
    per_rank = np.zeros(most + 1, np.int64)
    for k in range(n):
        per_rank[k - start[targets[by_target[k]]] + 1] += 1
    slot = np.cumsum(per_rank)
    out = np.empty(n, np.int64)
    for k in range(n):
        rank = k - start[targets[by_target[k]]]
        out[slot[rank]] = by_target[k]
        slot[rank] += 1
    return out


def rates_to_phase_steps(rates: np.ndarray, resolution: int = RATE_RESOLUTION) -> np.ndarray:
    """Axon rates in [0, 1] (eq. 4.2's spike probability per tick) to integer phase steps q."""
    rates = np.asarray(rates, dtype=float)
    if not np.all(np.isfinite(rates)):
        raise BadInputError("axon rates must be finite")
    return np.round(np.clip(rates, 0.0, 1.0) * resolution).astype(np.int64)


@dataclass
class _Programme:
    """What the chip keeps of a network once it is loaded (checked against the spec, laid out for `_run`),
    so that a network run again with new axon rates (a frame of the obstacle pipeline) is not prepared
    again. The one-target axons form a grid: in the dense layout one column per target and one row per
    rank among that target's axons (padded with silent axons, at most a quarter more), so that a tick adds
    each target's input once; otherwise one row, in `_interleaved` order."""

    reach: int
    floor: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray
    single: np.ndarray  # the one-target axons
    slot: np.ndarray  # ... and where each sits in the flattened grid
    grid: tuple[int, int]
    targets: np.ndarray  # each column's target
    rest: np.ndarray  # the other axons
    weights: dict  # dtype: (the synapses' weights, the grid of one-target weights)
    split: tuple | None = None  # (parts, silent axons) of `_parts`, found on the first run on two threads

    def weights_as(self, dtype: type, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if dtype not in self.weights:
            w = data.astype(dtype)
            grid = np.zeros(self.grid[0] * self.grid[1], dtype)
            grid[self.slot] = w[self.ptr[self.single]]
            self.weights[dtype] = (w, grid.reshape(self.grid))
        return self.weights[dtype]


_PROGRAMMES: dict = {}  # (id of the network, spec): (a weak reference to it, its programme)
_PROGRAMMES_LOCK = threading.Lock()  # the halves of a network are loaded from two threads at once


def _programme(net: SpikingNetwork, spec: ChipSpec) -> _Programme:
    """`net`'s programme on a chip of `spec` (made once)."""
    with _PROGRAMMES_LOCK:
        return _load(net, spec)


def _load(net: SpikingNetwork, spec: ChipSpec) -> _Programme:
    key = (id(net), spec)
    held = _PROGRAMMES.get(key)
    if held is not None and held[0]() is net:
        return held[1]
    spec.check(net)
    w = net.weights
    ptr, idx = w.indptr.astype(np.int64), w.indices.astype(np.int64)
    fan_out = np.diff(ptr[: net.n_axons + 1])
    single, rest = np.flatnonzero(fan_out == 1), np.flatnonzero(fan_out != 1)
    targets = idx[ptr[single]]
    slot, grid, columns = _one_target_grid(targets, net.n_neurons)
    floor = np.full(net.n_neurons, NO_FLOOR, np.int64) if net.floor is None else net.floor.astype(np.int64)
    made = _Programme(spec.reach(net), floor, ptr, idx, single, slot, grid, columns, rest, {})
    for stale in [k for k, (ref, _) in _PROGRAMMES.items() if ref() is None]:
        del _PROGRAMMES[stale]
    _PROGRAMMES[key] = (weakref.ref(net), made)
    return made


PARALLEL_MIN_NEURONS = 4096  # a network this large whose parts are independent runs them on two threads


def _parts(net: SpikingNetwork, ptr: np.ndarray, idx: np.ndarray) -> tuple[list | None, np.ndarray | None]:
    """The network as two independent halves (no synapse between them; found as the connected components
    of its synapse graph, shared out by size), each a network of its own, and the axons with no target;
    (None, None) where it is small or does not split evenly (a third of the work at least on each side).
    Like the cores of a chip, the halves then run side by side, with the same spikes as run together."""
    from scipy.sparse import coo_matrix  # noqa: PLC0415
    from scipy.sparse.csgraph import connected_components  # noqa: PLC0415

    n, a = net.n_neurons, net.n_axons
    if n < PARALLEL_MIN_NEURONS:
        return None, None
    source = np.repeat(np.arange(a + n), np.diff(ptr))
    graph = coo_matrix((np.ones(idx.size, np.int8), (a + idx, source)), shape=(a + n, a + n))
    _, component = connected_components(graph, directed=False)
    cost = np.bincount(component[a:], minlength=component.max() + 1).astype(np.int64)  # neurons ...
    cost += np.bincount(component[idx + a], minlength=cost.size)  # ... and synapses
    side, load = np.zeros(cost.size, np.int64), [0, 0]
    for c in np.argsort(-cost, kind="stable"):
        if cost[c]:
            side[c] = int(load[1] < load[0])
            load[side[c]] += int(cost[c])
    if min(load) * 3 < sum(load):
        return None, None
    parts = []
    for half in (0, 1):
        neurons = np.flatnonzero(side[component[a:]] == half)
        axons = np.flatnonzero((side[component[:a]] == half) & (np.diff(ptr[: a + 1]) > 0))
        weights = net.weights[neurons][:, np.concatenate([axons, a + neurons])]
        floor = None if net.floor is None else net.floor[neurons]
        parts.append((neurons, axons, SpikingNetwork(axons.size, net.threshold[neurons], net.leak[neurons],
                                                     weights.tocsc(), floor=floor)))  # fmt: skip
    return parts, np.flatnonzero(np.diff(ptr[: a + 1]) == 0)


@lru_cache(maxsize=1)
def _threads():
    from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

    return ThreadPoolExecutor(max_workers=2, thread_name_prefix="chip")


def _after_fork() -> None:
    """A forked child has none of the pool's threads, and the lock may have been held by one of them."""
    global _PROGRAMMES_LOCK
    _threads.cache_clear()
    _PROGRAMMES_LOCK = threading.Lock()


os.register_at_fork(after_in_child=_after_fork)


def _one_target_grid(targets: np.ndarray, n_neurons: int) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """(each axon's slot in the flattened grid, the grid's (rows, columns), each column's target)."""
    n = targets.size
    if n == 0:
        return np.zeros(0, np.int64), (1, 0), np.zeros(0, np.int64)
    columns, column_of, per = np.unique(targets, return_inverse=True, return_counts=True)
    rows = int(per.max())
    if 4 * rows * columns.size <= 5 * n:  # dense: padding at most a quarter
        by_column = np.argsort(column_of, kind="stable")
        rank = np.empty(n, np.int64)
        rank[by_column] = np.arange(n) - np.repeat(np.cumsum(per) - per, per)
        return rank * columns.size + column_of, (rows, columns.size), columns
    order = _interleaved(targets, n_neurons)
    slot = np.empty(n, np.int64)
    slot[order] = np.arange(n)
    return slot, (1, n), targets[order]


def _spikes_of(steps: np.ndarray, ticks: int) -> int:
    """All spikes of axons with these phase steps over `ticks`, phases from zero: (ticks * q) // Q each."""
    return int((ticks * np.asarray(steps, np.int64) // RATE_RESOLUTION).sum())


def run_network(
    net: SpikingNetwork,
    axon_rates: np.ndarray,
    ticks: int,
    spec: ChipSpec | None = None,
    record: np.ndarray | None = None,
    initial_potential: np.ndarray | None = None,
    count_from: int = 0,
    threads: int = 2,
) -> SpikingRun:
    """Run `net` for `ticks` with its axons rate coded at `axon_rates` (shape (A,), values in [0, 1]).

    `spike_counts` counts each neuron's spikes from tick `count_from` on (a read-out window); the totals
    (and the energy) count every spike of the run. `threads`: 2 runs a large network's independent halves
    side by side (`_parts`), 1 runs it as one; the spikes are the same.
    """
    spec = spec or ChipSpec()
    if threads not in (1, 2):
        raise BadInputError(f"threads must be 1 or 2, got {threads}")
    prog = _programme(net, spec)
    axon_rates = np.asarray(axon_rates, dtype=float).reshape(-1)
    if axon_rates.shape != (net.n_axons,):
        raise BadInputError(f"expected {net.n_axons} axon rates, got {axon_rates.shape[0]}")
    if ticks < 0:
        raise BadInputError("ticks must be >= 0")
    n = net.n_neurons
    z0 = np.zeros(n, np.int64)
    if initial_potential is not None:
        start = np.asarray(initial_potential)
        size = np.abs(np.asarray(start, float))
        if start.shape != (n,) or not np.all(np.isfinite(size) & (size + prog.reach < 1 << 31)):
            raise BadInputError(f"initial potentials must be {n} values within the chip's 32-bit range")
        z0[:] = start
    if threads == 2 and record is None and initial_potential is None:
        if prog.split is None:
            prog.split = _parts(net, prog.ptr, prog.idx)
        if prog.split[0] is not None:
            return _run_parts(*prog.split, net, axon_rates, ticks, spec, count_from)
    dtype = _exact_type(net, prog.reach, z0, prog.floor, ticks)
    rec = np.zeros(0, np.int64) if record is None else np.asarray(record, np.int64)
    pot = np.zeros((ticks, rec.size), np.int64)
    spk = np.zeros((ticks, rec.size), np.bool_)
    data, w_grid = prog.weights_as(dtype, net.weights.data)
    q = rates_to_phase_steps(axon_rates).astype(np.int32)
    q_grid = np.zeros(prog.grid[0] * prog.grid[1], np.int32)
    q_grid[prog.slot] = q[prog.single]
    counts, neuron_spikes, axon_spikes, events = _run(
        ticks,
        count_from,
        z0.astype(dtype),
        net.threshold.astype(dtype),
        net.leak.astype(dtype),
        prog.floor.astype(dtype),
        prog.ptr,
        prog.idx,
        data,
        RATE_RESOLUTION,
        rec,
        pot,
        spk,
        (q_grid.reshape(prog.grid), w_grid, prog.targets),
        (prog.rest, q[prog.rest]),
        dtype(1),
    )
    single_spikes = _spikes_of(q[prog.single], ticks)  # one synaptic event each
    axon_spikes, events = int(axon_spikes) + single_spikes, int(events) + single_spikes
    energy = (neuron_spikes + axon_spikes) * spec.pj_per_spike * 1e-12
    return SpikingRun(
        ticks=ticks,
        spike_counts=counts,
        count_from=count_from,
        neuron_spikes=int(neuron_spikes),
        axon_spikes=axon_spikes,
        synaptic_events=events,
        energy_j=float(energy),
        recorded=rec if rec.size else None,
        potentials=pot if rec.size else None,
        spikes=spk if rec.size else None,
    )


def _run_parts(parts: list, silent: np.ndarray, net: SpikingNetwork, axon_rates: np.ndarray, ticks: int,
               spec: ChipSpec, count_from: int) -> SpikingRun:  # fmt: skip
    """`run_network` of a network in independent parts: each on a thread, their counts put together."""
    runs = list(_threads().map(lambda part: run_network(part[2], axon_rates[part[1]], ticks, spec,
                                                        count_from=count_from, threads=1), parts))  # fmt: skip
    counts = np.zeros(net.n_neurons, np.int32)
    for (neurons, _, _), run in zip(parts, runs, strict=True):
        counts[neurons] = run.spike_counts
    silent = _spikes_of(rates_to_phase_steps(axon_rates[silent]), ticks)  # spikes that reach no one
    neuron_spikes = sum(r.neuron_spikes for r in runs)
    axon_spikes = sum(r.axon_spikes for r in runs) + silent
    return SpikingRun(
        ticks=ticks,
        spike_counts=counts,
        count_from=count_from,
        neuron_spikes=neuron_spikes,
        axon_spikes=axon_spikes,
        synaptic_events=sum(r.synaptic_events for r in runs),
        energy_j=float((neuron_spikes + axon_spikes) * spec.pj_per_spike * 1e-12),
    )

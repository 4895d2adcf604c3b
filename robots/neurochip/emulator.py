"""Emulator of a digital linear-leak integrate-and-fire (LLIF) neuromorphic chip (thesis eq. 4.1).

Each tick t, for every neuron i (integer arithmetic throughout):

    Z+      = Z_t + sum_j w_ij * Y_t^j - lambda_i           (Y: spikes of axons and neurons at t)
    S_{t+1} = 1{Z+ >= alpha_i}
    Z_{t+1} = 0 if S_{t+1} else max(Z+, floor_i)           (reset to zero; floor None: unbounded)

Input axons are rate coded (eq. 4.2) with a deterministic integer phase accumulator: an axon with
rate q / Q spikes exactly q times in every Q ticks, evenly spread. Spike delivery is event driven
(only the fan-out of the axons and neurons that spiked is touched). Axons with one target (a feature
axon of one psi unit) are kept apart, ordered by their target, with their phase, step, target and weight
side by side, and add `weight * spike` without a branch; integer sums do not depend on the order, so
this changes no potential. The neuron update is a branch-free serial pass over 32-bit state, followed by
a pass that lists the neurons that fired (a parallel loop was no faster on 2 cores: the per-tick thread
hand-off costs what it saves).

Energy model: every spike (neuron or input axon) costs `pj_per_spike` (45 pJ on the cited chip).
"""

from __future__ import annotations

from dataclasses import dataclass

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
        reach = int(fan_in.max()) * max(abs(self.weight_min), abs(self.weight_max))
        if reach >= 1 << 31:
            worst = int(np.argmax(fan_in))
            raise BadInputError(
                f"neuron {worst} has {int(fan_in[worst])} synapses: one tick's input could overflow the chip's "
                "32-bit accumulator"
            )
        distinct = net.distinct_weights_per_neuron()
        if distinct.size and distinct.max() > self.cardinality:
            worst = int(np.argmax(distinct))
            raise BadInputError(
                f"neuron {worst} receives {int(distinct[worst])} distinct non-zero weights; the chip allows "
                f"{self.cardinality} per neuron (raise --cardinality or retrain with fewer weights)"
            )


@numba.njit(cache=True)
def _deliver(acc, ptr, idx, w, source):
    for k in range(ptr[source], ptr[source + 1]):
        acc[idx[k]] += w[k]
    return ptr[source + 1] - ptr[source]


@numba.njit(cache=True)
def _run(ticks, count_from, z, thr, leak, floor, ptr, idx, w, resolution, rec, pot_trace, spk_trace, one, other):
    """`one`: (step, target, weight) of the one-target axons, ordered by target; `other`: (axon, step) of
    the rest (no target or several). Phases start at zero."""
    one_q, one_target, one_w = one
    other_axon, other_q = other
    n_axons = ptr.shape[0] - 1 - z.shape[0]
    n = z.shape[0]
    acc = np.zeros(n, np.int32)
    spiked = np.zeros(n, np.bool_)  # S_t, kept for the recorded neurons' traces
    fired = np.empty(n, np.int64)  # the neurons of S_t, so that delivery touches only those
    n_fired = 0
    counts = np.zeros(n, np.int32)
    one_phase = np.zeros(one_q.shape[0], np.int32)
    one_in = np.zeros(one_q.shape[0], np.int32)
    other_phase = np.zeros(other_q.shape[0], np.int32)
    axon_spikes = 0
    neuron_spikes = 0
    events = 0
    for t in range(ticks):
        one_spikes = 0
        for j in range(one_q.shape[0]):  # Y_t of the one-target axons, without a branch: it vectorises
            p = one_phase[j] + one_q[j]
            spike = np.int32(p >= resolution)
            one_phase[j] = p - resolution * spike
            one_spikes += spike
            one_in[j] = one_w[j] * spike
        for j in range(one_q.shape[0]):  # ... and their inputs, added in the order of their targets
            acc[one_target[j]] += one_in[j]
        axon_spikes += one_spikes
        events += one_spikes
        for j in range(other_q.shape[0]):  # Y_t of the other axons
            p = other_phase[j] + other_q[j]
            spike = p >= resolution
            other_phase[j] = p - resolution * spike
            if spike:
                axon_spikes += 1
                events += _deliver(acc, ptr, idx, w, other_axon[j])
        for f in range(n_fired):  # Y_t of the neurons (S_t, fired last tick)
            events += _deliver(acc, ptr, idx, w, n_axons + fired[f])
        count = t >= count_from
        for i in range(n):  # integrate, leak, threshold, reset or floor: branch-free, so it vectorises
            v = np.int64(z[i]) + acc[i] - leak[i]  # 64-bit sum; what is stored lies in [floor, threshold)
            acc[i] = 0
            fire = v >= thr[i]
            z[i] = 0 if fire else max(v, floor[i])
            spiked[i] = fire
            counts[i] += fire and count
        n_fired = 0
        for i in range(n):  # list S_{t+1} without a branch: write always, advance on a spike
            fired[n_fired] = i
            n_fired += spiked[i]
        neuron_spikes += n_fired
        for r in range(rec.shape[0]):
            pot_trace[t, r] = z[rec[r]]
            spk_trace[t, r] = spiked[rec[r]]
    return counts, neuron_spikes, axon_spikes, events


def rates_to_phase_steps(rates: np.ndarray, resolution: int = RATE_RESOLUTION) -> np.ndarray:
    """Axon rates in [0, 1] (eq. 4.2's spike probability per tick) to integer phase steps q."""
    rates = np.asarray(rates, dtype=float)
    if not np.all(np.isfinite(rates)):
        raise BadInputError("axon rates must be finite")
    return np.round(np.clip(rates, 0.0, 1.0) * resolution).astype(np.int64)


def run_network(
    net: SpikingNetwork,
    axon_rates: np.ndarray,
    ticks: int,
    spec: ChipSpec | None = None,
    record: np.ndarray | None = None,
    initial_potential: np.ndarray | None = None,
    count_from: int = 0,
) -> SpikingRun:
    """Run `net` for `ticks` with its axons rate coded at `axon_rates` (shape (A,), values in [0, 1]).

    `spike_counts` counts each neuron's spikes from tick `count_from` on (a read-out window); the totals
    (and the energy) count every spike of the run.
    """
    spec = spec or ChipSpec()
    spec.check(net)
    axon_rates = np.asarray(axon_rates, dtype=float).reshape(-1)
    if axon_rates.shape != (net.n_axons,):
        raise BadInputError(f"expected {net.n_axons} axon rates, got {axon_rates.shape[0]}")
    if ticks < 0:
        raise BadInputError("ticks must be >= 0")
    n = net.n_neurons
    z = np.zeros(n, np.int32)
    if initial_potential is not None:
        start = np.asarray(initial_potential)
        if start.shape != (n,) or not np.all(np.abs(start) < 1 << 31):
            raise BadInputError(f"initial potentials must be {n} values within the chip's 32-bit range")
        z[:] = start
    floor = np.full(n, NO_FLOOR, np.int32) if net.floor is None else net.floor.astype(np.int32)
    rec = np.zeros(0, np.int64) if record is None else np.asarray(record, np.int64)
    pot = np.zeros((ticks, rec.size), np.int64)
    spk = np.zeros((ticks, rec.size), np.bool_)
    w = net.weights
    ptr, idx, data = w.indptr.astype(np.int64), w.indices.astype(np.int64), w.data.astype(np.int32)
    q = rates_to_phase_steps(axon_rates).astype(np.int32)
    fan_out = np.diff(ptr[: net.n_axons + 1])
    single = np.flatnonzero(fan_out == 1)
    single = single[np.argsort(idx[ptr[single]], kind="stable")]  # by target: the adds walk acc in order
    rest = np.flatnonzero(fan_out != 1)
    counts, neuron_spikes, axon_spikes, events = _run(
        ticks,
        count_from,
        z,
        net.threshold.astype(np.int32),
        net.leak.astype(np.int32),
        floor,
        ptr,
        idx,
        data,
        RATE_RESOLUTION,
        rec,
        pot,
        spk,
        (q[single], idx[ptr[single]], data[ptr[single]]),
        (rest, q[rest]),
    )
    energy = (neuron_spikes + axon_spikes) * spec.pj_per_spike * 1e-12
    return SpikingRun(
        ticks=ticks,
        spike_counts=counts,
        count_from=count_from,
        neuron_spikes=int(neuron_spikes),
        axon_spikes=int(axon_spikes),
        synaptic_events=int(events),
        energy_j=float(energy),
        recorded=rec if rec.size else None,
        potentials=pot if rec.size else None,
        spikes=spk if rec.size else None,
    )

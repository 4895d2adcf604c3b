"""Spiking networks as plain data: what a task builds and a `spiking_compute` backend runs.

A network has A input axons and N linear-leak integrate-and-fire neurons (thesis eq. 4.1). Synapses
form an integer matrix W of shape (N, A + N): W[i, j] is the weight from source j (axons first, then
neurons) to neuron i. Potentials, thresholds, leaks and weights are integers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from dlrobo.errors import BadInputError


@dataclass(frozen=True)
class SpikingNetwork:
    n_axons: int
    threshold: np.ndarray  # (N,) int32, alpha_i > 0
    leak: np.ndarray  # (N,) int32, lambda_i (negative: a constant drive)
    weights: sp.csc_matrix  # (N, A + N) int32; column j = outgoing synapses of source j
    floor: np.ndarray | None = None  # (N,) int32 lower bound of the potential; None: unbounded (eq. 4.1)
    names: dict[str, slice] = field(default_factory=dict)  # named neuron groups, e.g. {"psi": slice(0, 100)}

    def __post_init__(self) -> None:
        n = int(np.asarray(self.threshold).shape[0])
        w = sp.csc_matrix(self.weights)
        if w.shape != (n, self.n_axons + n):
            raise BadInputError(f"weights must be (N, A+N) = ({n}, {self.n_axons + n}), got {w.shape}")
        for name, values in (("threshold", self.threshold), ("leak", self.leak), ("weights", w.data)):
            values = np.asarray(values)
            if values.dtype.kind in "iub":  # integers already
                continue
            if values.size and not np.all(np.isfinite(values)):
                raise BadInputError(f"spiking network {name} must be finite")
            if values.size and not np.allclose(values, np.round(values)):
                raise BadInputError(f"spiking network {name} must be integers (the chip has no fractions)")
        if np.asarray(self.leak).shape != (n,):
            raise BadInputError("one leak per neuron is needed")
        if np.any(np.asarray(self.threshold) <= 0):
            raise BadInputError("every neuron threshold must be a positive integer")
        w = sp.csc_matrix((w.data.astype(np.int32), w.indices, w.indptr), shape=w.shape)
        w.eliminate_zeros()
        w.sort_indices()
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "threshold", np.asarray(self.threshold, dtype=np.int32))
        object.__setattr__(self, "leak", np.asarray(self.leak, dtype=np.int32))
        if self.floor is not None:
            object.__setattr__(self, "floor", np.broadcast_to(np.asarray(self.floor, np.int32), (n,)).copy())

    @property
    def n_neurons(self) -> int:
        return int(self.threshold.shape[0])

    def distinct_weights_per_neuron(self) -> np.ndarray:
        """How many distinct non-zero weight values each neuron receives (the chip's cardinality)."""
        rows = self.weights.tocsr()
        row_of = np.repeat(np.arange(self.n_neurons, dtype=np.int64), np.diff(rows.indptr))
        keys = np.sort((row_of << 32) + (rows.data.astype(np.int64) + (1 << 31)))  # (row, weight) pairs
        first = np.ones(keys.size, dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        r = keys >> 32
        return np.bincount(r[first], minlength=self.n_neurons)


@dataclass(frozen=True)
class SpikingRun:
    """What a run returned: spike counts per neuron, totals, and optional traces of recorded neurons."""

    ticks: int
    spike_counts: np.ndarray  # (N,) spikes of each neuron in the read-out window
    count_from: int
    neuron_spikes: int
    axon_spikes: int
    synaptic_events: int  # deliveries of a spike along one synapse
    energy_j: float  # by the chip's energy model
    recorded: np.ndarray | None = None  # indices of recorded neurons
    potentials: np.ndarray | None = None  # (ticks, len(recorded)) potential after each tick
    spikes: np.ndarray | None = None  # (ticks, len(recorded)) bool

    @property
    def rates(self) -> np.ndarray:
        """Spikes per tick of each neuron over the read-out window."""
        return self.spike_counts / max(self.ticks - self.count_from, 1)

    def power_w(self, frames_per_s: float) -> float:
        """Average power when one such run happens per frame at `frames_per_s`."""
        return self.energy_j * frames_per_s

"""MRF inference by loopy belief propagation in log space (thesis sec. 4.4.2), three ways:

* `local_labels`: the local association term alone (logistic classifier, sigma(theta^T x) > 1/2);
* `float_bp`: the reference, eqs. 4.11-4.12 iterated in floating point;
* `spiking_bp`: eqs. 4.13-4.14 as LLIF neurons run on a `spiking_compute` backend (the neurochip).

Log-probabilities with additive smoothing live in [log eps, 0]; both BP forms work in "rate units"
r = (log p - log eps) / (-log eps) in [0, 1], which a neuron's spike rate carries (eq. 4.2).

Rate coding on this chip. Eq. 4.1 resets the potential to zero, so the surplus above the threshold is
lost at every spike and the rate is 1 / ceil(alpha / x), not x / alpha; the ramp of eq. 4.2 holds only
for drives well below the threshold. The network therefore carries a BP value u as u / R spikes per tick
(R = `rate_scale`): thresholds are R times the full-scale drive, and decays are divided by R. The read-out
is R times the spike rate over the last part of the run. A neuron still saturates only at one spike per
tick, i.e. at R in BP units, and carries R / ceil(R / v) for a steady drive v: values above 1 (very
confident regions) are not clipped at 1 on the chip. `chip_reference_bp` is the float BP through that same
rate curve, against which the spiking run is checked; `float_bp` is eq. 4.12 itself.
With w the self, neighbour and decay constants as fractions of the threshold alpha (sec. 4.4.5), one
BP sweep is

    r_mu_i <- clip(w_ii * r_psi_i + w_ij * sum_{j in N(i)} r_mu_j - lambda, 0, 1)         (eq. 4.14)

the ramp g(x, alpha) of eq. 4.2 standing for the thresholded linear g_mu. The psi units carry
log psi_s = max(log eps, log sigma(theta^T x)) (eq. 4.11); on the chip it is the ramp g_psi fitted to
that log-sigmoid (eq. 4.13). A region is an obstacle when its mu rate exceeds `threshold`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.sparse as sp

from dlrobo_avoid.features import RegionGrid
from dlrobo_avoid.model import ObstacleModel


@dataclass(frozen=True)
class BPSettings:
    epsilon: float = 0.01  # additive smoothing: log-probabilities never fall below log eps
    alpha: int = 256  # threshold of the mu neurons
    self_weight: float = 0.95  # w_ii / alpha: slightly below the threshold
    neighbour_weight: float = 0.15  # w_ij / alpha, 4-way: 10-20 %
    decay: float = 0.075  # lambda / alpha: 5-10 %
    ticks: int = 240
    readout_from: float = 0.5  # spikes count from this fraction of the run on
    threshold: float = 0.5  # mu rate above which a region is an obstacle
    psi_alpha: int = 128  # psi drive per tick at g_psi = 1 (resolution of g_psi)
    rate_scale: int = 6  # R: a BP value u in [0, 1] is carried as u / R spikes per tick

    def tuned(self, **changes: Any) -> BPSettings:
        return replace(self, **changes)


# -- the psi term -----------------------------------------------------------------------------------------
def psi_rates(logits: np.ndarray, epsilon: float) -> np.ndarray:
    """Eq. 4.11 in rate units: (max(log eps, log sigma(x)) - log eps) / (-log eps)."""
    c = -np.log(epsilon)
    log_sigmoid = -np.logaddexp(0.0, -logits)
    return (np.maximum(-c, log_sigmoid) + c) / c


@lru_cache(maxsize=8)
def log_sigmoid_ramp(epsilon: float) -> tuple[float, float]:
    """(x0, x1) of the ramp clip((x - x0) / (x1 - x0), 0, 1) that best fits `psi_rates` (least squares)."""
    c = -np.log(epsilon)
    x = np.linspace(-2 * c, c, 1201)
    target = psi_rates(x, epsilon)
    best = (np.inf, -c, 0.0)
    for x0 in np.linspace(-1.5 * c, -0.5 * c, 61):
        for x1 in np.linspace(-0.2 * c, 0.8 * c, 61):
            err = float(np.sum((np.clip((x - x0) / (x1 - x0), 0, 1) - target) ** 2))
            if err < best[0]:
                best = (err, float(x0), float(x1))
    return best[1], best[2]


def psi_rates_ramp(logits: np.ndarray, epsilon: float) -> np.ndarray:
    """g_psi: the linear ramp fitted to the smoothed log-sigmoid (eq. 4.13)."""
    x0, x1 = log_sigmoid_ramp(epsilon)
    return np.clip((logits - x0) / (x1 - x0), 0.0, 1.0)


# -- local and float BP -------------------------------------------------------------------------------------
def chip_rate(value: np.ndarray, rate_scale: int) -> np.ndarray:
    """The BP value a reset-to-zero LLIF neuron carries for a steady drive `value` (BP units): it fires
    every ceil(R / value) ticks, so it carries R / ceil(R / value), saturating at R (one spike per tick)."""
    v = np.asarray(value, dtype=np.float64)
    with np.errstate(divide="ignore"):
        period = np.ceil(np.where(v > 0, rate_scale / np.maximum(v, 1e-12), np.inf) - 1e-9)
    return np.where(v > 0, rate_scale / np.maximum(period, 1.0), 0.0)


def chip_reference_bp(logits: np.ndarray, settings: BPSettings, max_sweeps: int = 500) -> np.ndarray:
    """Float BP as the chip computes it: the g_psi ramp, and every unit's value passed through the
    reset-to-zero rate curve `chip_rate` (eqs. 4.13-4.14 on this chip); read out clipped at 1."""
    s, r = settings, settings.rate_scale
    x0, x1 = log_sigmoid_ramp(s.epsilon)
    psi = chip_rate((logits - x0) / (x1 - x0), r)
    mu = np.zeros_like(psi)
    for _ in range(max_sweeps):
        new = chip_rate(s.self_weight * psi + s.neighbour_weight * neighbour_sum(mu) - s.decay, r)
        if np.array_equal(new, mu):
            break
        mu = new
    return np.minimum(mu, 1.0)


def local_labels(logits: np.ndarray) -> np.ndarray:
    return logits > 0.0


def neighbour_sum(r: np.ndarray) -> np.ndarray:
    """Sum over the 4-way neighbours of each region (regions off the grid contribute nothing)."""
    out = np.zeros_like(r)
    out[1:] += r[:-1]
    out[:-1] += r[1:]
    out[:, 1:] += r[:, :-1]
    out[:, :-1] += r[:, 1:]
    return out


def float_bp(psi: np.ndarray, settings: BPSettings, max_sweeps: int = 500, tol: float = 1e-6) -> np.ndarray:
    """mu values at the fixed point of synchronous BP sweeps (eq. 4.12 in rate units), from mu = 0."""
    s = settings
    mu = np.zeros_like(psi, dtype=np.float64)
    for _ in range(max_sweeps):
        new = np.clip(s.self_weight * psi + s.neighbour_weight * neighbour_sum(mu) - s.decay, 0.0, 1.0)
        if np.max(np.abs(new - mu)) < tol:
            return new
        mu = new
    return mu


# -- spiking BP on the chip -----------------------------------------------------------------------------------
PSI_FLOOR = -(1 << 24)


@dataclass(frozen=True)
class BPNetwork:
    """The LLIF network of eqs. 4.13-4.14 for one frame: psi and mu neurons of each class model."""

    network: Any  # dlrobo.spiking.SpikingNetwork
    axon_rates: np.ndarray
    n_models: int
    grid: RegionGrid

    @property
    def regions(self) -> int:
        return self.grid.rows * self.grid.cols

    def mu_index(self, model: int) -> slice:
        start = (self.n_models + model) * self.regions
        return slice(start, start + self.regions)


def _neighbour_pairs(grid: RegionGrid) -> tuple[np.ndarray, np.ndarray]:
    idx = np.arange(grid.rows * grid.cols).reshape(grid.rows, grid.cols)
    pairs = [(idx[1:], idx[:-1]), (idx[:-1], idx[1:]), (idx[:, 1:], idx[:, :-1]), (idx[:, :-1], idx[:, 1:])]
    return np.concatenate([a.ravel() for a, _ in pairs]), np.concatenate([b.ravel() for _, b in pairs])


def build_bp_network(models: list[ObstacleModel], scaled: np.ndarray, settings: BPSettings) -> BPNetwork:
    """Wire psi units (input axons = the non-zero features of each region, weights theta) and mu units. The
    wiring depends on the models, the grid and the settings only, so it is made once (`_wiring`, cached by
    the models' contents) and a frame brings just its axon rates: the same network object every frame, which
    a backend may keep programmed."""
    grid = RegionGrid(scaled.shape[0], scaled.shape[1])
    key = tuple(_fingerprint(m) for m in models)
    network, gather = _wiring(key, (grid.rows, grid.cols), settings, tuple(models))
    flat = np.ascontiguousarray(scaled).reshape(-1)
    return BPNetwork(network, flat[gather] if gather.size else np.zeros(0), len(models), grid)


def _fingerprint(model: ObstacleModel) -> str:
    import hashlib  # noqa: PLC0415

    h = hashlib.sha1(np.ascontiguousarray(model.weights, np.float64).tobytes())
    h.update(np.ascontiguousarray(model.bias, np.float64).tobytes())
    return f"{model.weights.shape}:{h.hexdigest()}"


_WIRINGS: dict = {}


def _wiring(key: tuple, shape: tuple[int, int], settings: BPSettings, models: tuple) -> tuple[Any, np.ndarray]:
    """(the network, the index of each axon's feature in the frame's flattened (rows, cols, F) features)
    of models whose contents are `key`; the last few are kept."""
    found = _WIRINGS.get((key, shape, settings))
    if found is None:
        found = _wire(list(models), RegionGrid(*shape), settings)
        if len(_WIRINGS) >= 8:
            _WIRINGS.pop(next(iter(_WIRINGS)))
        _WIRINGS[(key, shape, settings)] = found
    return found


def _wire(models: list[ObstacleModel], grid: RegionGrid, settings: BPSettings) -> tuple[Any, np.ndarray]:
    from dlrobo.spiking import SpikingNetwork  # noqa: PLC0415

    n_reg = grid.rows * grid.cols
    n_models = len(models)
    n_neurons = 2 * n_models * n_reg
    x0, x1 = log_sigmoid_ramp(settings.epsilon)
    rows, cols, vals, gather = [], [], [], []
    threshold = np.zeros(n_neurons, np.int64)
    leak = np.zeros(n_neurons, np.int64)
    n_axons = 0
    region_of_row = np.repeat(np.arange(grid.rows), grid.cols)
    n_features = models[0].weights.shape[1] if models else 0
    for m, model in enumerate(models):
        band_of_region = model.band_rows(grid)[region_of_row]
        scale = settings.psi_alpha / (x1 - x0)
        biggest = float(np.abs(model.weights).max())
        if biggest * scale > 255:
            scale = 255 / biggest
        q_weights = np.round(model.weights * scale).astype(np.int64)
        psi = np.arange(m * n_reg, (m + 1) * n_reg)
        threshold[psi] = max(1, round(settings.rate_scale * scale * (x1 - x0)))
        leak[psi] = -np.round(scale * (model.bias[band_of_region] - x0)).astype(np.int64)
        for b in range(model.bands):
            feats = np.flatnonzero(q_weights[b])
            regs = np.flatnonzero(band_of_region == b)
            if feats.size == 0 or regs.size == 0:
                continue
            axon_ids = n_axons + np.arange(regs.size * feats.size)
            rows.append(np.repeat(psi[regs], feats.size))
            cols.append(axon_ids)
            vals.append(np.tile(q_weights[b, feats], regs.size))
            gather.append((regs[:, None] * n_features + feats[None, :]).ravel())
            n_axons += axon_ids.size
    # columns in order, built as CSC directly (each axon has its one psi unit; each psi unit feeds its mu
    # unit; each mu unit its grid neighbours, in row order): no COO sort per frame
    alpha = settings.alpha
    src, dst = _neighbour_pairs(grid)
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    fan_out = np.bincount(src, minlength=n_reg)
    n_psi = n_models * n_reg
    psi_rows = (n_models + np.arange(n_models)[:, None]) * n_reg + np.arange(n_reg)  # psi i -> its mu
    mu_rows = (n_models + np.arange(n_models)[:, None]) * n_reg + dst  # mu's neighbours, per model
    indices = np.concatenate([*rows, psi_rows.ravel(), mu_rows.ravel()]) if rows else np.zeros(0, np.int64)
    data = np.concatenate([
        *vals,
        np.full(n_psi, round(settings.self_weight * alpha)),
        np.full(n_models * src.size, round(settings.neighbour_weight * alpha)),
    ])  # fmt: skip
    counts = np.concatenate([np.ones(n_axons + n_psi, np.int64), np.tile(fan_out, n_models)])
    indptr = np.concatenate([[0], np.cumsum(counts)])
    for m in range(n_models):
        mu = (n_models + m) * n_reg + np.arange(n_reg)
        threshold[mu] = alpha
        leak[mu] = round(settings.decay * alpha / settings.rate_scale)
    weights = sp.csc_matrix((data, indices, indptr), shape=(n_neurons, n_axons + n_neurons))
    # psi units integrate signed synaptic input exactly (eq. 4.1 has no floor: a floor would rectify every
    # negative weight's spike and bias the rate upwards); mu units, whose inputs are non-negative, floor at 0
    floor = np.where(np.arange(n_neurons) < n_models * n_reg, PSI_FLOOR, 0)
    network = SpikingNetwork(
        n_axons=n_axons,
        threshold=threshold,
        leak=leak,
        weights=weights,
        floor=floor,
        names={"psi": slice(0, n_models * n_reg), "mu": slice(n_models * n_reg, n_neurons)},
    )
    return network, np.concatenate(gather) if gather else np.zeros(0, np.int64)


def spiking_bp(
    backend: Any,
    models: list[ObstacleModel],
    scaled: np.ndarray,
    settings: BPSettings,
    record: np.ndarray | None = None,
) -> tuple[np.ndarray, Any, BPNetwork]:
    """(mu values in BP units (models, rows, cols), the run, the network) of one frame on a spiking backend."""
    bp = build_bp_network(models, scaled, settings)
    run = backend.run_spiking(
        bp.network,
        bp.axon_rates,
        settings.ticks,
        count_from=int(settings.ticks * settings.readout_from),
        record=record,
    )
    rates = np.stack([run.rates[bp.mu_index(m)].reshape(bp.grid.rows, bp.grid.cols) for m in range(len(models))])
    return np.minimum(rates * settings.rate_scale, 1.0), run, bp

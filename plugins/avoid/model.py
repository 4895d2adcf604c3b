"""Local association models (thesis sec. 4.4.1): L1-regularised logistic regression per obstacle class.

A model maps a region's 110 scaled features to an obstacle logit theta^T x + b. With spatially varying
models (sec. 4.4.4) the image is divided vertically into three equal bands, each with its own theta.
The L1 strength beta is swept until the number of non-zero weights fits the cardinality the hardware
allows (110, 8, 5, 3 in Table 4.1). The L1 penalty then only chooses the features: the weights on that
support are refit with a weak L2 penalty (the "relaxed lasso"), because a penalty strong enough to keep
three weights also shrinks them towards zero and biases the logit towards the majority label, which
costs recall on thin obstacles; the zeros stay zeros, so the cardinality holds.

The chip's limit itself (sec. 4.3) is on distinct values: a neuron's weights take at most k unique non-zero
values. `fit_band_shared` meets it without dropping features (not the thesis's method; `avoid eval` reports
it beside the thesis's rows): the unconstrained model's weights are clustered in one dimension into k levels
plus a level pinned at zero (no synapse), and the k level values are refit by logistic regression on the
per-level sums of the features, theta^T x = sum_g v_g sum_{f in g} x_f.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from dlrobo_avoid.features import N_FEATURES, RegionGrid

MAX_TRAINING_REGIONS = 8_000  # per (class, band): a stratified sample keeps each fit within seconds
REFIT_C = 10.0  # inverse L2 strength of the refit on the chosen support


@dataclass(frozen=True)
class FeatureScaler:
    """Per-feature affine map onto [0, 1] (the spike-rate range of the chip's input axons)."""

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def fit(cls, features: np.ndarray) -> FeatureScaler:
        flat = features.reshape(-1, features.shape[-1])
        low, high = np.percentile(flat, 1, axis=0), np.percentile(flat, 99, axis=0)
        return cls(low.astype(np.float32), np.maximum(high, low + 1e-6).astype(np.float32))

    def __call__(self, features: np.ndarray) -> np.ndarray:
        return np.clip((features - self.low) / (self.high - self.low), 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class ObstacleModel:
    """theta (bands, F) and bias (bands,) over scaled features, for one class and cardinality."""

    obstacle_class: str
    cardinality: int
    weights: np.ndarray
    bias: np.ndarray
    beta: np.ndarray  # the L1 strength each band ended with

    @property
    def bands(self) -> int:
        return int(self.weights.shape[0])

    @property
    def spatially_varying(self) -> bool:
        return self.bands > 1

    def band_rows(self, grid: RegionGrid) -> np.ndarray:
        return grid.band_of_rows(self.bands)

    def logits(self, scaled: np.ndarray) -> np.ndarray:
        """(rows, cols) logits theta_band^T x + b_band of (rows, cols, F) scaled features."""
        grid = RegionGrid(scaled.shape[0], scaled.shape[1])
        band = self.band_rows(grid)
        return np.einsum("rcf,rf->rc", scaled, self.weights[band]) + self.bias[band][:, None]

    def nonzero(self) -> np.ndarray:
        return np.count_nonzero(self.weights, axis=1)


def _fit_l1(x: np.ndarray, y: np.ndarray, beta: float):
    from sklearn.linear_model import LogisticRegression  # noqa: PLC0415

    clf = LogisticRegression(l1_ratio=1.0, solver="liblinear", C=1.0 / beta, max_iter=400, tol=1e-4, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence and deprecation chatter of liblinear
        clf.fit(x, y)
    return clf.coef_.ravel().copy(), float(clf.intercept_[0])


def _refit(x: np.ndarray, y: np.ndarray, w: np.ndarray, b: float) -> tuple[np.ndarray, float]:
    """The weights on the support of w refit with a weak L2 penalty (module docstring)."""
    from sklearn.linear_model import LogisticRegression  # noqa: PLC0415

    support = np.flatnonzero(w)
    if support.size == 0:
        return w, b
    clf = LogisticRegression(C=REFIT_C, max_iter=1000).fit(x[:, support], y)
    out = np.zeros_like(w)
    out[support] = clf.coef_.ravel()
    return out, float(clf.intercept_[0])


def fit_band(x: np.ndarray, y: np.ndarray, cardinality: int, steps: int = 9) -> tuple[np.ndarray, float, float]:
    """Weights, bias and beta of the weakest L1 penalty whose model has <= `cardinality` non-zeros, the
    weights refit on that support."""
    w, b, beta = _l1_sweep(x, y, cardinality, steps)
    if np.isfinite(beta):
        w, b = _refit(x, y, w, b)
    return w, b, beta


def fit_band_shared(x: np.ndarray, y: np.ndarray, cardinality: int, sweeps: int = 100) -> tuple[np.ndarray, float]:
    """Weights taking at most `cardinality` distinct non-zero values, and the bias (module docstring)."""
    from sklearn.linear_model import LogisticRegression  # noqa: PLC0415

    if y.min() == y.max():
        return _l1_sweep(x, y, cardinality, 0)[:2]
    full = LogisticRegression(C=REFIT_C, max_iter=2000).fit(x, y)
    w = full.coef_.ravel()
    if np.unique(w[w != 0]).size <= cardinality:
        return w, float(full.intercept_[0])
    levels = np.concatenate([[0.0], np.quantile(w, np.linspace(0.0, 1.0, cardinality + 2)[1:-1])])
    for _ in range(sweeps):  # Lloyd's iterations with level 0 held at zero
        group = np.abs(w[:, None] - levels[None]).argmin(axis=1)
        new = np.array(
            [0.0] + [w[group == g].mean() if np.any(group == g) else levels[g] for g in range(1, len(levels))]
        )
        if np.allclose(new, levels):
            break
        levels = new
    used = [g for g in range(1, len(levels)) if np.any(group == g)]
    sums = np.stack([x[:, group == g].sum(axis=1) for g in used], axis=1)
    clf = LogisticRegression(C=REFIT_C, max_iter=2000).fit(sums, y)
    out = np.zeros_like(w)
    for g, value in zip(used, clf.coef_.ravel(), strict=True):
        out[group == g] = value
    return out, float(clf.intercept_[0])


def _l1_sweep(x: np.ndarray, y: np.ndarray, cardinality: int, steps: int) -> tuple[np.ndarray, float, float]:
    if y.min() == y.max():  # e.g. no obstacle ever seen in this band: a constant (smoothed prior) model
        prior = (y.sum() + 0.5) / (y.size + 1.0)
        return np.zeros(x.shape[1]), float(np.log(prior / (1 - prior))), float("inf")
    lo, hi = 0.0, 3.0  # log10 beta: beta = 1 (the unconstrained model) ... 1000
    w, b = _fit_l1(x, y, 10**lo)
    if np.count_nonzero(w) <= cardinality:
        return w, b, 10**lo
    best = None
    for _ in range(steps):  # bisection on log beta: nnz falls as beta grows
        mid = (lo + hi) / 2
        w, b = _fit_l1(x, y, 10**mid)
        if np.count_nonzero(w) <= cardinality:
            best, hi = (w, b, 10**mid), mid
        else:
            lo = mid
    if best is None:
        w, b = _fit_l1(x, y, 10**hi)
        best = (w, b, 10**hi)
    return best


def fit_model(
    obstacle_class: str,
    scaled: list[np.ndarray],
    labels: list[np.ndarray],
    cardinality: int,
    bands: int,
    seed: int = 0,
    shared: bool = False,
) -> ObstacleModel:
    """Train one class's model from (rows, cols, F) scaled features and (rows, cols) labels; `shared`:
    the cardinality is met by weight sharing instead of the L1 support (its beta is then 0)."""
    rng = np.random.default_rng(seed)
    weights = np.zeros((bands, N_FEATURES), np.float32)
    bias, beta = np.zeros(bands, np.float32), np.zeros(bands, np.float32)
    grid = RegionGrid(scaled[0].shape[0], scaled[0].shape[1])
    band = grid.band_of_rows(bands)
    for b in range(bands):
        x = np.concatenate([f[band == b].reshape(-1, N_FEATURES) for f in scaled])
        y = np.concatenate([lab[band == b].ravel() for lab in labels]).astype(int)
        if x.shape[0] > MAX_TRAINING_REGIONS:
            pick = _stratified(y, MAX_TRAINING_REGIONS, rng)
            x, y = x[pick], y[pick]
        w, c, s = (*fit_band_shared(x, y, cardinality), 0.0) if shared else fit_band(x, y, cardinality)
        weights[b], bias[b], beta[b] = w, c, s
    return ObstacleModel(obstacle_class, cardinality, weights, bias, beta)


def _stratified(y: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    pos, neg = np.flatnonzero(y == 1), np.flatnonzero(y == 0)
    n_pos = min(len(pos), max(n // 2, n - len(neg)))
    return np.concatenate(
        [rng.choice(pos, n_pos, replace=False), rng.choice(neg, min(len(neg), n - n_pos), replace=False)]
    )

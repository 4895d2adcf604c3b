"""The prediction baselines of sec. 3.8, on the same blocks and windows as DeepMPC.

Block models map (v(b), u(b+1)) -> x(b+1) in the scaled block features and are rolled out over the
horizon with their own predictions fed back, as the deep models are:
  Linear state-space   ridge regression (alpha chosen on the validation windows)
  GMM-linear           a Gaussian mixture over (input, output), predicting its conditional mean (a
                       mixture of local linear models; 8 full-covariance components)
  5-NN                 scikit-learn k-nearest-neighbour regression, k = 5 (the thesis's best)
  Gaussian process     exact GP regression (torch), RBF kernel, on 16 000 of the block pairs (length
                       scale and noise chosen on the validation windows)
ARMAX (statsmodels SARIMAX) works on the 100 Hz series: per axis, the per-sample displacement is
ARMA(2, 1) with the three forces as exogenous inputs, fitted on training cuts, filtered over a window's
0.7 s of past and forecast over its 0.5 s of known future forces. The Y axis is held by the robot's
stiffness and barely moves, so ARMAX keeps it at its last value.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, B, Cut

N_X = 3 * B


def rollout(predict: Callable[[np.ndarray], np.ndarray], v: np.ndarray, u: np.ndarray) -> np.ndarray:
    v_cur, preds = v[:, PAST_BLOCKS - 1], []
    for t in range(FUTURE_BLOCKS):
        u_next = u[:, PAST_BLOCKS + t]
        x_hat = predict(np.concatenate([v_cur, u_next], axis=1))
        preds.append(x_hat)
        v_cur = np.concatenate([x_hat, u_next], axis=1)
    return np.stack(preds, axis=1)


class LinearStateSpace:
    def fit(self, x: np.ndarray, y: np.ndarray, val: Callable[[object], float]) -> LinearStateSpace:
        from sklearn.linear_model import Ridge  # noqa: PLC0415

        best = None
        for alpha in (1e-3, 1e-1, 10.0):
            self.model = Ridge(alpha=alpha).fit(x, y)
            score = val(self)
            if best is None or score < best[0]:
                best = (score, self.model)
        self.model = best[1]
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.model.predict(x)


class KNearest:
    def __init__(self, k: int = 5) -> None:
        self.k = k

    def fit(self, x: np.ndarray, y: np.ndarray) -> KNearest:
        from sklearn.neighbors import KNeighborsRegressor  # noqa: PLC0415

        self.model = KNeighborsRegressor(n_neighbors=self.k).fit(x, y)
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.model.predict(x)


class GMMLinear:
    """Gaussian-mixture regression: E[y | x] under a mixture fitted to the joint (x, y)."""

    def __init__(self, components: int = 8, seed: int = 0) -> None:
        self.components, self.seed = components, seed

    def fit(self, x: np.ndarray, y: np.ndarray) -> GMMLinear:
        from sklearn.mixture import GaussianMixture  # noqa: PLC0415

        gmm = GaussianMixture(self.components, covariance_type="full", reg_covar=1e-3, random_state=self.seed)
        gmm.fit(np.concatenate([x, y], axis=1))
        d = x.shape[1]
        self.weights, self.mu_x, self.mu_y = np.log(gmm.weights_), gmm.means_[:, :d], gmm.means_[:, d:]
        self.chol, self.gain, self.logdet = [], [], []
        for cov in gmm.covariances_:
            sxx, syx = cov[:d, :d], cov[d:, :d]
            chol = np.linalg.cholesky(sxx)
            self.chol.append(chol)
            self.gain.append(np.linalg.solve(sxx, syx.T).T)
            self.logdet.append(2.0 * np.log(np.diag(chol)).sum())
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        from scipy.linalg import solve_triangular  # noqa: PLC0415

        logp, means = [], []
        for k in range(self.components):
            diff = x - self.mu_x[k]
            z = solve_triangular(self.chol[k], diff.T, lower=True)
            logp.append(self.weights[k] - 0.5 * (z**2).sum(0) - 0.5 * self.logdet[k])
            means.append(self.mu_y[k] + diff @ self.gain[k].T)
        logp = np.array(logp)
        resp = np.exp(logp - logp.max(0))
        resp /= resp.sum(0)
        return np.einsum("kn,knd->nd", resp, np.array(means))


class GaussianProcess:
    """Exact GP regression on a random subsample of the block pairs: an RBF kernel of unit amplitude over
    the scaled features, targets normalised per output, and the length scale and noise chosen on the
    validation rollouts from a small grid (as the linear model's ridge penalty is).

    Not by the marginal likelihood: maximising it picks a near-noiseless kernel with a longer length scale
    and a large amplitude (noise at its lower bound, amplitude 4 to 316 for per-output-normalised targets),
    which fits one step well and diverges when its own predictions are fed back: 9 to 75 mm at 0.5 s
    across splits, against about 4 mm for the validation-chosen kernel (docs/notes/cut.md).

    The posterior mean is k(x, X) (K + noise^2 I)^-1 y, with the Cholesky factor from torch (float64).
    scikit-learn's GaussianProcessRegressor computes the same mean, but it builds the kernel matrix and
    factors it twice per fit (once more for the log marginal likelihood it stores), 107 s per kernel and
    noise at 16 000 pairs on this machine against 32 s here, and the OpenBLAS that numpy and scipy ship
    (0.3.31) crashes the process (SIGSEGV in its threaded dpotrf) on a matrix of that size with two
    threads. Here the kernel matrix of a length scale is built once and shared by its noise levels.
    """

    LENGTH_SCALES = (1.5, 2.0, 3.0)
    NOISES = (0.01, 0.03, 0.1)  # noise standard deviation, in units of each output's standard deviation

    # An exact GP's memory grows with the square of its pairs: 16 000 of the shipped split's 36 000 need two
    # 2 GB matrices (8000 gave 3.99 mm on seed 0, 16 000 3.71; the thesis's GP used all of its data)
    def __init__(self, samples: int = 16000, seed: int = 0) -> None:
        self.samples, self.seed = samples, seed

    def fit(self, x: np.ndarray, y: np.ndarray, val: Callable[[object], float]) -> GaussianProcess:
        import torch  # noqa: PLC0415

        rng = np.random.default_rng(self.seed)
        pick = rng.choice(len(x), size=min(self.samples, len(x)), replace=False)
        self.x_train = torch.from_numpy(np.asarray(x[pick], np.float64))
        y_train = np.asarray(y[pick], np.float64)
        self.y_mean, self.y_std = y_train.mean(0), y_train.std(0)
        self.y_std[self.y_std == 0] = 1.0
        targets = torch.from_numpy((y_train - self.y_mean) / self.y_std)
        best = None
        for length in self.LENGTH_SCALES:
            kernel = self._kernel(self.x_train, length)
            for noise in self.NOISES:
                factor = kernel.clone()
                factor.diagonal().add_(noise**2)
                torch.linalg.cholesky(factor, out=factor)
                self.weights = torch.cholesky_solve(targets, factor)
                del factor
                self.length_scale, self.noise = length, noise
                score = val(self)
                if best is None or score < best[0]:
                    best = (score, self.weights, length, noise)
            del kernel
        _, self.weights, self.length_scale, self.noise = best
        return self

    def _kernel(self, a, length: float):
        """RBF kernel of unit amplitude between the rows of `a` and the training inputs."""
        import torch  # noqa: PLC0415

        return torch.cdist(a, self.x_train).square_().mul_(-0.5 / length**2).exp_()

    @property
    def pairs(self) -> int:
        return len(self.x_train)

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch  # noqa: PLC0415

        with torch.no_grad():
            mean = self._kernel(torch.from_numpy(np.asarray(x, np.float64)), self.length_scale) @ self.weights
        return mean.numpy() * self.y_std + self.y_mean


class ARMAX:
    """Per-axis ARMA(2, 1) of the 100 Hz displacement with the forces as exogenous inputs (statsmodels)."""

    AXES = (0, 2)

    def __init__(self, cuts: int = 40, seed: int = 0) -> None:
        self.cuts, self.seed = cuts, seed

    def fit(self, train: list[Cut]) -> ARMAX:
        from statsmodels.tsa.statespace.sarimax import SARIMAX  # noqa: PLC0415

        rng = np.random.default_rng(self.seed)
        chosen = [train[i] for i in rng.choice(len(train), size=min(self.cuts, len(train)), replace=False)]
        self.results = {}
        for axis in self.AXES:
            endog = np.concatenate([np.diff(c.position[:, axis]) for c in chosen]) * 1000.0  # mm per sample
            exog = np.concatenate([c.force[1:] for c in chosen])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = SARIMAX(endog, exog=exog, order=(2, 0, 1), trend="n")
                self.results[axis] = model.fit(disp=False, maxiter=50)
        return self

    def predict_window(self, position: np.ndarray, force: np.ndarray) -> np.ndarray:
        """Absolute future positions (FUTURE*B, 3) of one window (position, force: (130, 3))."""
        start = (PAST_BLOCKS + 1) * B  # first future sample
        out = np.repeat(position[start - 1][None, :], FUTURE_BLOCKS * B, axis=0)
        for axis, result in self.results.items():
            past = np.diff(position[:start, axis]) * 1000.0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                applied = result.apply(past, exog=force[1:start], refit=False)
                steps = applied.forecast(FUTURE_BLOCKS * B, exog=force[start:])
            out[:, axis] = position[start - 1, axis] + np.cumsum(steps) / 1000.0
        return out

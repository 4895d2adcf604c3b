"""The DeepMPC dynamics model (eqs 3.3-3.9), its recurrent and non-recurrent deep baselines, and the
three-phase learning of sec. 3.5 (L-BFGS throughout).

Shapes: v (W, K, N_v) scaled visible blocks (relative positions then forces), u (W, K, N_u) scaled force
blocks; blocks 0..PAST-1 of a window are known, the next FUTURE have known forces and positions to
predict. Every model's `forward(v, u)` returns the predicted relative position blocks (W, FUTURE, N_x),
feeding its own predictions back as the positions of later blocks, as at inference for MPC.

Phase 1 (eqs 3.10-3.13) reads the reconstruction as a gated auto-encoder: l from the TRU's non-recurrent
path; h_ll = D_ll l; v(b-1) is reconstructed from h_ll * h_lc and v(b) from h_ll * h_lp (the decoder
weights D are used only here); sparsity g(l) = l (l >= 0). Phase 2 (eq. 3.14) trains one-step prediction
with the TRU's recurrent weights W_ll held at zero. Phase 3 trains the recurrent rollout, warm-started
over the past blocks, on the squared error of the absolute (chained) future positions.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, B

N_X = N_U = 3 * B
N_V = N_X + N_U


def _linear(n_in: int, n_out: int, bias: bool = True, gain: float = 1.0) -> nn.Linear:
    layer = nn.Linear(n_in, n_out, bias=bias)
    nn.init.normal_(layer.weight, 0.0, gain / math.sqrt(n_in))
    if bias:
        nn.init.zeros_(layer.bias)
    return layer


class DeepMPC(nn.Module):
    """Conditional multiplicative output units over (current response, future forces, latent features)
    and transforming recurrent units (TRUs) for the latent state."""

    def __init__(self, n_oh: int = 100, n_l: int = 50, n_lh: int = 50, recurrent: bool = True) -> None:
        super().__init__()
        self.sizes = {"n_oh": n_oh, "n_l": n_l, "n_lh": n_lh}
        self.recurrent = recurrent
        self.W_c, self.W_f, self.W_l = _linear(N_V, n_oh), _linear(N_U, n_oh), _linear(n_l, n_oh)  # 3.3-3.5
        self.W_o = _linear(n_oh, N_X, bias=False, gain=0.5)  # 3.6
        self.W_lc, self.W_lp = _linear(N_V, n_lh), _linear(N_V, n_lh)  # 3.7, 3.8
        self.W_lo = _linear(n_lh, n_l)  # 3.9 (factors -> latent)
        self.W_ll = _linear(n_l, n_l, bias=False, gain=0.0)  # 3.9 (recurrence), zero until phase 3
        # phase-1 decoder (eqs 3.11-3.13), discarded after pre-training
        self.D_ll = _linear(n_l, n_lh, bias=False)
        self.D_p, self.D_c = _linear(n_lh, N_V, bias=False, gain=0.5), _linear(n_lh, N_V, bias=False, gain=0.5)

    def latent(self, v_cur: torch.Tensor, v_prev: torch.Tensor, l_prev: torch.Tensor | None) -> torch.Tensor:
        h_lc, h_lp = torch.sigmoid(self.W_lc(v_cur)), torch.sigmoid(self.W_lp(v_prev))
        z = self.W_lo(h_lc * h_lp)
        if self.recurrent and l_prev is not None:
            z = z + self.W_ll(l_prev)
        return torch.sigmoid(z)

    def step(self, v_cur: torch.Tensor, u_next: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        h = torch.sigmoid(self.W_c(v_cur)) * torch.sigmoid(self.W_f(u_next)) * torch.sigmoid(self.W_l(latent))
        return self.W_o(h)

    def forward(self, v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        latent = None
        for b in range(1, PAST_BLOCKS):  # warm-up: latent state over the known blocks
            latent = self.latent(v[:, b], v[:, b - 1], latent)
        v_cur, preds = v[:, PAST_BLOCKS - 1], []
        for t in range(FUTURE_BLOCKS):
            u_next = u[:, PAST_BLOCKS + t]
            x_hat = self.step(v_cur, u_next, latent)
            preds.append(x_hat)
            v_next = torch.cat([x_hat, u_next], dim=-1)
            latent = self.latent(v_next, v_cur, latent)
            v_cur = v_next
        return torch.stack(preds, dim=1)

    # -- phase objectives ----------------------------------------------------------------------------
    def reconstruction_loss(self, v_prev: torch.Tensor, v_cur: torch.Tensor, sparsity: float) -> torch.Tensor:
        """Eq. 3.10: reconstruct both blocks through the latent features, plus their sparsity."""
        h_lc, h_lp = torch.sigmoid(self.W_lc(v_cur)), torch.sigmoid(self.W_lp(v_prev))
        latent = torch.sigmoid(self.W_lo(h_lc * h_lp))
        h_ll = self.D_ll(latent)
        v_prev_hat, v_cur_hat = self.D_p(h_ll * h_lc), self.D_c(h_ll * h_lp)
        err = ((v_prev_hat - v_prev) ** 2).sum(-1) + ((v_cur_hat - v_cur) ** 2).sum(-1)
        return err.mean() + sparsity * latent.sum(-1).mean()

    def one_step_loss(self, v_prev: torch.Tensor, v_cur: torch.Tensor, u_next: torch.Tensor, x_next: torch.Tensor):
        """Eq. 3.14: one block ahead, the latent features from the TRUs without recurrence."""
        latent = self.latent(v_cur, v_prev, None)
        return ((self.step(v_cur, u_next, latent) - x_next) ** 2).sum(-1).mean()


class RecurrentDeep(nn.Module):
    """The standard recurrent deep baseline: h(b) = s(W v(b) + U h(b-1)), x(b+1) = W_o s(W_2 [h(b), u(b+1)])."""

    def __init__(self, n_h: int = 100) -> None:
        super().__init__()
        self.W_in, self.W_hh = _linear(N_V, n_h), _linear(n_h, n_h, bias=False, gain=0.5)
        self.W_2, self.W_o = _linear(n_h + N_U, n_h), _linear(n_h, N_X, gain=0.5)

    def forward(self, v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        h = torch.zeros(v.shape[0], self.W_hh.in_features, dtype=v.dtype)
        for b in range(PAST_BLOCKS - 1):
            h = torch.sigmoid(self.W_in(v[:, b]) + self.W_hh(h))
        v_cur, preds = v[:, PAST_BLOCKS - 1], []
        for t in range(FUTURE_BLOCKS):
            h = torch.sigmoid(self.W_in(v_cur) + self.W_hh(h))
            u_next = u[:, PAST_BLOCKS + t]
            x_hat = self.W_o(torch.sigmoid(self.W_2(torch.cat([h, u_next], -1))))
            preds.append(x_hat)
            v_cur = torch.cat([x_hat, u_next], -1)
        return torch.stack(preds, dim=1)


class SimpleDeep(nn.Module):
    """The two-layer non-recurrent deep baseline: x(b+1) = W_o s(W_2 s(W_1 [v(b), u(b+1)]))."""

    def __init__(self, n_h: int = 100) -> None:
        super().__init__()
        self.W_1, self.W_2, self.W_o = _linear(N_V + N_U, n_h), _linear(n_h, n_h), _linear(n_h, N_X, gain=0.5)

    def step(self, v_cur: torch.Tensor, u_next: torch.Tensor) -> torch.Tensor:
        return self.W_o(torch.sigmoid(self.W_2(torch.sigmoid(self.W_1(torch.cat([v_cur, u_next], -1))))))

    def forward(self, v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        v_cur, preds = v[:, PAST_BLOCKS - 1], []
        for t in range(FUTURE_BLOCKS):
            u_next = u[:, PAST_BLOCKS + t]
            x_hat = self.step(v_cur, u_next)
            preds.append(x_hat)
            v_cur = torch.cat([x_hat, u_next], -1)
        return torch.stack(preds, dim=1)


def chained(rel: torch.Tensor) -> torch.Tensor:
    """Positions (W, T*B, 3) relative to the last known one, from relative blocks (W, T, 3B)."""
    w, t, _ = rel.shape
    blocks = rel.reshape(w, t, 3, B).transpose(-1, -2)  # (W, T, B, 3)
    ends = torch.cumsum(blocks[:, :, -1, :], dim=1)
    offsets = torch.cat([torch.zeros_like(ends[:, :1]), ends[:, :-1]], dim=1)
    return (blocks + offsets[:, :, None, :]).reshape(w, t * B, 3)


def rollout_loss(model: nn.Module, v: torch.Tensor, u: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum-squared error of the chained future positions over the horizon (phase 3; scaled units)."""
    return ((chained(model(v, u)) - chained(target)) ** 2).sum((-1, -2)).mean()


def weight_decay(model: nn.Module, skip: tuple[str, ...] = ()) -> torch.Tensor:
    return sum((p**2).sum() for n, p in model.named_parameters() if n.endswith("weight") and not n.startswith(skip))


@dataclass
class Fit:
    iterations: int
    train_loss: float
    val_loss: float | None
    val_curve: list[tuple[int, float]]  # (iterations done, validation loss) after every `every`


def lbfgs(
    params: list[torch.Tensor],
    objective: Callable[[], torch.Tensor],
    iterations: int,
    validate: Callable[[], float] | None = None,
    every: int = 20,
    on_progress: Callable[[int, float], None] | None = None,
    state_of: Callable[[], dict] | None = None,
    restore: Callable[[dict], None] | None = None,
    share: float = 1.0,
) -> Fit:
    """Full-batch L-BFGS (strong Wolfe line search), keeping the iterate with the lowest validation loss.

    Under torchrun `objective` is this rank's part of the batch, `share` its fraction of the examples:
    the ranks' weighted objectives and gradients are summed before every use (`dlrobo.distributed`), so
    each rank steps on the whole batch's values; rank 0's validation score decides what is kept."""
    from dlrobo import distributed  # noqa: PLC0415

    distributed.broadcast_parameters(params)
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=every, history_size=20, line_search_fn="strong_wolfe")
    best_val, best_state, done, loss, curve = math.inf, None, 0, math.nan, []

    def closure():
        opt.zero_grad()
        value = objective() if share == 1.0 else share * objective()
        value.backward()
        return distributed.sum_objective(value, params)

    while done < iterations:
        loss = float(opt.step(closure).detach())
        done += every
        if not math.isfinite(loss):
            break
        if on_progress:
            on_progress(done, loss)
        if validate is not None:
            val = distributed.agree(validate() if distributed.is_main() else math.nan)
            curve.append((done, val))
            if val < best_val and state_of is not None:
                best_val, best_state = val, copy.deepcopy(state_of())
    if best_state is not None and restore is not None:
        restore(best_state)
    return Fit(done, loss, None if best_val == math.inf else best_val, curve)

"""The grasp recognition network and its learning (thesis secs. 1.1, 2.3, 2.4.2, 2.5).

Two sigmoid hidden layers and a logistic output (eq. 1.1), scoring a rectangle's scaled 7-channel
features x' = psi * x (eq. 2.5). Learning has two phases, both with L-BFGS:

1. each hidden layer is pre-trained as a sparse auto-encoder with tied weights (eq. 1.6), the
   reconstruction error of the first layer weighted by psi and measured against the unscaled x
   (eq. 2.4), plus lambda * sum_j |h_j| (activation sparsity) and beta * f(W) (eq. 2.2);
2. the whole network is fine-tuned on the labels: log-likelihood minus beta_1 f(W1) + beta_2 f(W2) (eq. 2.3).

The fine-tuning weight decay is chosen on validation rectangles among `dlrobo_grasp.evaluate.FINETUNE_DECAYS` (the
original code's 1e-6 and a stronger 1e-3): with 1e-6 alone the networks fit this project's training
rectangles almost perfectly and generalise worse (docs/notes/grasp.md, "Earlier runs and the weight decay").

f is one of the sec. 2.5 regularisers ("l1", "group_p_norm", "group_max", "group_l0_max"), or
"separate": the baseline with separate first-layer features per modality (Ngiam et al.), where each
first-layer unit is wired to one modality only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dlrobo import distributed
from dlrobo_grasp import regularizers as reg

REGULARISERS = ("l1", "group_p_norm", "group_max", "group_l0_max", "separate")


@dataclass(frozen=True)
class NetworkConfig:
    hidden: tuple[int, int] = (50, 50)  # the small network; the large one is (200, 200)
    regulariser: str = "group_l0_max"
    sparsity: float = 3.0  # lambda of eq. 2.2 (original code: 3)
    beta: float = 0.01  # weight of the multimodal regulariser (original code: 0.01)
    l1_beta: float = 3e-4  # weight of the plain L1 regulariser (original code: 3e-4)
    finetune_decay: float = 1e-3  # per-case weight decay during back-propagation (original code: 1e-6; module doc)
    p: float = 4.0  # of the group p-norm
    sharpness: float = 20.0  # of the log-sum-exp max
    l0_k: float = 100.0  # of log(1 + k x^2)
    pretrain_iterations: int = 200
    finetune_iterations: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        if self.regulariser not in REGULARISERS:
            raise ValueError(f"regulariser must be one of {REGULARISERS}, got {self.regulariser!r}")


class GraspNetwork(nn.Module):
    def __init__(self, n_visible: int, modality_of_unit: torch.Tensor, config: NetworkConfig) -> None:
        super().__init__()
        k1, k2 = config.hidden
        g = torch.Generator().manual_seed(config.seed)
        self.config = config
        self.w1 = nn.Parameter(torch.randn(n_visible, k1, generator=g) * 0.01)
        self.b1 = nn.Parameter(torch.zeros(k1))
        self.w2 = nn.Parameter(torch.randn(k1, k2, generator=g) * 0.05)
        self.b2 = nn.Parameter(torch.zeros(k2))
        self.w3 = nn.Parameter(torch.zeros(k2))
        self.b3 = nn.Parameter(torch.zeros(()))
        n_modes = int(modality_of_unit.max()) + 1
        self.register_buffer("groups", reg.modality_matrix(modality_of_unit, n_modes))
        mask = torch.ones(n_visible, k1)
        if config.regulariser == "separate":  # hidden unit j sees only modality j mod R
            mask = self.groups.T[:, torch.arange(k1) % n_modes]
        self.register_buffer("w1_mask", mask)

    def layer1(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(x @ (self.w1 * self.w1_mask) + self.b1)

    def forward(self, x_scaled: torch.Tensor) -> torch.Tensor:
        """Logit of P(graspable | x') for (M, N) scaled inputs."""
        h2 = torch.sigmoid(self.layer1(x_scaled) @ self.w2 + self.b2)
        return h2 @ self.w3 + self.b3

    def first_layer_penalty(self) -> torch.Tensor:
        c, w = self.config, self.w1 * self.w1_mask
        if c.regulariser == "group_p_norm":
            return c.beta * reg.group_p_norm(w, self.groups, c.p)
        if c.regulariser == "group_max":
            return c.beta * reg.group_max(w, self.groups, c.sharpness)
        if c.regulariser == "group_l0_max":
            return c.beta * reg.group_l0_of_max(w, self.groups, c.l0_k, c.sharpness)
        return c.l1_beta * reg.l1(w)  # "l1", and the separate-features baseline


def _lbfgs(params: list[nn.Parameter], objective, iterations: int) -> list[float]:
    """Full-batch L-BFGS; under torchrun `objective` is this rank's part, and the ranks' parts of the
    objective and gradient are summed before every use (`dlrobo.distributed`)."""
    distributed.broadcast_parameters(params)
    opt = torch.optim.LBFGS(params, max_iter=iterations, history_size=20, line_search_fn="strong_wolfe")
    trace: list[float] = []

    def closure():
        opt.zero_grad()
        loss = objective()
        loss.backward()
        loss = distributed.sum_objective(loss, params)
        trace.append(loss.item())
        return loss

    opt.step(closure)
    return trace


def sae_objective(w, b, c, inputs, target, weight, sparsity, penalty):
    """Eqs. 2.2 / 2.4: sum over cases of weighted squared reconstruction + lambda * sum_j h_j, + penalty."""
    h = torch.sigmoid(inputs @ w + b)
    recon = h @ w.T + c  # tied weights (eq. 1.6), a decoder bias
    err = (weight * (recon - target) ** 2).sum()
    return err + sparsity * h.sum() + penalty()


def pretrain(net: GraspNetwork, x: torch.Tensor, psi: torch.Tensor) -> dict[str, list[float]]:
    """Phase 1: layer-wise sparse auto-encoders. Returns each layer's objective trace."""
    c = net.config
    share, (x, psi) = distributed.share(x, psi)
    decoder1 = nn.Parameter(torch.zeros(x.shape[1]))
    scaled = x * psi
    trace1 = _lbfgs(
        [net.w1, net.b1, decoder1],
        lambda: sae_objective(
            net.w1 * net.w1_mask,
            net.b1,
            decoder1,
            scaled,
            x,
            psi,
            c.sparsity,
            lambda: share * net.first_layer_penalty(),
        ),
        c.pretrain_iterations,
    )
    with torch.no_grad():
        h1 = net.layer1(scaled)
    decoder2 = nn.Parameter(torch.zeros(h1.shape[1]))
    ones = torch.ones_like(h1)
    trace2 = _lbfgs(
        [net.w2, net.b2, decoder2],
        lambda: sae_objective(
            net.w2, net.b2, decoder2, h1, h1, ones, c.sparsity, lambda: share * c.l1_beta * reg.l1(net.w2)
        ),
        c.pretrain_iterations,
    )
    return {"layer1": trace1, "layer2": trace2}


def finetune_objective(net: GraspNetwork, scaled: torch.Tensor, y: torch.Tensor, share: float = 1.0) -> torch.Tensor:
    """Eq. 2.3 as a loss: negative log-likelihood summed over cases + beta_1 f(W1) + beta_2 f(W2), and a
    weight decay of (cases x finetune_decay) as in the original code; `share` weights the penalties when
    `scaled` holds one rank's part of the cases (the decay's case count is then that part's)."""
    nll = nn.functional.binary_cross_entropy_with_logits(net(scaled), y, reduction="sum")
    decay = net.config.finetune_decay * y.shape[0] * sum((p**2).sum() for p in (net.w1, net.w2, net.w3))
    return nll + share * (net.first_layer_penalty() + net.config.l1_beta * reg.l1(net.w2)) + decay


def finetune(net: GraspNetwork, x: torch.Tensor, psi: torch.Tensor, y: torch.Tensor) -> list[float]:
    """Phase 2: supervised back-propagation through the whole network."""
    share, (x, psi, y) = distributed.share(x, psi, y)
    scaled = x * psi
    return _lbfgs(
        list(net.parameters()), lambda: finetune_objective(net, scaled, y, share), net.config.finetune_iterations
    )

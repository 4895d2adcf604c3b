"""Is a model's error at 0.5 s set by L-BFGS's budget, by its capacity or by the data? Train one with Adam.

    python studies/cut_optimiser_probe.py [DATA] [--model recurrent|deepmpc] [--hidden 100] [--epochs 40]
                                           [--material none|blank|true] [--seed 0] [--json J]

The same split, scaling and rollout loss as `dlrobo cut eval` (phase 3's chained error over the 0.5 s
horizon), but mini-batches of 256 windows, Adam (learning rate 2e-3, cosine schedule) and no
pre-training: DeepMPC starts from random weights at the thesis's sizes; `--hidden` sets the recurrent
network's hidden units. Printed and written: the error at 0.5 s (mm) on the training and the test windows,
overall and per recording setting, before training and every five epochs. Not part of the benchmark,
whose models train with L-BFGS as the thesis's did.

`--material true` gives the recurrent network each window's true material (one of the data's
materials, one-hot) as extra inputs to both of its layers at every block: an oracle that bounds what
latent features inferring the material could add. `--material blank` is its control, the same network
with those inputs held at zero.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dlrobo.errors import DlroboError
from dlrobo.files import atomic_write_json
from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, load_cuts
from dlrobo_cut.model import N_U, N_V, N_X, DeepMPC, RecurrentDeep, _linear, rollout_loss
from dlrobo_cut.training import absolute, errors_mm, prepare

BATCH = 256


class MaterialInput(torch.nn.Module):
    """RecurrentDeep with extra inputs `c` (W, n_c), the same at every block, to both of its layers."""

    def __init__(self, n_h: int, n_c: int) -> None:
        super().__init__()
        self.W_in, self.W_hh = _linear(N_V + n_c, n_h), _linear(n_h, n_h, bias=False, gain=0.5)
        self.W_2, self.W_o = _linear(n_h + N_U + n_c, n_h), _linear(n_h, N_X, gain=0.5)
        self.c = torch.zeros(0, n_c)

    def forward(self, v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        c = self.c
        h = torch.zeros(v.shape[0], self.W_hh.in_features)
        for b in range(PAST_BLOCKS - 1):
            h = torch.sigmoid(self.W_in(torch.cat([v[:, b], c], -1)) + self.W_hh(h))
        v_cur, preds = v[:, PAST_BLOCKS - 1], []
        for t in range(FUTURE_BLOCKS):
            h = torch.sigmoid(self.W_in(torch.cat([v_cur, c], -1)) + self.W_hh(h))
            u_next = u[:, PAST_BLOCKS + t]
            x_hat = self.W_o(torch.sigmoid(self.W_2(torch.cat([h, u_next, c], -1))))
            preds.append(x_hat)
            v_cur = torch.cat([x_hat, u_next], -1)
        return torch.stack(preds, dim=1)


def material_inputs(part, cuts, materials: list[str], blank: bool) -> torch.Tensor:
    """(W, materials) one-hot of each window's material (zeros when `blank`)."""
    onehot = np.zeros((len(part.owner), len(materials)), np.float32)
    if not blank:
        onehot[np.arange(len(part.owner)), [materials.index(cuts[o].material) for o in part.owner]] = 1.0
    return torch.from_numpy(onehot)


def errors(model, data, part, cuts, c=None) -> dict:
    if c is not None:
        model.c = c
    with torch.no_grad():
        final = errors_mm(absolute(model(part.v, part.u).numpy(), data, part), part)[:, -1]
    setting = np.array([cuts[o].setting for o in part.owner])
    return {"mean_mm": float(final.mean())} | {s: float(final[setting == s].mean()) for s in np.unique(setting)}


def probe(
    data_dir: str, model_name: str, hidden: int, epochs: int, seed: int, material: str = "none", log=print
) -> dict:
    data = prepare(load_cuts(data_dir).cuts, seed)
    torch.manual_seed(seed)
    c_train = c_test = None
    if material != "none":
        materials = sorted({cut.material for part in data.split for cut in part})
        c_train = material_inputs(data.train, data.split[0], materials, material == "blank")
        c_test = material_inputs(data.test, data.split[2], materials, material == "blank")
        model = MaterialInput(hidden, len(materials))
    else:
        model = RecurrentDeep(hidden) if model_name == "recurrent" else DeepMPC()
    params = [p for n, p in model.named_parameters() if not n.startswith("D_")]
    opt = torch.optim.Adam(params, lr=2e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(epochs, 1))
    train, curve, start = data.train, [], time.perf_counter()
    for epoch in range(epochs + 1):  # epoch 0: the initial weights
        for batch in torch.randperm(len(train.v)).split(BATCH) if epoch else ():
            if c_train is not None:
                model.c = c_train[batch]
            opt.zero_grad()
            rollout_loss(model, train.v[batch], train.u[batch], train.target[batch]).backward()
            opt.step()
        if epoch:
            schedule.step()
        if epoch % 5 == 0 or epoch == epochs:
            point = {
                "epoch": epoch,
                "seconds": round(time.perf_counter() - start, 1),
                "train": errors(model, data, train, data.split[0], c_train),
                "test": errors(model, data, data.test, data.split[2], c_test),
            }
            curve.append(point)
            log(f"epoch {epoch}: train {point['train']['mean_mm']:.2f} mm, test {point['test']['mean_mm']:.2f} mm")
    return {"model": model_name, "hidden": hidden if model_name == "recurrent" else None, "epochs": epochs,
            "material": material, "seed": seed, "train_windows": len(train.v), "test_windows": len(data.test.v),
            "curve": curve}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default="out/cut-data")
    parser.add_argument("--model", choices=("recurrent", "deepmpc"), default="recurrent")
    parser.add_argument("--hidden", type=int, default=100)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--material", choices=("none", "blank", "true"), default="none")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.epochs < 1 or args.hidden < 1:
        parser.error("--epochs and --hidden must be at least 1")
    if args.material != "none" and args.model != "recurrent":
        parser.error("--material applies to the recurrent network")
    try:
        result = probe(args.data, args.model, args.hidden, args.epochs, args.seed, args.material)
    except DlroboError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        atomic_write_json(args.json, result)
    else:
        print(json.dumps(result["curve"][-1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Data-parallel training under torchrun: the ranks' summed objectives and gradients are the full batch's
(cut and grasp), and `dlrobo cut train` under torchrun trains the same model as one process (to summation
order)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from dlrobo import distributed

CHECK = textwrap.dedent(
    """
    import json, sys, torch
    from dlrobo import distributed
    from dlrobo_cut.model import DeepMPC, rollout_loss
    from dlrobo_grasp.network import GraspNetwork, NetworkConfig, finetune_objective, sae_objective
    from dlrobo_grasp.training import UNIT_MODALITY

    rank, world = distributed.start()
    g = torch.Generator().manual_seed(1)
    found = {"world": world}

    def check(name, params, part, full):
        for p in params:
            p.grad = None
        value = part()
        value.backward()
        total = distributed.sum_objective(value, params)
        grads = [p.grad.clone() for p in params]
        for p in params:
            p.grad = None
        whole = full()
        whole.backward()
        gap = max(float((a - p.grad).abs().max() / (p.grad.abs().max() + 1e-12)) for a, p in zip(grads, params))
        found[name] = {"value": float(total), "full": float(whole), "grad_gap": gap}

    torch.manual_seed(0)
    model = DeepMPC()
    v, u = torch.randn(37, 12, 60, generator=g), torch.randn(37, 12, 30, generator=g)
    target = torch.randn(37, 5, 30, generator=g)
    share = len(distributed.shard(v)) / len(v)
    found["share"] = share
    params = [p for n, p in model.named_parameters() if not n.startswith("D_")]  # what phase 3 trains
    check("cut", params,
          lambda: share * rollout_loss(model, distributed.shard(v), distributed.shard(u), distributed.shard(target)),
          lambda: rollout_loss(model, v, u, target))

    x = torch.rand(37, len(UNIT_MODALITY), generator=g)
    psi, y = 1 + torch.rand(37, len(UNIT_MODALITY), generator=g), (torch.rand(37, generator=g) > 0.5).float()
    net = GraspNetwork(x.shape[1], UNIT_MODALITY, NetworkConfig(hidden=(50, 50), regulariser="group_l0_max"))
    share, (xs, psis, ys) = distributed.share(x, psi, y)
    check("grasp", list(net.parameters()), lambda: finetune_objective(net, xs * psis, ys, share),
          lambda: finetune_objective(net, x * psi, y))
    dec = torch.nn.Parameter(torch.zeros(x.shape[1]))
    w = lambda: net.w1 * net.w1_mask
    check("grasp_sae", [net.w1, net.b1, dec],
          lambda: sae_objective(w(), net.b1, dec, xs * psis, xs, psis, 0.1, lambda: share * net.first_layer_penalty()),
          lambda: sae_objective(w(), net.b1, dec, x * psi, x, psi, 0.1, net.first_layer_penalty))
    if rank == 0:
        json.dump(found, open(sys.argv[1], "w"))
    """
)


def _torchrun(*args, cwd=None):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=cwd)


def test_outside_torchrun_everything_is_a_no_op():
    assert distributed.start() == (0, 1)
    x = torch.arange(6.0)
    assert distributed.shard(x) is x
    p = torch.nn.Parameter(torch.ones(3))
    (p * 2).sum().backward()
    value = torch.tensor(5.0)
    assert distributed.sum_objective(value, [p]) is value
    assert torch.equal(p.grad, torch.full((3,), 2.0))
    assert distributed.agree(1.5) == 1.5


def test_two_ranks_sum_to_the_full_batch_objective_and_gradient(tmp_path):
    script, out = tmp_path / "check.py", tmp_path / "out.json"
    script.write_text(CHECK)
    result = _torchrun(str(script), str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["world"] == 2 and got["share"] == pytest.approx(19 / 37)
    for task in ("cut", "grasp", "grasp_sae"):  # phase 3's rollout loss; eq. 2.3; eqs. 2.2 / 2.4
        assert got[task]["value"] == pytest.approx(got[task]["full"], rel=1e-5), task
        assert got[task]["grad_gap"] < 1e-4, task


def test_cut_train_under_torchrun_writes_one_model_like_the_serial_one(cuts_tiny, tmp_path):
    args = ["cut", "train", str(cuts_tiny), str(tmp_path / "serial"), "--iterations", "20"]
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1"}
    serial = subprocess.run([sys.executable, "-m", "dlrobo", *args], capture_output=True, text=True, timeout=300,
                            env=one_thread)  # fmt: skip
    assert serial.returncode == 0, serial.stderr[-2000:]
    ddp = _torchrun("-m", "dlrobo", "cut", "train", str(cuts_tiny), str(tmp_path / "ddp"), "--iterations", "20")
    assert ddp.returncode == 0, ddp.stderr[-2000:]
    assert "data-parallel training on 2 ranks" in ddp.stderr
    assert ddp.stderr.count("wrote ") == 1  # rank 0 alone writes and prints
    cards = [json.loads((tmp_path / f"{name}.json").read_text()) for name in ("serial", "ddp")]
    assert [c["ranks"] for c in cards] == [1, 2]
    # phase 1 after 20 L-BFGS iterations: the same objective up to summation order
    assert cards[1]["phases"]["phase1"]["objective"] == pytest.approx(
        cards[0]["phases"]["phase1"]["objective"], rel=1e-3
    )
    assert sorted(p.name for p in (tmp_path / "ddp.ckpt").iterdir()) == [f"phase{i}.safetensors" for i in (1, 2, 3)]

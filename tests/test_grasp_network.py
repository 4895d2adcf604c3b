"""The grasp network's two learning phases on a tiny synthetic problem."""

import pytest
import torch

from dlrobo_grasp.network import GraspNetwork, NetworkConfig, finetune, finetune_objective, pretrain

torch.manual_seed(0)
MODES = torch.tensor([0] * 6 + [1] * 6 + [2] * 6)


def toy(m=240):
    x = torch.randn(m, 18, generator=torch.Generator().manual_seed(0))  # the same data whatever ran before
    y = ((x[:, 0] + x[:, 7] - x[:, 13]) > 0).float()  # the label needs all three modalities
    return x * 0.5, torch.ones(m, 18), y


@pytest.mark.parametrize("regulariser", ["l1", "group_p_norm", "group_max", "group_l0_max", "separate"])
def test_each_phase_lowers_its_objective_and_the_network_learns(regulariser):
    x, psi, y = toy()
    net = GraspNetwork(
        18,
        MODES,
        NetworkConfig(
            hidden=(12, 8), regulariser=regulariser, sparsity=0.1, pretrain_iterations=60, finetune_iterations=120
        ),
    )
    traces = pretrain(net, x, psi)
    for trace in traces.values():
        assert trace[-1] < trace[0]
    with torch.no_grad():
        before = float(finetune_objective(net, x * psi, y))
    after = finetune(net, x, psi, y)[-1]
    assert after < before
    accuracy = float(((net(x * psi) > 0).float() == y).float().mean())
    assert accuracy > 0.85


def test_separate_features_never_mix_modalities():
    x, psi, y = toy()
    net = GraspNetwork(
        18, MODES, NetworkConfig(hidden=(6, 4), regulariser="separate", pretrain_iterations=20, finetune_iterations=20)
    )
    pretrain(net, x, psi)
    finetune(net, x, psi, y)
    w = (net.w1 * net.w1_mask).detach()
    for j in range(6):
        used = {int(MODES[i]) for i in torch.nonzero(w[:, j]).ravel()}
        assert used == {j % 3}


def test_group_l0_uses_fewer_modalities_per_unit_than_l1():
    x, psi, y = toy(400)

    def modes_per_unit(regulariser, beta):
        net = GraspNetwork(
            18,
            MODES,
            NetworkConfig(
                hidden=(8, 4),
                regulariser=regulariser,
                beta=beta,
                l1_beta=1e-4,
                sparsity=0.05,
                pretrain_iterations=150,
                finetune_iterations=1,
            ),
        )
        pretrain(net, x, psi)
        w = net.w1.detach().abs()
        per_mode = torch.stack([w[r == MODES].max(dim=0).values for r in range(3)])  # (R, K)
        return float((per_mode > 0.1 * per_mode.max()).float().sum(dim=0).mean())

    assert modes_per_unit("group_l0_max", 2.0) < modes_per_unit("l1", 0.0) - 0.5


def test_unknown_regulariser_is_refused():
    with pytest.raises(ValueError, match="regulariser"):
        NetworkConfig(regulariser="dropout")


def test_eval_fit_picks_the_weight_decay_on_validation(monkeypatch):
    import numpy as np

    from dlrobo_grasp import evaluate
    from dlrobo_grasp.training import Cases

    rng = np.random.default_rng(0)

    def cases(m):
        values = rng.normal(size=(m, 7, 24, 24)).astype(np.float32)
        labels = (rng.random(m) < 0.5).astype(np.int64)
        # the depth channel decides, spread over the patch: a signal in 64 of the 4032 inputs left the
        # weakly decayed network on its constant-output plateau in about half the draws (seeds, versions)
        values[:, 0] += np.where(labels, 0.5, -0.5)[:, None, None]
        masks = np.ones(values.shape, bool)
        return Cases(values, masks, np.ones(values.shape, np.float32), labels, np.arange(m))

    train, val = cases(200), cases(100)
    variant = evaluate.Variant()
    monkeypatch.setattr(evaluate, "FINETUNE_DECAYS", (10.0,))  # so strong it flattens the network
    flat = evaluate.fit_network(train, val, (8, 8), variant, 20, 0)
    flat_acc = ((flat.score(val.values, val.masks, val.psi) > 0) == val.labels).mean()
    assert flat.net.config.finetune_decay == 10.0
    monkeypatch.setattr(evaluate, "FINETUNE_DECAYS", (10.0, 1e-6))
    picked = evaluate.fit_network(train, val, (8, 8), variant, 20, 0)
    picked_acc = ((picked.score(val.values, val.masks, val.psi) > 0) == val.labels).mean()
    assert picked.net.config.finetune_decay == 1e-6 and picked_acc > flat_acc + 0.2


def test_train_pair_resumes_at_the_phase_it_was_killed_in_and_gives_the_same_pair(tmp_path, monkeypatch):
    import numpy as np

    from dlrobo_grasp import training

    rng = np.random.default_rng(0)
    values = rng.normal(size=(40, 7, 24, 24)).astype(np.float32)
    masks = np.ones(values.shape, bool)
    cases = training.Cases(values, masks, np.ones(values.shape, np.float32), np.arange(40) % 2, np.arange(40))
    whole = training.train_pair(cases, iterations=2)

    calls = []
    real_finetune = training.finetune

    def killed_in_the_large_networks_finetuning(net, *args):
        calls.append("finetune")
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_finetune(net, *args)

    monkeypatch.setattr(training, "finetune", killed_in_the_large_networks_finetuning)
    with pytest.raises(KeyboardInterrupt):
        training.train_pair(cases, iterations=2, work=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "large-pretrain.safetensors", "small-finetune.safetensors", "small-pretrain.safetensors"
    ]  # fmt: skip
    monkeypatch.setattr(training, "finetune", real_finetune)
    pretrained = []
    monkeypatch.setattr(training, "pretrain", lambda *a: pretrained.append(a))
    lines = []
    resumed = training.train_pair(cases, iterations=2, work=tmp_path, log=lines.append)
    assert pretrained == [] and len(lines) == 3 and "large network: pretrain read back" in lines[-1]
    for a, b in ((whole.small, resumed.small), (whole.large, resumed.large)):
        for (name, p), q in zip(a.named_parameters(), b.parameters(), strict=True):
            assert torch.equal(p, q), name
    monkeypatch.setattr(training, "pretrain", pretrain)
    (tmp_path / "small-pretrain.safetensors").write_bytes(b"truncated")  # a corrupt phase is recomputed
    lines.clear()
    training.train_pair(cases, iterations=2, work=tmp_path, log=lines.append)
    assert len(lines) == 3 and not any("small network: pretrain" in line for line in lines)
    lines.clear()
    other = training.train_pair(cases, iterations=3, work=tmp_path, log=lines.append)  # other settings: all anew
    assert lines == [] and not torch.equal(other.large.w1, whole.large.w1)

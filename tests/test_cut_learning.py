"""Cut data, block pre-processing, the DeepMPC model's gradients and the three learning phases."""

import json

import numpy as np
import pytest
import torch

from dlrobo.errors import BadInputError
from dlrobo_cut import data as cd
from dlrobo_cut.model import N_U, N_V, DeepMPC, RecurrentDeep, SimpleDeep, rollout_loss


def _synthetic_cut(index, n=400, seed=0, material="potato"):
    rng = np.random.default_rng(seed + index)
    t = np.arange(n) / 100
    position = np.stack([0.02 * np.sin(2 * np.pi * t), rng.normal(0, 1e-5, n), 0.05 - 0.01 * t], 1)
    force = np.stack([5 * np.cos(2 * np.pi * t), np.zeros(n), -10 + rng.normal(0, 1, n)], 1)
    return cd.Cut(index, material, "fixed", position, force)


def test_blocks_round_trip_back_to_absolute_positions():
    cut = _synthetic_cut(0)
    pos, frc, _ = cd.windows([cut])
    rel, forces, anchor = cd.to_blocks(pos, frc)
    assert rel.shape == (len(pos), cd.WINDOW_BLOCKS - 1, 3 * cd.B)
    # each block back to absolute
    back = cd.from_blocks(rel, anchor)
    assert np.allclose(back.reshape(len(pos), -1, 3), pos[:, cd.B :])
    # chaining relative blocks from the first anchor gives the whole trajectory (no drift)
    chained = cd.chain(rel, anchor[:, 0])
    assert np.allclose(chained, pos[:, cd.B :], atol=1e-12)
    # relative: the first feature of a block is its first position minus the previous block's last
    assert np.isclose(rel[0, 1, 0], pos[0, 2 * cd.B, 0] - pos[0, 2 * cd.B - 1, 0])
    # forces are absolute, not offset
    assert np.allclose(forces[0, 0, : cd.B], frc[0, cd.B : 2 * cd.B, 0])


def test_scaling_is_per_channel_without_mean_shift():
    cut = _synthetic_cut(0)
    rel, forces, _ = cd.to_blocks(*cd.windows([cut])[:2])
    s = cd.Scaling.fit(rel, forces)
    scaled = (forces / s.vector("force")).reshape(-1, 3, cd.B)
    assert np.isclose(scaled[:, 0].std(), 1.0) and np.isclose(scaled[:, 2].std(), 1.0)
    assert not np.isclose(scaled[:, 2].mean(), 0.0)  # no mean shift
    assert len(set(s.vector("force")[: cd.B])) == 1  # one scale for all B features of a channel


def test_split_is_class_balanced_by_whole_cuts():
    cuts = [_synthetic_cut(i, material=m) for i, m in enumerate(["a", "b"] * 20)]
    train, val, test = cd.split(cuts)
    for m in ("a", "b"):
        assert [sum(c.material == m for c in part) for part in (train, val, test)] == [14, 2, 4]
    assert not {id(c) for c in train} & {id(c) for c in test}


def test_corrupt_truncated_and_non_finite_cuts_are_counted_skips(tmp_path):
    (tmp_path / "cuts").mkdir()
    good = _synthetic_cut(0)
    header = np.array(json.dumps({"index": 0, "material": "potato"}))
    np.savez(tmp_path / "cuts" / "cut_00000.npz", position=good.position, force=good.force, header=header)
    (tmp_path / "cuts" / "cut_00001.npz").write_bytes(b"PK\x03\x04 not a zip")
    np.savez(tmp_path / "cuts" / "cut_00002.npz", position=good.position[:50], force=good.force[:50], header=header)
    bad = good.position.copy()
    bad[3, 2] = np.nan
    np.savez(tmp_path / "cuts" / "cut_00003.npz", position=bad, force=good.force, header=header)
    cutset = cd.load_cuts(tmp_path)
    assert len(cutset.cuts) == 1
    assert cutset.skipped == {"unreadable": 1, "too short": 1, "non-finite": 1}
    with pytest.raises(BadInputError, match="not found"):
        cd.load_cuts(tmp_path / "absent")
    with pytest.raises(BadInputError, match="too short"):
        cd.load_cut(tmp_path / "cuts" / "cut_00002.npz")


def _inputs(windows=3, dtype=torch.float64):
    torch.manual_seed(0)
    k = cd.WINDOW_BLOCKS - 1
    return torch.randn(windows, k, N_V, dtype=dtype), torch.randn(windows, k, N_U, dtype=dtype)


@pytest.mark.parametrize("make", [lambda: DeepMPC(8, 6, 5), lambda: RecurrentDeep(7), lambda: SimpleDeep(7)])
def test_model_gradients_match_finite_differences(make):
    model = make().double()
    with torch.no_grad():  # non-zero recurrent weights, so the recurrence is checked too
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    v, u = _inputs()
    target = torch.randn(3, cd.FUTURE_BLOCKS, 3 * cd.B, dtype=torch.float64)
    params = tuple(p for n, p in model.named_parameters() if not n.startswith("D_"))
    # gradcheck over the parameters (through the parameters' values) and over the inputs (MPC needs dX/dU)
    originals = [p.detach().clone().requires_grad_(True) for p in params]
    assert torch.autograd.gradcheck(
        lambda *ps: _functional(model, params, ps, v, u, target), originals, eps=1e-6, atol=1e-5
    )
    u_in = u.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda uu: rollout_loss(model, v, uu, target), (u_in,), eps=1e-6, atol=1e-5)


def _functional(model, params, values, v, u, target):
    from torch.func import functional_call

    from dlrobo_cut.model import chained

    names = [n for n, _ in model.named_parameters() if not n.startswith("D_")]
    out = functional_call(model, dict(zip(names, values, strict=True)), (v, u))
    return ((chained(out) - chained(target)) ** 2).sum((-1, -2)).mean()


def test_phase_objectives_have_correct_gradients():
    model = DeepMPC(8, 6, 5).double()
    v_prev, v_cur = torch.randn(4, N_V, dtype=torch.float64), torch.randn(4, N_V, dtype=torch.float64)
    u_next, x_next = torch.randn(4, N_U, dtype=torch.float64), torch.randn(4, 3 * cd.B, dtype=torch.float64)
    names = [n for n, _ in model.named_parameters()]
    values = [p.detach().clone().requires_grad_(True) for p in model.parameters()]

    def rec(*ps):
        return _call(model, names, ps, "reconstruction_loss", v_prev, v_cur, 0.1)

    assert torch.autograd.gradcheck(rec, values, eps=1e-6, atol=1e-5)
    one = lambda *ps: _call(model, names, ps, "one_step_loss", v_prev, v_cur, u_next, x_next)  # noqa: E731
    assert torch.autograd.gradcheck(one, values, eps=1e-6, atol=1e-5)


def _call(model, names, values, method, *args):
    originals = {n: p for n, p in model.named_parameters()}
    try:
        for n, val in zip(names, values, strict=True):
            _set(model, n, val)
        return getattr(model, method)(*args)
    finally:
        for n, p in originals.items():
            _set(model, n, p)


def _set(model, name, value):
    mod = model
    *path, leaf = name.split(".")
    for part in path:
        mod = getattr(mod, part)
    mod._parameters[leaf] = value


def test_phases_lower_their_objectives_and_training_resumes_after_a_kill(cuts_tiny, tmp_path):
    from dlrobo_cut.training import _load_state, prepare, train_deepmpc

    cutset = cd.load_cuts(cuts_tiny)
    data = prepare(cutset.cuts)
    logs = []
    model, _, metrics = train_deepmpc(data, tmp_path / "w", (20, 20, 20), log=logs.append)
    torch.manual_seed(0)
    fresh = DeepMPC()  # the same initial weights train_deepmpc starts from
    phase = {k: DeepMPC() for k in (1, 2)}
    for k, m in phase.items():
        _load_state(tmp_path / "w" / f"phase{k}.safetensors", m)
    v_prev, v_cur, u_next, x_next = data.pairs
    train = data.train
    with torch.no_grad():
        assert phase[1].reconstruction_loss(v_prev, v_cur, 0.05) < 0.9 * fresh.reconstruction_loss(v_prev, v_cur, 0.05)
        assert phase[2].one_step_loss(v_prev, v_cur, u_next, x_next) < 0.9 * phase[1].one_step_loss(
            v_prev, v_cur, u_next, x_next
        )
        assert rollout_loss(model, train.v, train.u, train.target) < rollout_loss(
            phase[2], train.v, train.u, train.target
        )
        assert torch.equal(phase[2].W_ll.weight, torch.zeros_like(phase[2].W_ll.weight))  # phase 2: no recurrence
    assert metrics["phase3"]["val_error_mm"] is not None
    # a kill after phase 2: phase 3's checkpoint is missing; the rerun resumes phases 1-2 and redoes 3
    (tmp_path / "w" / "phase3.safetensors").unlink()
    logs.clear()
    again, _, _ = train_deepmpc(data, tmp_path / "w", (20, 20, 20), log=logs.append)
    assert any("phase 1: resumed" in m for m in logs) and any("phase 2: resumed" in m for m in logs)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values(), strict=True))
    # other settings for phase 3 only: phases 1-2 are read back, phase 3 is trained again
    logs.clear()
    train_deepmpc(data, tmp_path / "w", (20, 20, 40), log=logs.append)
    assert any("phase 2: resumed" in m for m in logs)
    assert any("phase 3:" in m and "other settings" in m for m in logs)
    (tmp_path / "w" / "phase1.safetensors").write_bytes(b"garbage")
    with pytest.raises(BadInputError, match="corrupt"):
        train_deepmpc(data, tmp_path / "w", (20, 20, 20), log=logs.append)


def test_saved_model_has_the_scaling_folded_in(cuts_tiny, tmp_path):
    from dlrobo_cut.training import load_model, prepare, save_model, scaled, train_deepmpc

    data = prepare(cd.load_cuts(cuts_tiny).cuts)
    model, _, _ = train_deepmpc(data, tmp_path / "w", (5, 5, 5), log=lambda m: None)
    path = save_model(tmp_path / "m", model, data.scaling, {"command": "test"})
    loaded, card = load_model(path)
    pos, frc, _ = cd.windows(data.split[2][:2])
    rel, forces, _ = cd.to_blocks(pos, frc)
    v, u = scaled(rel, forces, data.scaling)
    with torch.no_grad():
        expected = model(v, u).numpy() * data.scaling.vector("position")
        raw = loaded(torch.from_numpy(np.concatenate([rel, forces], -1)).float(), torch.from_numpy(forces).float())
    assert np.allclose(raw.numpy(), expected, atol=1e-6)
    assert card["format"] == "dlrobo-deepmpc"
    path.write_bytes(b"not safetensors")
    with pytest.raises(BadInputError, match="corrupt"):
        load_model(path)


def test_gaussian_process_keeps_the_kernel_its_validation_rollouts_prefer():
    from dlrobo_cut.baselines import GaussianProcess

    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 4))
    y = np.stack([np.sin(x[:, 0]), x[:, 1] * x[:, 2]], 1)
    tried = []

    def val(model):  # prefers the grid's middle kernel; records every one tried, and scores it as it predicts
        tried.append((model.length_scale, model.noise, model.predict(x[:5]).copy()))
        return abs(model.length_scale - 2.0) + abs(model.noise - 0.03)

    gp = GaussianProcess(samples=200, seed=0).fit(x, y, val)
    assert len(tried) == len(GaussianProcess.LENGTH_SCALES) * len(GaussianProcess.NOISES)
    assert (gp.length_scale, gp.noise) == (2.0, 0.03)
    chosen = [p for ls, noise, p in tried if (ls, noise) == (2.0, 0.03)][0]
    np.testing.assert_array_equal(gp.predict(x[:5]), chosen)  # the chosen kernel's own weights are kept
    assert gp.pairs == 200
    x_new = rng.normal(size=(50, 4)) * 0.5
    truth = np.stack([np.sin(x_new[:, 0]), x_new[:, 1] * x_new[:, 2]], 1)
    assert np.abs(gp.predict(x_new) - truth).mean() < 0.1


def test_gaussian_process_posterior_mean_equals_scikit_learns():
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF

    from dlrobo_cut.baselines import GaussianProcess

    rng = np.random.default_rng(1)
    x = rng.normal(size=(400, 6))
    y = np.stack([np.sin(x[:, 0]) * 3 + 1, x[:, 1] * x[:, 2], np.zeros(400)], 1)  # a constant output too
    gp = GaussianProcess(samples=300, seed=0).fit(x, y, lambda model: abs(model.length_scale - 1.5) + model.noise)
    assert (gp.length_scale, gp.noise) == (1.5, 0.01)
    pick = np.random.default_rng(0).choice(len(x), size=300, replace=False)  # the subsample fit() draws
    reference = GaussianProcessRegressor(RBF(1.5, "fixed"), alpha=0.01**2, optimizer=None, normalize_y=True)
    reference.fit(x[pick], y[pick])
    x_new = rng.normal(size=(50, 6))
    np.testing.assert_allclose(gp.predict(x_new), reference.predict(x_new), rtol=0, atol=1e-8)

"""DeepMPC control (secs 3.3.1, 3.7): the force optimiser, the two-process control loop, `dlrobo cut run`
and `dlrobo cut rates`."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.types import EndEffectorState, Pose
from dlrobo_cut.data import B, Scaling
from dlrobo_cut.model import DeepMPC
from dlrobo_cut.mpc import HISTORY, HORIZON, ControlLoop, CostParams, ForceOptimiser
from dlrobo_cut.plugin import SAMPLE_CUT, SHIPPED_MODEL

runner = CliRunner()


def _tiny_model(seed: int = 0) -> DeepMPC:
    torch.manual_seed(seed)
    return DeepMPC(n_oh=12, n_l=6, n_lh=6)


def _history() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(HISTORY) / 100
    pos = np.stack([0.02 * np.sin(2 * np.pi * t), np.zeros_like(t), 0.05 - 0.01 * t], 1)
    force = np.stack([5 * np.cos(2 * np.pi * t), 0.3 * np.ones_like(t), -8 - 2 * t], 1)
    return pos, force


def test_the_plan_recedes_with_the_horizon_and_holds_y_at_the_last_block():
    pos, force = _history()
    opt = ForceOptimiser(_tiny_model(), CostParams())
    opt.shift(HORIZON, force)  # the first plan: the last block's mean force
    assert np.allclose(opt.plan, force[-B:].mean(0))
    opt.plan[:, 0] = np.arange(HORIZON)
    opt.shift(3, force)
    assert np.array_equal(opt.plan[:-3, 0], np.arange(3, HORIZON)) and np.all(opt.plan[-3:, 0] == HORIZON - 1)
    assert np.allclose(opt.plan[:, 1], 0.3)


def test_adagrad_steps_lower_the_cost_and_keep_the_forces_where_the_model_saw_data():
    pos, force = _history()
    cost = CostParams()
    opt = ForceOptimiser(_tiny_model(), cost)
    opt.observe(pos, force)
    opt.shift(HORIZON, force)
    costs = [opt.iterate() for _ in range(40)]
    assert costs[-1] < costs[0]
    assert np.abs(opt.plan[:, 0]).max() <= cost.fx_max_n
    assert opt.plan[:, 2].min() >= cost.fz_min_n and opt.plan[:, 2].max() <= cost.fz_max_n


@pytest.mark.parametrize("recurrent", [True, False])
def test_the_hand_written_rollout_and_its_gradient_match_torch(recurrent):
    from dlrobo_cut.rollout import blocks_of, positions

    pos, force = _history()
    model = _tiny_model(1).double()
    model.recurrent = recurrent
    torch.nn.init.normal_(model.W_ll.weight, 0.0, 0.3)  # a recurrence that is not zero
    cost = CostParams(margin_m=0.03)  # the sawing term active on this history
    opt = ForceOptimiser(model, cost)
    opt.observe(pos, force)
    opt.shift(HORIZON, force)
    plan = opt.plan + np.random.default_rng(0).normal(0.0, 3.0, opt.plan.shape)
    value, grad = opt.cost_and_grad(plan)

    t_plan = torch.from_numpy(plan).requires_grad_(True)
    t_pos = opt.predict(pos, force, t_plan)
    v_last, latent, anchor, _ = opt._known
    x_blocks, _ = opt.rollout.forward(v_last, latent, blocks_of(plan))
    assert np.allclose(positions(x_blocks, anchor), t_pos.detach().numpy(), atol=1e-10)
    c = cost
    excess = torch.clamp((t_pos[:, 0] - c.saw_centre_m).abs() - c.saw_half_range_m + c.margin_m, min=0.0)
    xz = torch.cat([torch.from_numpy(force[-1][None]), t_plan], 0)[:, (0, 2)]
    d1, d2 = xz[1:] - xz[:-1], xz[2:] - 2 * xz[1:-1] + xz[:-2]
    total = (t_pos[:, 2].sum() + c.gamma * t_pos[-1, 2] + c.beta * (excess**2).sum() + c.smooth1 * (d1**2).sum()
             + c.smooth2 * (d2**2).sum() + c.l2 * (xz[1:] ** 2).sum())  # fmt: skip
    (t_grad,) = torch.autograd.grad(total, t_plan)
    assert float(excess.max().detach()) > 0 and value == pytest.approx(float(total.detach()), rel=1e-10)
    assert np.allclose(grad, t_grad.numpy(), rtol=1e-8, atol=1e-12)


def test_the_optimiser_predicts_exactly_what_cut_predict_does_on_a_recorded_cut(tmp_path):
    from dlrobo_cut import commands
    from dlrobo_cut.data import load_cut
    from dlrobo_cut.training import load_model

    at_s = 1.5
    expected = commands.predict(SHIPPED_MODEL, SAMPLE_CUT, at_s, None, None)
    model, _ = load_model(SHIPPED_MODEL)
    cut = load_cut(SAMPLE_CUT)
    last = (int(round(at_s * 100 / B)) + 1) * B - 1  # the last known sample of `cut predict --at`
    hp, hf = cut.position[last - HISTORY + 1 : last + 1], cut.force[last - HISTORY + 1 : last + 1]
    future = torch.from_numpy(cut.force[last + 1 : last + 1 + HORIZON]).float()
    with torch.no_grad():
        predicted = ForceOptimiser(model, CostParams()).predict(hp, hf, future).numpy()
    truth = cut.position[last + 1 : last + 1 + HORIZON]
    err = np.linalg.norm(predicted - truth, axis=-1)[-1] * 1000
    assert err == pytest.approx(expected["error_mm_at_0.5s"], abs=1e-3)


class PointMassKnife:
    """A 2 kg knife in a viscous item, force-controlled at 1 kHz (no simulator needed)."""

    limits = {"force_limit_n": 30.0, "control_period_s": 1e-3}

    def __init__(self) -> None:
        self.p, self.v, self.t = np.array([0.0, 0.0, 0.06]), np.zeros(3), 0.0
        self.sent: list[np.ndarray] = []

    def act(self, command):
        sent = command.clipped(self.limits)
        self.sent.append(sent.force)
        drag = -np.where(self.p[2] < 0.05, 60.0, 4.0) * self.v
        self.v = self.v + (sent.force + drag) / 2.0 * 1e-3
        self.p = self.p + self.v * 1e-3
        self.t += 1e-3
        return sent

    def end_effector_state(self):
        return EndEffectorState(Pose(self.p.copy(), np.array([1.0, 0, 0, 0])), self.v.copy(), np.zeros(3), self.t)

    def experimenter(self):
        return None  # no simulator behind it: nobody knows how deep the item is cut


def test_two_process_lockstep_control_is_reproducible_and_within_the_limits(tmp_path):
    from dlrobo_cut.training import save_model

    model_path = save_model(tmp_path / "m", _tiny_model(), Scaling(np.full(3, 1e-3), np.full(3, 5.0)), {})
    runs = []
    for _ in range(2):
        backend = PointMassKnife()
        result = ControlLoop(backend, max_seconds=1.2).deepmpc(model_path, "goo", clock="lockstep",
                                                              iterations_per_sample=2)  # fmt: skip
        runs.append((result, np.array(backend.sent)))
    (a, sent), (b, _) = runs
    assert np.array_equal(a.position, b.position) and len(a.position) == 121
    mpc = sent[800:]  # after the 0.8 s stiffness warm-up the plan drives X and Z
    assert np.abs(mpc[:, 0]).max() <= 12.0 and mpc[:, 2].max() <= 0.0 and mpc[:, 2].min() >= -30.0
    assert not a.through and a.depth_m > 0.0  # no experimenter's view: the knife's travel


def test_the_real_time_thread_runs_at_fifo_priority_where_the_os_allows_and_is_restored(monkeypatch):
    import os

    from dlrobo_cut import mpc

    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with mpc.realtime_scheduling(10) as policy:
        inside = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    if policy == "SCHED_FIFO 10":  # root or CAP_SYS_NICE, two cores or more (CI here)
        assert inside == (os.SCHED_FIFO, 10)
    else:
        assert policy == "SCHED_OTHER" and inside == before
    with mpc.realtime_scheduling(0) as policy:  # not asked
        assert policy == "SCHED_OTHER" and os.sched_getscheduler(0) == before[0]

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with mpc.realtime_scheduling(10) as policy:  # refused: runs as the OS schedules it, no error
        assert policy == "SCHED_OTHER" and os.sched_getscheduler(0) == before[0]
    loop = mpc.bare_loop(0.05, 1e-3, priority=10)
    assert loop["scheduling"] == "SCHED_OTHER" and loop["steps"] == 50


def test_the_pacer_never_starts_a_step_early():
    """Work that leaves less than the sleep's margin before the next step: the step waits for its time
    (before, it started up to 0.2 ms early, which the period error showed)."""
    import time

    from dlrobo_cut.mpc import Pacer

    pacer, period = Pacer(2e-3), 2e-3
    for k in range(60):
        pacer.wait(k)
        end = time.perf_counter() + (k % 4) * 0.6e-3  # 0 .. 1.8 ms of work: never late, sometimes just short
        while time.perf_counter() < end:
            pass
    due = pacer.t0 + period * np.arange(60)
    assert np.all(np.array(pacer.starts) >= due)


@pytest.fixture(scope="module")
def app():
    return make_app()


def test_cut_run_cuts_butter_with_the_shipped_model_on_the_simulated_pr2(app, tmp_path):
    out = tmp_path / "run.json"
    args = ["cut", "run", "--material", "butter", "--clock", "lockstep", "--seconds", "4", "--json", str(out),
            "--png", str(tmp_path / "run.png")]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    assert r["controller"] == "DeepMPC" and r["through"] and r["rate_cm_s"] > 1.0
    assert (tmp_path / "run.png").stat().st_size > 1000


def test_cut_run_bad_input_is_one_clear_line(app, junk_model):
    result = runner.invoke(app, ["cut", "run", "--material", "granite", "--controller", "generic"])
    assert result.exit_code == 2 and "unknown material" in result.stderr
    result = runner.invoke(app, ["cut", "run", "--model", str(junk_model)])
    assert result.exit_code == 2 and "corrupt" in result.stderr
    result = runner.invoke(app, ["cut", "run", "--temperature", "5000", "--controller", "generic"])
    assert result.exit_code == 2 and "outside the contact model's range" in result.stderr


def test_cut_rates_writes_the_table_beside_the_thesis(app, tmp_path):
    from pathlib import Path

    from scipy.stats import ttest_ind

    earlier = Path(__file__).parents[1] / "docs" / "results" / "cut-control.json"
    args = ["cut", "rates", "--material", "tofu", "--trials", "2", "--no-variety", "--seconds", "3",
            "--results", str(tmp_path), "--compare", str(earlier)]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    table = json.loads((tmp_path / "cut-control.json").read_text())
    assert table["robot"] == "pr2-articulated"
    (row,) = table["rows"]
    assert row["material"] == "tofu" and set(row["controllers"]) == {"generic stiffness", "tuned stiffness", "DeepMPC"}
    assert all(c["n"] == 2 and c["mean_cm_s"] > 0 for c in row["controllers"].values())
    mpc, tuned = row["controllers"]["DeepMPC"], row["controllers"]["tuned stiffness"]
    assert mpc["after_handover_cm_s"] > 0  # the MPC phase alone
    welch = ttest_ind(mpc["rates_cm_s"], tuned["rates_cm_s"], equal_var=False).pvalue
    assert mpc["p_value_vs_tuned"] == pytest.approx(welch)
    rt = table["realtime"]
    assert rt["optimiser_hz"] > rt["capped"]["optimiser_hz"] > 0  # free-running beats six steps a sample
    assert rt["missed_deadlines"] >= 0 and rt["bare_loop_missed_deadlines"] >= 0 and rt["p99_period_error_ms"] >= 0
    from dlrobo_cut.controllers import RT_PRIORITY

    assert rt["scheduling"] in (f"SCHED_FIFO {RT_PRIORITY}", "SCHED_OTHER")  # the CLI's default priority
    md = (tmp_path / "cut-control.md").read_text()
    assert "thesis" in md and "Before, on `" in md and "bare 1 kHz loop" in md
    assert (tmp_path / "cut-control.png").is_file()
    result = runner.invoke(app, ["cut", "rates", "--compare", str(tmp_path / "nothing.json")])
    assert result.exit_code == 2 and "does not exist" in result.stderr


def test_ctrl_c_during_a_cut_stops_both_processes_in_one_line(tmp_path):
    """Ctrl-C reaches the whole process group: the control process says "interrupted" and exits 130, the
    optimisation process (started with SIGINT ignored) prints no traceback, and the shared memory is freed."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    cmd = [sys.executable, "-m", "dlrobo", "cut", "run", "--material", "potato", "--seconds", "30"]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # not the shell's SIG_IGN
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")

    def optimiser_started() -> bool:  # a spawned multiprocessing child (not the resource tracker, nor a
        for pid in children.read_text().split():  # library's short-lived helper such as ldconfig)
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmdline:
                return True
        return False

    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline and not optimiser_started():
        time.sleep(0.05)  # until the optimisation process has been started
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output
    assert "interrupted" in output and "Traceback" not in output and "leaked" not in output, output

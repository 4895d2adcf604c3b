"""The cutting station on the articulated PR2: joint torques move the arm, and the knife link moves with it."""

import numpy as np
import pytest

from dlrobo.types import EndEffectorWrench

pytest.importorskip("sapien")
pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def pr2():
    from dlrobo_pr2.backend import PR2Backend

    backend = PR2Backend()
    backend.connect()
    yield backend
    backend.close()


def _hold(backend, target, steps, push_z=None):
    """A Cartesian spring to `target` (station frame), or a constant downward force `push_z` on Z."""
    for _ in range(steps):
        s = backend.end_effector_state()
        p, v = s.pose.position, s.velocity
        force = 600.0 * (target - p) - 40.0 * v
        if push_z is not None:
            force[2] = push_z
        backend.act(EndEffectorWrench(force=force))


def test_joint_torques_move_the_arm_and_the_knife_link_moves_with_it(pr2):
    pr2.reset(material="potato", knife="paring")
    station = pr2.station
    start = pr2.end_effector_state().pose.position.copy()
    assert np.allclose(start[:2], 0.0, atol=1e-3)  # the edge above the item's centre, just clear of its top
    assert 0.0 < start[2] - station.contact.material.height_m < 0.03
    knife0, q0 = station.knife_pose(), np.asarray(station.robot.get_qpos(), float)[station.arm]
    target = start + [0.03, 0.0, 0.02]  # forwards along the blade and up: clear of the item
    _hold(pr2, target, 1500)
    moved = pr2.end_effector_state().pose.position
    assert np.allclose(moved, target, atol=2e-3)
    assert np.abs(station.last_torque).max() > 0.0
    q1 = np.asarray(station.robot.get_qpos(), float)[station.arm]
    assert np.abs(q1 - q0).max() > 0.02  # the joints turned, not a floating body
    # SAPIEN's knife link moved exactly as pinocchio's edge frame says it did
    shift = station.knife_pose()[:3, 3] - knife0[:3, 3]
    assert np.allclose(shift, moved - start, atol=1e-4)
    assert np.allclose(station.knife_pose()[:3, :3], np.eye(3), atol=0.01)  # the blade still along X, edge down


def test_a_steady_push_on_the_board_is_the_commanded_force(pr2):
    pr2.reset(material="butter", knife="paring")
    start = pr2.end_effector_state().pose.position.copy()
    _hold(pr2, start, 3000, push_z=-15.0)  # through the butter, onto the board
    assert pr2.experimenter().cut_progress().severed
    forces = []
    for _ in range(10):
        _hold(pr2, np.zeros(3), 1, push_z=-15.0)
        forces.append(pr2.end_effector_state().force[2])
    assert np.mean(forces) == pytest.approx(15.0, rel=0.02)


def test_motor_torques_stay_within_the_descriptions_effort_limits(pr2):
    pr2.reset(material="potato", knife="paring")
    station = pr2.station
    for _ in range(20):  # past the backend's 30 N limit, straight to the station: the motors saturate
        station.step(np.array([0.0, 0.0, 200.0]), np.zeros(3))
        assert np.all(np.abs(station.last_torque) <= station.effort + 1e-9)
    assert np.any(np.isclose(np.abs(station.last_torque), station.effort))


def test_the_point_mass_arm_stays_available_for_comparison():
    from dlrobo_pr2.backend import PR2Backend

    backend = PR2Backend(cutting_arm="point-mass")
    backend.connect()
    try:
        backend.reset(material="potato")
        assert type(backend.station).__name__ == "CuttingStation"
    finally:
        backend.close()


@pytest.mark.parametrize("inside_the_lock", [False, True])
def test_killing_the_optimiser_mid_cut_holds_the_knife_then_lifts_it_clear(pr2, monkeypatch, inside_the_lock):
    """SIGKILL to the optimisation process: the control process notices within 20 ms, its stiffness
    fallback holds the knife and lifts it clear of the item, and no command ever passes the force limit.
    Killed inside the shared lock, the optimiser leaves it taken for good (here the test takes it just
    before the kill and keeps it): the control process must not wait on it."""
    import multiprocessing as mp
    import os
    import signal
    import threading
    import time

    from dlrobo_cut.mpc import ControlLoop
    from dlrobo_cut.plugin import SHIPPED_MODEL

    pr2.reset(material="potato")
    start_z = pr2.end_effector_state().pose.position[2]
    sent = []
    act = pr2.act

    def act_and_log(command):
        done = act(command)
        sent.append(done.force)
        return done

    monkeypatch.setattr(pr2, "act", act_and_log)
    spawn, locks = mp.get_context("spawn"), []
    make_lock = spawn.Lock
    monkeypatch.setattr(spawn, "Lock", lambda: locks.append(make_lock()) or locks[-1])
    loop = ControlLoop(pr2, max_seconds=6.0)
    killed = {}

    def kill_mid_cut():
        while loop.optimiser_pid is None:
            time.sleep(0.005)
        time.sleep(1.3)  # past the 0.8 s warm-up: DeepMPC is cutting
        if inside_the_lock:
            locks[0].acquire()  # never released: as the killed optimiser would leave it
        os.kill(loop.optimiser_pid, signal.SIGKILL)
        killed["at"] = time.perf_counter()

    killer = threading.Thread(target=kill_mid_cut)
    killer.start()
    result = loop.deepmpc(str(SHIPPED_MODEL), "potato", clock="real")
    killer.join()
    assert result.fault and "died" in result.fault
    assert result.scheduling in (f"SCHED_FIFO {loop.rt_priority}", "SCHED_OTHER")  # the 1 kHz thread's, real clock
    assert loop.fault_detected[1] - killed["at"] < 0.02
    assert 0.8 < loop.fault_detected[0] < result.seconds
    assert np.abs(np.array(sent)).max() <= pr2.limits["force_limit_n"] + 1e-9
    assert pr2.end_effector_state().pose.position[2] >= start_z  # lifted clear of the item
    assert not result.through and result.seconds > loop.fault_detected[0] + 0.2  # held 0.2 s, then lifted


def test_a_model_that_does_not_fit_the_robots_inputs_is_refused_before_the_arm_moves(pr2, tmp_path):
    import json
    import shutil

    from dlrobo.errors import BadInputError
    from dlrobo_cut.mpc import ControlLoop
    from dlrobo_cut.plugin import SHIPPED_MODEL

    for change in ({"rate_hz": 300}, {"past_blocks": 3}):
        model = tmp_path / "m.safetensors"
        shutil.copy(SHIPPED_MODEL.with_suffix(".safetensors"), model)
        card = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
        (tmp_path / "m.json").write_text(json.dumps({**card, **change}))
        pr2.reset(material="potato")
        before = pr2.end_effector_state().pose.position.copy()
        with pytest.raises(BadInputError, match="does not fit"):
            ControlLoop(pr2).deepmpc(str(model), "potato")
        assert np.array_equal(pr2.end_effector_state().pose.position, before)

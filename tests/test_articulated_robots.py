"""The PR2 and Baxter as articulated robots from example-robot-data: the descriptions load, the joints follow
their trajectories, the tool frame reaches a reachable target and an unreachable one is reported as such."""

import numpy as np
import pytest

from dlrobo_sapien.descriptions import loadable_urdf
from dlrobo_sapien.grasping import Placement
from dlrobo_sapien.objects import library
from dlrobo_sapien.tabletop import TOP_DOWN_GRASP


def test_the_loadable_pr2_description_has_no_transmissions_and_absolute_meshes():
    text = loadable_urdf("pr2").read_text()
    assert "<transmission" not in text and "package://" not in text
    assert "l_gripper_tool_frame" in text and "head_tilt_joint" in text


def _robot(name):
    from dlrobo.plugins import discover

    registry = discover(env={})
    backend = registry.create(registry.backends[name])
    backend.connect()
    backend.reset(object_id=None)
    return backend


@pytest.mark.sapien
@pytest.mark.parametrize("name", ["pr2", "baxter"])
def test_the_arm_follows_its_trajectory_and_reaches_a_target(name):
    backend = _robot(name)
    try:
        rt = backend.world
        target_point = rt.table_origin() + np.array([0.02, -0.03, 0.15])
        target = np.eye(4)
        target[:3, :3], target[:3, 3] = TOP_DOWN_GRASP @ rt.spec.tool_from_grasp, target_point
        _, arm, _ = rt.new_trial(library(1)[0], Placement(0.3, 0.3, 0.0), 0.08)  # the object out of the way
        angles = rt.kin.solve(target, arm.arm_targets(), tries=8)
        assert angles is not None
        lo, hi = np.array(rt.kin.limits).T
        assert np.all(angles >= lo - 1e-9) and np.all(angles <= hi + 1e-9)  # within the joint limits
        arm.keep_trace = True
        assert arm.move_to(angles) and arm.hold(0.5)
        times, commanded, measured = zip(*arm.trace, strict=True)
        lag = np.abs(np.array(commanded) - np.array(measured)).max(axis=1)
        assert np.all(np.diff(times) > 0) and lag.max() < 0.1  # the joints follow the commanded trajectory
        miss = np.linalg.norm(arm.tool_pose()[:3, 3] - target_point)
        if rt.spec.joint_friction == 0:  # the PR2's stiff drives
            assert np.allclose(measured[-1], angles, atol=0.01)
            assert miss < 0.01  # the gripper frame within 1 cm
        else:  # Baxter's compliant arm: its joint friction stops it short, by up to the thesis's 2 cm
            assert 0.002 < miss < 0.025 and np.allclose(measured[-1], angles, atol=0.03)
        # sensed through the robot's own links: the head camera looks at the workspace
        frame = backend.capture_rgbd()
        forward = frame.camera_pose.rotation()[:, 0]
        to_table = rt.table_origin() - frame.camera_pose.position
        cosine = np.clip(forward @ to_table / np.linalg.norm(to_table), -1.0, 1.0)
        assert np.degrees(np.arccos(cosine)) < 3.0
        # out of reach: 2 m in front of the robot
        far = target.copy()
        far[:3, 3] = [2.0, 0.2, rt.table.top_z + 0.1]
        assert rt.kin.solve(far, arm.arm_targets(), tries=4) is None
    finally:
        backend.close()


@pytest.mark.sapien
def test_an_unreachable_grasp_is_reported_and_nothing_moves():
    from dlrobo.types import GraspCommand, Pose

    backend = _robot("pr2")
    try:
        backend.reset(object_id=0)
        far = GraspCommand(Pose.from_yaw([1.6, 0.2, 0.76], 0.0), np.array([0.0, 0.0, -1.0]), 0.08)
        outcome = backend.grasp(far)
        assert not outcome.held and outcome.cause == "unreachable" and backend.last_run.trace == []
    finally:
        backend.close()


@pytest.mark.sapien
def test_baxter_servos_with_its_hand_camera_when_asked():
    from dlrobo.plugins import discover
    from tests.test_grasp_robot import _marker_grasp

    registry = discover(env={})
    with registry.create(registry.backends["baxter"], servo=True) as baxter:
        lab, _, command = _marker_grasp(baxter)
        baxter.select_gripper("thin")
        outcome = baxter.grasp(command)
        (own, table), *_ = baxter.world._hand_calibration.values()  # its look at the bare table, fingers open
        assert table.min() > 150 and 0.0 < own.mean() < 0.5  # the white table; some pixels are its own fingers
        run = baxter.last_run
        # the compliant arm stops short of the pre-grasp; the hand camera saw the marker and corrected
        assert 0.002 < run.pre_grasp_error_m < 0.025
        assert 1 <= run.servo_steps <= 4 and run.servo_error_m is not None
        assert lab.judge(outcome) in ("held", "dropped")
    with registry.create(registry.backends["baxter"]) as baxter:  # off by default (docs/notes/grasp.md)
        baxter.capture_rgbd()
        assert baxter.world.hand is None

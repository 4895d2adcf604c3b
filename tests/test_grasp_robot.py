"""`dlrobo grasp run`: detected rectangles become grasps in the robot's frame, executed by the simulated
PR2 and Baxter (thesis sec. 2.8)."""

import json

import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo.types import CameraIntrinsics, Pose, RGBDFrame
from dlrobo_grasp.rectangles import GraspRectangle
from dlrobo_grasp.robot import (
    grasp_command,
    preselect_setting,
    settings_of,
    table_height,
    top_down_grasp,
    wilson_interval,
)

K = CameraIntrinsics.from_fov(640, 480, np.deg2rad(57.0))
LOOK_DOWN = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # optical axis (x) turned to -z


def top_view(box_top: float | None):
    """A camera 0.75 m above a table top at z = 0.75, looking straight down; a 40 px box at the centre."""
    depth = np.full((480, 640), 0.75, np.float32)
    if box_top is not None:
        depth[220:260, 300:340] = 1.5 - box_top
    return RGBDFrame(np.zeros((480, 640, 3), np.uint8), depth, K, camera_pose=Pose(np.array([0.7, 0, 1.5]), LOOK_DOWN))


def test_a_rectangle_becomes_a_grasp_in_the_robot_frame():
    frame = top_view(0.85)  # a box 10 cm tall
    assert table_height(top_view(None)) == pytest.approx(0.75)
    rect = GraspRectangle.from_center(319.5, 239.5, 0.0, 60, 20)  # opening axis along the image rows
    command = grasp_command(rect, frame, 0.75)
    x, y, z = command.pose.position
    assert (x, y) == pytest.approx((0.7, 0.0), abs=2e-3)
    assert z == pytest.approx(0.85 - 0.04)  # sec. 2.8: 4 cm past the closest point of the central third
    assert command.opening_m == pytest.approx(0.08)  # the gripper fully open, whatever the rectangle's opening
    assert grasp_command(rect, frame, 0.75, 0.04).opening_m == pytest.approx(0.04)
    labelled = top_down_grasp([319.5, 239.5, 0.0, 60, 20], frame.depth, frame.to_world, 0.75)  # the labels' rule
    assert labelled[2] == pytest.approx(0.85 - 0.02) and labelled[4] == pytest.approx(60 * 0.65 / K.fx, rel=1e-6)
    assert abs(np.sin(command.pose.yaw - (-np.pi / 2))) < 1e-9  # image right is world -y here
    assert np.allclose(command.approach, [0, 0, -1], atol=1e-6)  # a flat top: straight down
    low = grasp_command(rect, top_view(0.752), 0.75)  # a flat object: the fingertips stay 4 mm above the table
    assert low.pose.position[2] == pytest.approx(0.754)
    hole = top_view(0.79)
    hole.depth[200:280, 300:340] = np.nan
    assert grasp_command(rect, hole, 0.75) is None  # no depth in the rectangle's central third
    assert grasp_command(rect, hole, 0.75, approach="normal") is None
    with pytest.raises(BadInputError, match="approach"):
        grasp_command(rect, frame, 0.75, approach="sideways")


def slope_view(tilt_deg: float) -> RGBDFrame:
    """The top view of a plane through (0.7, 0, 0.85) leaning `tilt_deg` about the world y axis."""
    normal = np.array([np.sin(np.deg2rad(tilt_deg)), 0.0, np.cos(np.deg2rad(tilt_deg))])
    base = top_view(None)
    vv, uu = np.mgrid[0:480, 0:640]
    centre = base.camera_pose.position
    ray = base.to_world(uu.ravel(), vv.ravel(), np.ones(uu.size)) - centre  # world point at unit depth
    depth = (normal @ np.array([0.7, 0.0, 0.85]) - normal @ centre) / (ray @ normal)
    depth = np.where((depth > 0) & (depth < 5), depth, np.nan).reshape(480, 640).astype(np.float32)
    return RGBDFrame(base.rgb, depth, K, camera_pose=base.camera_pose)


def test_the_approach_is_against_the_surface_normal_within_the_arms_reach():
    rect = GraspRectangle.from_center(319.5, 239.5, 0.0, 60, 20)  # opening along the image rows: world y
    for tilt, expected in ((30.0, 30.0), (75.0, 60.0)):  # beyond 60 deg the arm comes in at 60
        command = grasp_command(rect, slope_view(tilt), 0.75, approach="normal")
        a = command.approach
        lean = np.degrees(np.arccos(-a[2]))
        assert lean == pytest.approx(expected, abs=1.0) and a[0] < 0 and abs(a[1]) < 1e-3  # into the slope
        opening_axis = command.pose.rotation()[:, 0]
        assert abs(opening_axis @ a) < 1e-9 and abs(opening_axis[1]) > 0.99
        point = command.pose.position - 0.04 * a  # the grasping point: the centre at the closest depth
        rise = 10 * 0.65 / K.fx * np.tan(np.deg2rad(tilt))  # the central third reaches 10 px up the slope
        assert 0.85 - 1e-3 < point[2] < 0.85 + rise + 2e-3


def test_wilson_interval():
    low, high = wilson_interval(84, 100)
    assert low == pytest.approx(0.7564, abs=1e-3) and high == pytest.approx(0.9000, abs=1e-3)
    assert np.isnan(wilson_interval(0, 0)[0])


def _marker_grasp(robot):
    """A frame of the library's first marker (a 2.3 cm thick capsule) and a grasp across it, 40 px open;
    placed by the robot's experimenter."""
    from dlrobo_grasp.search import object_mask

    lab = robot.experimenter()
    marker = next(o for o in lab.catalogue() if o["name"] == "marker")["object_id"]
    lab.clear()
    background = robot.capture_rgbd()
    lab.place(marker, 0.0, 0.0, 0.3, seed=1)
    frame = robot.capture_rgbd()
    v, u = np.nonzero(object_mask(frame.rgb, background.rgb, frame.depth).mask)
    _, axes = np.linalg.eigh(np.cov(np.stack([u, v])))
    across = np.arctan2(axes[1, 1], axes[0, 1]) + np.pi / 2  # the mask's long axis, turned a right angle
    rect = GraspRectangle.from_center(u.mean(), v.mean(), across, 40, 20)
    return lab, marker, grasp_command(rect, frame, table_height(background))


@pytest.mark.sapien
def test_the_gripper_setting_decides_whether_a_thin_object_is_held():
    from dlrobo.plugins import discover

    registry = discover(env={})
    with registry.create(registry.backends["pr2"]) as pr2:
        lab, _, command = _marker_grasp(pr2)
        outcome = pr2.grasp(command)
        assert outcome.held and lab.judge(outcome) == "held", outcome.cause  # the PR2's gripper closes fully
    with registry.create(registry.backends["baxter"]) as baxter:
        lab, marker, command = _marker_grasp(baxter)
        baxter.select_gripper("wide")
        outcome = baxter.grasp(command)
        assert not outcome.held and lab.judge(outcome) == "dropped"  # the wide setting stops at 4 cm
        baxter.select_gripper("thin")
        outcome = baxter.grasp(command)
        assert outcome.held and outcome.sent.opening_m == pytest.approx(0.04)  # the thin one opens 4 cm
        # the experimenter's floating gripper agrees: the thin setting holds the marker, the wide one not
        assert lab.viable([command], "thin") and not lab.viable([command], "wide")
        lab.clear()
        assert not baxter.grasp(command).held  # nothing on the table, nothing held
        background = baxter.capture_rgbd()  # the experimenter pre-selects the thin setting for the marker
        setting = preselect_setting(baxter, lab, marker, background, table_height(background),
                                    settings_of(baxter), 0)  # fmt: skip
        assert setting == "thin"
        with pytest.raises(Exception, match="gripper setting"):
            baxter.select_gripper("huge")


@pytest.mark.sapien
def test_grasp_run_through_the_cli(tmp_path):
    from typer.testing import CliRunner

    from dlrobo.cli import make_app
    from dlrobo.plugins import discover

    out = tmp_path / "run.json"
    args = ["grasp", "run", "--robot", "baxter", "--trials", "1", "--distinct", "1", "--seed", "3"]
    result = CliRunner().invoke(make_app(discover(env={})), [*args, "--json", str(out), "--results", str(tmp_path)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["robot"] == "baxter" and doc["trials"] + doc["not_graspable"] == 1 and len(doc["rows"]) == 1
    assert doc["thesis_success"] == 0.84 and 0.0 <= doc["success"] <= 1.0
    for row in doc["rows"]:
        assert row["setting"] in ("wide", "thin", "") and isinstance(row["held"], bool)
        assert row["cause"] in ("held", "dropped", "unreachable", "collision", "no detection", "not graspable")
    assert doc["robot_model"] == "articulated" and sum(doc["causes"].values()) == doc["trials"]
    assert (tmp_path / "grasp-robot-baxter.png").read_bytes()[:4] == b"\x89PNG"
    assert "thesis" in (tmp_path / "grasp-robot-baxter.md").read_text()
    assert json.loads((tmp_path / "grasp-robot-baxter.json").read_text())["rows"] == doc["rows"]

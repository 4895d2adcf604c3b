import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo.types import CameraIntrinsics, EndEffectorWrench, GraspCommand, Pose, PositionTarget, RGBDFrame

K = CameraIntrinsics.from_fov(4, 3, np.deg2rad(90.0))


def frame(rgb=None, depth=None, intrinsics=K):
    rgb = np.zeros((3, 4, 3), np.uint8) if rgb is None else rgb
    depth = np.ones((3, 4), np.float32) if depth is None else depth
    return RGBDFrame(rgb=rgb, depth=depth, intrinsics=intrinsics)


def test_intrinsics_from_fov():
    assert K.fx == pytest.approx(2.0) and (K.cx, K.cy) == (2.0, 1.5)
    assert K.matrix()[0, 0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"rgb": np.zeros((3, 4), np.uint8)}, "uint8"),
        ({"rgb": np.zeros((3, 4, 3), np.float32)}, "uint8"),
        ({"depth": np.ones((3, 5), np.float32)}, "does not match"),
        ({"depth": -np.ones((3, 4), np.float32)}, "non-negative"),
        ({"intrinsics": CameraIntrinsics.from_fov(8, 6, 1.0)}, "intrinsics"),
        ({"rgb": np.zeros((0, 4, 3), np.uint8), "depth": np.ones((0, 4))}, "empty"),
    ],
)
def test_bad_frames_are_clear_errors(kwargs, message):
    with pytest.raises(BadInputError, match=message):
        frame(**kwargs)


def test_nan_depth_is_a_missing_return_not_an_error():
    depth = np.ones((3, 4), np.float32)
    depth[0, 0] = np.nan
    depth[0, 1] = 0.0
    f = frame(depth=depth)
    assert f.valid_depth.sum() == 10


def test_pose_normalises_and_validates():
    assert np.allclose(Pose(np.zeros(3), np.array([2.0, 0, 0, 0])).quaternion, [1, 0, 0, 0])
    with pytest.raises(BadInputError):
        Pose(np.array([np.nan, 0, 0]))
    with pytest.raises(BadInputError):
        Pose(np.zeros(3), np.zeros(4))


def test_wrench_clipping_per_axis_and_nan_to_zero():
    limits = {"force_limit_n": 30.0, "torque_limit_nm": 1.0}
    sent = EndEffectorWrench(np.array([40.0, -31.0, np.nan]), np.array([0.5, -5.0, 2.0])).clipped(limits)
    assert np.allclose(sent.force, [30.0, -30.0, 0.0]) and np.allclose(sent.torque, [0.5, -1.0, 1.0])


def test_grasp_clipping():
    cmd = GraspCommand(Pose(), approach=np.array([0.0, 0.0, -3.0]), opening_m=0.2)
    sent = cmd.clipped({"gripper_max_opening_m": 0.08})
    assert sent.opening_m == pytest.approx(0.08) and np.allclose(sent.approach, [0, 0, -1])
    with pytest.raises(BadInputError):
        GraspCommand(Pose(), approach=np.zeros(3), opening_m=0.01).clipped({})


def test_position_target_clipping_keeps_the_vehicle_in_its_box():
    sent = PositionTarget(30.0, 40.0, -100.0).clipped({"max_target_distance_m": 10.0, "max_altitude_m": 5.0})
    assert sent.down == pytest.approx(-5.0)
    assert np.hypot(sent.north, sent.east) <= 10.0
    assert PositionTarget(0.0, 0.0, 3.0).clipped({"max_altitude_m": 5.0}).down == 0.0  # never below ground


def test_pose_yaw_and_rotation():
    pose = Pose.from_yaw([1.0, 2.0, 3.0], np.deg2rad(120.0))
    assert pose.yaw == pytest.approx(np.deg2rad(120.0))
    assert np.allclose(pose.rotation() @ [1.0, 0.0, 0.0], [np.cos(np.deg2rad(120)), np.sin(np.deg2rad(120)), 0.0])
    q = np.array([0.3, 0.5, -0.2, 0.7])
    r = Pose(np.zeros(3), q).rotation()
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)


def test_pixels_to_world_for_a_camera_looking_straight_down():
    # camera 2 m above the origin, optical axis (its x) pointing down, its left (y) along world +y:
    # a pitch of +90 deg about y
    down = Pose(np.array([0.0, 0.0, 2.0]), np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]))
    f = RGBDFrame(np.zeros((3, 4, 3), np.uint8), np.full((3, 4), 2.0, np.float32), K, camera_pose=down)
    centre = f.to_world([1.5], [1.0], [2.0])[0]  # pixel (1.5, 1.0) spans the principal point (2.0, 1.5)
    assert np.allclose(centre, [0.0, 0.0, 0.0], atol=1e-12)
    right = f.to_world([3.5], [1.0], [2.0])[0]  # 2 px right of the principal point, fx = 2: 1 m per metre
    image_right = down.rotation() @ [0.0, -1.0, 0.0]  # the camera's right is its -y
    assert np.allclose(right, 2.0 * image_right, atol=1e-12)
    with pytest.raises(BadInputError, match="camera pose"):
        frame().to_world([0], [0], [1.0])


def test_a_pose_from_a_rotation_matrix_has_that_rotation():
    rng = np.random.default_rng(0)
    for q in [*rng.normal(size=(20, 4)), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)]:  # incl. half turns
        rotation = Pose(np.zeros(3), q).rotation()
        pose = Pose.from_matrix([1.0, 2.0, 3.0], rotation)
        assert np.allclose(pose.rotation(), rotation) and np.allclose(pose.position, [1.0, 2.0, 3.0])

"""`dlrobo avoid fly`: the manoeuvre library's masks, the MAVLink vehicle simulator and client, and the
flight experiment end to end."""

import json
import socket

import numpy as np
import pytest
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.types import PositionTarget
from dlrobo_airrobot.backend import AirRobotBackend
from dlrobo_airrobot.vehicle import CAMERA, Primitive
from dlrobo_avoid.flight import MOTIONS, CameraModel, choose, motion_mask, waypoints

runner = CliRunner()
CAM = CameraModel(**CAMERA)


def test_distances_to_the_collision_primitives():
    trunk = Primitive("cylinder", (5.0, 0.0, 0.0), (0.3, 0.3, 4.0))
    assert trunk.distance(np.array([5.0, 1.3, 2.0])) == pytest.approx(1.0)
    assert trunk.distance(np.array([5.0, 0.0, 5.0])) == pytest.approx(1.0)  # above the top
    assert trunk.distance(np.array([5.0, 0.1, 1.0])) == 0.0  # inside
    crown = Primitive("sphere", (0.0, 0.0, 3.0), (1.0, 1.0, 1.0))
    assert crown.distance(np.array([0.0, 0.0, 5.0])) == pytest.approx(1.0)
    plank = Primitive("box", (0.0, 0.0, 1.0), (0.1, 2.0, 1.0), yaw=np.pi / 2)  # turned: long along x
    assert plank.distance(np.array([1.5, 0.0, 1.0])) == 0.0 and plank.distance(np.array([0.0, 1.0, 1.0])) > 0.8


def test_the_camera_model_matches_the_vehicle_and_projects_the_optical_axis_to_the_centre():
    assert dict(AirRobotBackend.camera_model) == CAMERA
    axis = np.array([[np.cos(CAM.pitch_rad) * 7.0, 0.0, np.sin(CAM.pitch_rad) * 7.0]])
    assert np.allclose(CAM.project(axis), [[CAM.width / 2, CAM.height / 2]])
    assert CAM.project(np.array([[5.0, 1.0, 0.0]]))[0, 0] < CAM.width / 2  # left is left


def test_masks_follow_the_motions_and_ignore_the_top_of_the_image():
    masks = {m: motion_mask(CAM, m) for m in MOTIONS}
    cols = {m: np.nonzero(masks[m])[1].mean() for m in ("forwards", "diagonal-left", "diagonal-right")}
    assert cols["diagonal-left"] < cols["forwards"] < cols["diagonal-right"]
    assert abs(cols["forwards"] - CAM.width / 2) < 2
    assert not masks["upwards"].any()  # the climb leaves the view
    assert all(not m[: CAM.height // 3].any() for m in masks.values())


def test_the_first_safe_motion_in_preference_order_is_chosen():
    masks = {m: motion_mask(CAM, m) for m in MOTIONS}
    order = ("diagonal-left", "diagonal-right", "forwards")
    labels = np.zeros((30, 40))
    assert choose(labels, masks, order, 250)[0] == "diagonal-left"
    labels[12:, :14] = 1  # an obstacle on the left, on the region grid
    chosen, safe = choose(labels, masks, order, 250)
    assert chosen == "diagonal-right" and not safe["diagonal-left"]
    labels[:] = 1
    assert choose(labels, masks, order, 250)[0] is None
    plan = waypoints("upwards", np.array([0.0, 0.0, -2.0]))
    assert [(p.north, p.east, p.down) for p in plan] == [(0.0, 0.0, -5.0), (10.0, 0.0, -5.0)]


@pytest.fixture(scope="module")
def vehicle():
    with AirRobotBackend() as v:
        yield v


def test_the_simulator_flies_guided_targets_over_mavlink_and_sends_frames(vehicle):
    vehicle.reset(seed=3, obstacle_class="poles", speedup=5)
    start = vehicle.vehicle_state().position_ned
    assert start[2] < -1.0  # hovering at the scene's camera height
    image = vehicle.capture_image()
    truth = vehicle.experimenter().ground_truth()
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8 and truth.shape == (240, 320)
    assert 0.0 < truth.mean() < 0.5  # the pole is in view, the sky is not an obstacle
    reached = vehicle.fly_to(PositionTarget(start[0] + 1.0, start[1] - 1.0, start[2]))
    assert np.allclose(reached.position_ned[:2], start[:2] + [1.0, -1.0], atol=0.3)
    assert not vehicle.experimenter().collided()
    assert vehicle.param("SIM_SEED") == 3


def test_touching_the_ground_latches_a_collision_until_the_reset(vehicle):
    vehicle.reset(seed=3, obstacle_class="poles", speedup=5)
    start = vehicle.vehicle_state().position_ned
    vehicle.fly_to(PositionTarget(start[0], start[1], -0.2))  # 0.2 m up: the 0.5 m vehicle touches the ground
    assert vehicle.experimenter().collided()
    vehicle.reset(seed=3, obstacle_class="poles", speedup=5)
    assert not vehicle.experimenter().collided()


def test_garbage_on_the_link_is_counted_and_the_flight_goes_on(vehicle):
    vehicle.reset(seed=4, obstacle_class="fences", speedup=5)
    port = vehicle.link.port.getsockname()[1]
    rng = np.random.default_rng(0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(20):
            s.sendto(bytes([0xFD]) + rng.bytes(40), ("127.0.0.1", port))  # a MAVLink 2 start byte, then noise
    before = vehicle._errors_on_link
    image = vehicle.capture_image()
    state = vehicle.vehicle_state()
    assert image.shape == (240, 320, 3) and np.isfinite(state.position_ned).all()
    assert vehicle._errors_on_link > before


def test_avoid_fly_writes_table_4_2_beside_the_thesis_over_a_signed_link(tmp_path):
    (tmp_path / "key").write_bytes(bytes(range(1, 33)))
    args = ["avoid", "fly", "--obstacle", "poles", "--trials", "1", "--results", str(tmp_path)]
    result = runner.invoke(make_app(), args, env={"DLROBO_MAVLINK_KEY": str(tmp_path / "key")})
    assert result.exit_code == 0, result.output
    table = json.loads((tmp_path / "avoid-flight.json").read_text())
    assert table["signed"] and table["signature_drops"] == 0
    (row,) = table["rows"]
    assert row["class"] == "poles" and row["tests"] == 1 and row["thesis"]["tests"] == 8
    assert set(row["trials"][0]) >= {"chosen", "ideal", "classification", "motion", "overall", "library"}
    assert (tmp_path / "avoid-flight.md").is_file() and (tmp_path / "avoid-flight.png").stat().st_size > 1000


def test_avoid_fly_refuses_a_class_without_manoeuvres(tmp_path):
    result = runner.invoke(make_app(), ["avoid", "fly", "--obstacle", "buildings", "--results", str(tmp_path)])
    assert result.exit_code == 2 and "no manoeuvres" in result.stderr


def test_the_vehicle_ignores_malformed_targets_and_parameters():
    from dlrobo_airrobot.vehicle import Vehicle

    class Msg:
        def __init__(self, kind, **fields):
            self._kind, self.__dict__ = kind, {**fields, "_kind": kind}

        def get_type(self):
            return self._kind

    v = Vehicle("udpin:127.0.0.1:0")
    v.armed, v.flying, v.mode, v.target = True, True, 4, v.p.copy()
    v._handle(Msg("SET_POSITION_TARGET_LOCAL_NED", x=float("nan"), y=0.0, z=-2.0))
    v._handle(Msg("PARAM_SET", param_id="SIM_SPEEDUP", param_value=float("inf")))
    v._handle(Msg("PARAM_SET", param_id="SIM_COLLIDED", param_value=1.0))  # read-only
    v._step(0.02)
    assert np.isfinite(v.p).all() and v.params["SIM_SPEEDUP"] == 1.0 and v.params["SIM_COLLIDED"] == 0.0
    v.link.close()


def test_the_series_course_has_a_fence_then_a_pole_and_starts_below_the_fence():
    from dlrobo_sapien.outdoor import sample_series

    scene = sample_series(np.random.default_rng(0))
    fence, pole = (t for t in scene.things if t.obstacle)
    assert (fence.kind, pole.kind) == ("fences", "poles")
    assert 4.0 <= scene.obstacle_distance_m <= 6.0 and 12.0 <= pole.parts[0].position[0] <= 15.0
    assert scene.camera_eye[2] < max(p.position[2] + p.size[2] for p in fence.parts)


def test_avoid_fly_series_writes_fig_4_8(tmp_path):
    result = runner.invoke(make_app(), ["avoid", "fly", "--series", "--trials", "1", "--results", str(tmp_path)])
    assert result.exit_code == 0, result.output
    table = json.loads((tmp_path / "avoid-series.json").read_text())
    (run,) = table["runs"]
    assert run["outcome"] in ("through", "collided", "held", "stopped") and run["motions"]
    assert len(run["path_ned"]) >= 2 and (tmp_path / "avoid-series.png").stat().st_size > 1000

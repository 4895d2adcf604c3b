"""Test helpers for plugin authors: a fake backend and contract suites, one per capability.

Run the contracts against your own backend by subclassing them in a test module:

    from dlrobo.testing import BackendContract

    class TestMyRobotContract(BackendContract):
        backend_class = MyRobotBackend          # or override make_backend()

`BackendContract` is every suite at once: the life cycle (`LifeCycleContract`), one suite per capability
(`RGBDCameraContract`, `GrasperContract`, `ForceArmContract`, `SpikingComputeContract`) and the
simulator's tabletop experimenter (`TabletopExperimenterContract`); each can also be used alone. Every
check that needs a capability is skipped for backends without it; a capability that raises NotBuiltError
is reported as a skip that names what is not built.
"""

from __future__ import annotations

from contextlib import contextmanager
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import pytest

from dlrobo.backend import Backend
from dlrobo.capabilities import CAPABILITY_PROTOCOLS, ForceArm, Grasper, RGBDCamera, TabletopExperimenter
from dlrobo.errors import BadInputError, NotBuiltError, NotConnectedError
from dlrobo.types import (
    CameraIntrinsics,
    EndEffectorState,
    EndEffectorWrench,
    GraspCommand,
    GraspOutcome,
    Pose,
    RGBDFrame,
)

FAKE_TABLE_DEPTH_M = 1.0
FAKE_BOX_DEPTH_M = 0.9


class FakeBackend(Backend, RGBDCamera, Grasper, ForceArm):
    """A backend with every manipulation capability and no simulator behind it (so no experimenter).

    Its camera sees a grey plane at 1.0 m with an orange box face at 0.9 m in the middle third of the
    image; the depth of the top-left 8x8 corner is missing (NaN). Commands it is sent are kept in `sent`;
    a grasp holds nothing (it reports no cause: whether something is held is the experimenter's call).
    """

    summary = "In-memory fake robot for tests (synthetic RGB-D frame, records commands)"
    kind = "fake"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper", "force_control"})
    limits = MappingProxyType(
        {"gripper_max_opening_m": 0.08, "force_limit_n": 30.0, "torque_limit_nm": 3.0, "control_period_s": 0.01}
    )
    gripper_settings = MappingProxyType({"standard": (0.08, 0.0)})

    def __init__(self, width: int = 160, height: int = 120, **options: Any) -> None:
        super().__init__(**options)
        self.width, self.height = width, height
        self.sent: list[Any] = []

    def _send(self, command: Any) -> None:
        self.sent.append(command)

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        self.sent.append(command)
        return GraspOutcome(command, False)

    def _select_gripper(self, setting: str) -> None:
        pass

    def _end_effector_state(self) -> EndEffectorState:
        return EndEffectorState(pose=Pose(np.array([0.6, 0.0, 0.8])), velocity=np.zeros(3), force=np.zeros(3))

    def _capture_rgbd(self) -> RGBDFrame:
        h, w = self.height, self.width
        rgb = np.full((h, w, 3), 128, np.uint8)
        depth = np.full((h, w), FAKE_TABLE_DEPTH_M, np.float32)
        box = (slice(h // 3, 2 * h // 3), slice(w // 3, 2 * w // 3))
        rgb[box] = (230, 120, 30)
        depth[box] = FAKE_BOX_DEPTH_M
        depth[:8, :8] = np.nan
        intrinsics = CameraIntrinsics.from_fov(w, h, np.deg2rad(57.0))
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=intrinsics)


@contextmanager
def _skip_if_not_built():
    try:
        yield
    except NotBuiltError as exc:
        pytest.skip(f"not built: {exc}")


class _Fixtures:
    backend_class: ClassVar[type[Backend] | None] = None

    def make_backend(self) -> Backend:
        if self.backend_class is None:
            raise TypeError("set backend_class (or override make_backend) in your BackendContract subclass")
        return self.backend_class()

    @pytest.fixture
    def backend(self):
        backend = self.make_backend()
        try:
            yield backend
        finally:
            backend.close()

    @pytest.fixture
    def connected(self, backend):
        with _skip_if_not_built():
            backend.connect()
        return backend


def _needs(backend: Backend, capability: str) -> None:
    if capability not in backend.capabilities:
        pytest.skip(f"no {capability} capability")


class LifeCycleContract(_Fixtures):
    """What every backend promises: it declares itself, implements what it declares, connects and closes."""

    def test_declares_itself_before_connecting(self, backend: Backend) -> None:
        assert not backend.is_connected
        assert isinstance(backend.kind, str) and backend.kind
        assert isinstance(backend.capabilities, frozenset) and backend.capabilities
        assert all(isinstance(c, str) and c for c in backend.capabilities)
        assert all(isinstance(v, float | int) for v in backend.limits.values())

    def test_implements_the_protocol_of_every_declared_capability(self, backend: Backend) -> None:
        for capability in backend.capabilities & set(CAPABILITY_PROTOCOLS):
            protocol = CAPABILITY_PROTOCOLS[capability]
            assert isinstance(backend, protocol), f"{capability} is declared but {protocol.__name__} is not met"

    def test_use_before_connect_says_to_connect(self, backend: Backend) -> None:
        with pytest.raises(NotConnectedError, match=r"connect\(\)"):
            backend.act(EndEffectorWrench(force=np.zeros(3)))
        if "rgbd_camera" in backend.capabilities:
            with pytest.raises(NotConnectedError, match=r"connect\(\)"):
                backend.capture_rgbd()

    def test_context_manager_connects_and_closes(self, backend: Backend) -> None:
        with _skip_if_not_built(), backend as b:
            assert b is backend and backend.is_connected
        assert not backend.is_connected

    def test_close_twice_and_reconnect(self, connected: Backend) -> None:
        connected.close()
        connected.close()
        assert not connected.is_connected
        connected.connect()
        connected.connect()
        assert connected.is_connected

    def test_rejects_what_is_not_a_command(self, connected: Backend) -> None:
        with pytest.raises(BadInputError):
            connected.act("not a command")


class RGBDCameraContract(_Fixtures):
    """`rgbd_camera`: well-formed registered frames with their intrinsics."""

    def test_rgbd_frame_is_well_formed(self, connected: Backend) -> None:
        _needs(connected, "rgbd_camera")
        with _skip_if_not_built():
            frame = connected.capture_rgbd()
        assert isinstance(frame, RGBDFrame)
        h, w = frame.depth.shape
        assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
        assert (frame.intrinsics.width, frame.intrinsics.height) == (w, h)
        valid = frame.valid_depth
        assert valid.mean() > 0.5, "most pixels of a tabletop view should have a depth return"
        assert np.all(frame.depth[valid] < 20.0)


class ForceArmContract(_Fixtures):
    """`force_control`: wrenches clipped to `force_limit_n`, a control period, an end-effector state."""

    def test_force_command_is_clipped_to_the_limit(self, connected: Backend) -> None:
        _needs(connected, "force_control")
        limit = connected.limits.get("force_limit_n")
        assert limit is not None, "a force_control backend must publish force_limit_n"
        assert connected.limits.get("control_period_s", 0) > 0, "and its control period, control_period_s"
        with _skip_if_not_built():
            sent = connected.act(EndEffectorWrench(force=np.array([1e3, -1e3, 5.0])))
        assert np.allclose(sent.force, [limit, -limit, 5.0])
        with _skip_if_not_built():
            state = connected.end_effector_state()
        assert isinstance(state, EndEffectorState) and np.all(np.isfinite(state.pose.position))


class GrasperContract(_Fixtures):
    """`parallel_gripper`: declared settings within the gripper's limit, selectable, and clipped grasps."""

    def test_gripper_settings_are_declared_and_selectable(self, connected: Backend) -> None:
        _needs(connected, "parallel_gripper")
        max_open = connected.limits.get("gripper_max_opening_m")
        assert max_open is not None, "a parallel_gripper backend must publish gripper_max_opening_m"
        settings = connected.gripper_settings
        assert settings, "a parallel_gripper backend declares at least one gripper setting"
        for name, (widest, closed) in settings.items():
            assert isinstance(name, str) and 0.0 <= closed < widest <= max_open + 1e-9
            with _skip_if_not_built():
                connected.select_gripper(name)
        with pytest.raises(BadInputError, match="gripper setting"):
            connected.select_gripper("no-such-setting")

    def test_grasp_opening_is_clipped_to_the_gripper(self, connected: Backend) -> None:
        _needs(connected, "parallel_gripper")
        max_open = connected.limits.get("gripper_max_opening_m")
        command = GraspCommand(pose=Pose(np.array([0.6, 0.0, 0.8])), approach=np.array([0, 0, -2.0]), opening_m=1.0)
        with _skip_if_not_built():
            sent = connected.act(command)
        assert sent.opening_m == pytest.approx(max_open)
        assert np.allclose(sent.approach, [0, 0, -1.0])
        with _skip_if_not_built():
            outcome = connected.grasp(command)
        assert isinstance(outcome.held, bool) and outcome.sent.opening_m <= max_open


class SpikingComputeContract(_Fixtures):
    """`spiking_compute`: a neuron driven above threshold spikes, one without input stays silent."""

    def test_a_driven_neuron_spikes(self, connected: Backend) -> None:
        _needs(connected, "spiking_compute")
        import scipy.sparse as sparse  # noqa: PLC0415

        from dlrobo.spiking import SpikingNetwork  # noqa: PLC0415

        weights = sparse.csc_matrix(np.array([[4, 0, 0], [0, 0, 0]]))  # axon 0 -> neuron 0; neuron 1 unfed
        net = SpikingNetwork(n_axons=1, threshold=np.array([3, 3]), leak=np.array([0, 0]), weights=weights)
        with _skip_if_not_built():
            run = connected.run_spiking(net, np.array([1.0]), 50)
        assert run.spike_counts.shape == (2,)
        assert run.spike_counts[0] > 10 and run.spike_counts[1] == 0


class TabletopExperimenterContract(_Fixtures):
    """A simulated tabletop's experimenter: a catalogue, placements the camera sees, judged grasps."""

    def test_experimenter_places_what_the_camera_then_sees(self, connected: Backend) -> None:
        _needs(connected, "rgbd_camera")
        lab = connected.experimenter()
        if not isinstance(lab, TabletopExperimenter):
            pytest.skip("no simulator-side tabletop experimenter (a real robot's is the person at the keyboard)")
        objects = lab.catalogue()
        assert objects and all({"object_id", "category", "name"} <= set(o) for o in objects)
        lab.clear()
        bare = connected.capture_rgbd()
        lab.place(objects[0]["object_id"], 0.0, 0.0, 0.0, seed=1)
        placed = connected.capture_rgbd()
        changed = np.abs(np.nan_to_num(placed.depth) - np.nan_to_num(bare.depth)) > 0.01
        assert changed.mean() > 0.001, "a placed object changes the depth of some pixels"
        assert lab.judge(GraspOutcome(GraspCommand(Pose(), np.array([0, 0, -1.0]), 0.05), True, "held")) == "held"


class BackendContract(LifeCycleContract, RGBDCameraContract, ForceArmContract, GrasperContract,
                      SpikingComputeContract, TabletopExperimenterContract):  # fmt: skip
    """The behaviour every dlrobo backend promises. Subclass as `TestXxx` and set `backend_class`."""

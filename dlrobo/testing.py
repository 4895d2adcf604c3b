"""Test helpers for plugin authors: a fake backend and a backend contract suite.

Run the contract against your own backend by subclassing it in a test module:

    from dlrobo.testing import BackendContract

    class TestMyRobotContract(BackendContract):
        backend_class = MyRobotBackend          # or override make_backend()

Every check that needs a capability is skipped for backends without it; a capability that raises
NotBuiltError is reported as a skip that names what is not built.
"""

from __future__ import annotations

from contextlib import contextmanager
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import pytest

from dlrobo.backend import Backend
from dlrobo.errors import BadInputError, NotBuiltError, NotConnectedError
from dlrobo.types import CameraIntrinsics, EndEffectorWrench, GraspCommand, Pose, RGBDFrame

FAKE_TABLE_DEPTH_M = 1.0
FAKE_BOX_DEPTH_M = 0.9


class FakeBackend(Backend):
    """A backend with every manipulation capability and no simulator behind it.

    Its camera sees a grey plane at 1.0 m with an orange box face at 0.9 m in the middle third of the
    image; the depth of the top-left 8x8 corner is missing (NaN). Commands it is sent are kept in `sent`.
    """

    summary = "In-memory fake robot for tests (synthetic RGB-D frame, records commands)"
    kind = "fake"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper", "force_control"})
    limits = MappingProxyType({"gripper_max_opening_m": 0.08, "force_limit_n": 30.0, "torque_limit_nm": 3.0})

    def __init__(self, width: int = 160, height: int = 120, **options: Any) -> None:
        super().__init__(**options)
        self.width, self.height = width, height
        self.sent: list[Any] = []

    def _send(self, command: Any) -> None:
        self.sent.append(command)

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


class BackendContract:
    """The behaviour every dlrobo backend promises. Subclass as `TestXxx` and set `backend_class`."""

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

    def test_declares_itself_before_connecting(self, backend: Backend) -> None:
        assert not backend.is_connected
        assert isinstance(backend.kind, str) and backend.kind
        assert isinstance(backend.capabilities, frozenset) and backend.capabilities
        assert all(isinstance(c, str) and c for c in backend.capabilities)
        assert all(isinstance(v, float | int) for v in backend.limits.values())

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

    def test_rgbd_frame_is_well_formed(self, connected: Backend) -> None:
        if "rgbd_camera" not in connected.capabilities:
            pytest.skip("no rgbd_camera capability")
        with _skip_if_not_built():
            frame = connected.capture_rgbd()
        assert isinstance(frame, RGBDFrame)
        h, w = frame.depth.shape
        assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
        assert (frame.intrinsics.width, frame.intrinsics.height) == (w, h)
        valid = frame.valid_depth
        assert valid.mean() > 0.5, "most pixels of a tabletop view should have a depth return"
        assert np.all(frame.depth[valid] < 20.0)

    def test_force_command_is_clipped_to_the_limit(self, connected: Backend) -> None:
        if "force_control" not in connected.capabilities:
            pytest.skip("no force_control capability")
        limit = connected.limits.get("force_limit_n")
        assert limit is not None, "a force_control backend must publish force_limit_n"
        with _skip_if_not_built():
            sent = connected.act(EndEffectorWrench(force=np.array([1e3, -1e3, 5.0])))
        assert np.allclose(sent.force, [limit, -limit, 5.0])

    def test_grasp_opening_is_clipped_to_the_gripper(self, connected: Backend) -> None:
        if "parallel_gripper" not in connected.capabilities:
            pytest.skip("no parallel_gripper capability")
        max_open = connected.limits.get("gripper_max_opening_m")
        assert max_open is not None, "a parallel_gripper backend must publish gripper_max_opening_m"
        command = GraspCommand(pose=Pose(np.array([0.6, 0.0, 0.8])), approach=np.array([0, 0, -2.0]), opening_m=1.0)
        with _skip_if_not_built():
            sent = connected.act(command)
        assert sent.opening_m == pytest.approx(max_open)
        assert np.allclose(sent.approach, [0, 0, -1.0])
        with _skip_if_not_built():
            outcome = connected.grasp(command)
        assert isinstance(outcome.held, bool) and outcome.sent.opening_m <= max_open

"""An out-of-tree dlrobo backend: `--robot boxbot`, a box world that needs no simulator.

It shows what a third-party robot has to provide for `dlrobo grasp run` to work unmodified: the
`rgbd_camera` and `parallel_gripper` capabilities (dlrobo.capabilities.RGBDCamera and Grasper) and, being
a simulation, an experimenter (dlrobo.capabilities.TabletopExperimenter) that places objects and judges
grasps. The world is a grey table seen from 1 m straight above by a 640 x 480 camera; the objects are
coloured boxes, rendered by casting each pixel's ray onto the box tops and the table (the boxes' sides
are left out). A grasp holds when the jaws close across a box: its centre over the box, the opening axis
within 20 deg of a box axis, the box's width along it between the closed and the open jaws, and the
fingertips below the box's top but above the table. It passes dlrobo.testing's contract suites.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.backend import Backend
from dlrobo.capabilities import Grasper, RGBDCamera
from dlrobo.errors import BadInputError
from dlrobo.types import CameraIntrinsics, GraspCommand, GraspOutcome, Pose, RGBDFrame

CAMERA_HEIGHT_M = 1.0
WORKSPACE = np.array([0.5, 0.0])  # the table's centre in the robot's base frame; the table top at z = 0
REACH_M = 0.9
#: name, category, size (length, width, height) in metres, colour
BOXES = (
    ("block", "toys", (0.06, 0.04, 0.05), (200, 40, 40)),
    ("brick", "others", (0.12, 0.05, 0.06), (40, 90, 200)),
    ("bar", "others", (0.16, 0.025, 0.03), (230, 180, 30)),
)
# the camera looks straight down: its x axis (forward) is -z, y (left in the image) +y, z (up in the image) +x
CAMERA_ROTATION = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


class BoxBot(Backend, RGBDCamera, Grasper):
    summary = "Example third-party robot: ray-cast boxes on a table, geometric parallel gripper"
    kind = "manipulator"
    model = "geometric"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper"})
    limits = MappingProxyType({"gripper_max_opening_m": 0.1})
    gripper_settings = MappingProxyType({"wide": (0.1, 0.03), "narrow": (0.05, 0.0)})

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.placed: tuple[int, float, float, float] | None = None
        self.noise = np.random.default_rng(0)
        self.setting = next(iter(self.gripper_settings))
        self.intrinsics = CameraIntrinsics.from_fov(640, 480, np.deg2rad(57.0))
        self.camera_pose = Pose.from_matrix([*WORKSPACE, CAMERA_HEIGHT_M], CAMERA_ROTATION)

    def experimenter(self) -> BoxExperimenter:
        return BoxExperimenter(self)

    # -- the camera -------------------------------------------------------------------------------
    def _capture_rgbd(self) -> RGBDFrame:
        k = self.intrinsics
        v, u = np.mgrid[0 : k.height, 0 : k.width]
        rgb = np.empty((k.height, k.width, 3), np.uint8)
        rgb[:] = (150, 150, 145)
        depth = np.full((k.height, k.width), CAMERA_HEIGHT_M, np.float32)
        if self.placed is not None:
            _, _, _, (_, _, height), colour = self._box()
            frame = RGBDFrame(rgb=rgb, depth=depth, intrinsics=k, camera_pose=self.camera_pose)
            top = frame.to_world(u.ravel(), v.ravel(), np.full(u.size, CAMERA_HEIGHT_M - height))
            on = self._inside(top[:, :2]).reshape(u.shape)
            rgb[on] = colour
            depth[on] = CAMERA_HEIGHT_M - height
        rgb = np.clip(rgb + self.noise.normal(0, 2.0, rgb.shape), 0, 255).astype(np.uint8)
        depth = depth + self.noise.normal(0, 0.001, depth.shape).astype(np.float32)
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=k, camera_pose=self.camera_pose)

    def _box(self):
        object_id, x, y, yaw = self.placed
        name, category, size, colour = BOXES[object_id]
        return np.array([*(WORKSPACE + (x, y))]), yaw, name, size, colour

    def _inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        centre, yaw, _, (length, width, _), _ = self._box()
        local = (xy - centre) @ np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        return (np.abs(local[:, 0]) <= length / 2 + margin) & (np.abs(local[:, 1]) <= width / 2 + margin)

    # -- the gripper ------------------------------------------------------------------------------
    def _select_gripper(self, setting: str) -> None:
        self.setting = setting

    def holds(self, command: GraspCommand, setting: str) -> bool:
        """The geometric grasp rule of the module docstring."""
        if self.placed is None:
            return False
        widest, closed = self.gripper_settings[setting]
        centre, yaw, _, (length, width, height), _ = self._box()
        x, y, z = command.pose.position
        if not self._inside(np.array([[x, y]]))[0] or not 0.0 < z < height:
            return False
        turn = (command.pose.yaw - yaw) % np.pi  # the opening axis against the box's length, modulo a half turn
        across = min(turn, np.pi - turn)
        span = length if across < np.deg2rad(20) else width if abs(across - np.pi / 2) < np.deg2rad(20) else None
        return span is not None and closed < span < min(command.opening_m, widest)

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        sent = GraspCommand(
            command.pose, command.approach, min(command.opening_m, self.gripper_settings[self.setting][0])
        )
        if np.linalg.norm(command.pose.position[:2]) > REACH_M:
            return GraspOutcome(sent, False, "unreachable")
        held = self.holds(sent, self.setting)
        return GraspOutcome(sent, held, "held" if held else "dropped")

    def _send(self, command: Any) -> None:
        if not isinstance(command, GraspCommand):
            super()._send(command)
        self._grasp(command)


class BoxExperimenter:
    """BoxBot's experimenter: places the boxes and judges grasps by the same geometric rule."""

    def __init__(self, robot: BoxBot) -> None:
        self.robot = robot

    def catalogue(self) -> list[dict[str, Any]]:
        return [{"object_id": k, "category": c, "name": n} for k, (n, c, _, _) in enumerate(BOXES)]

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None:
        if not 0 <= int(object_id) < len(BOXES):
            raise BadInputError(f"boxbot has boxes 0..{len(BOXES) - 1}, not {object_id}")
        self.robot.placed = (int(object_id), float(x), float(y), float(yaw))
        self.robot.noise = np.random.default_rng([int(seed), 3])

    def clear(self) -> None:
        self.robot.placed = None
        self.robot.noise = np.random.default_rng(0)

    def viable(self, commands: Iterable[GraspCommand], setting: str) -> bool:
        return any(self.robot.holds(c, setting) for c in commands)

    def setting_for(self, object_id: int, tries: Mapping[str, Iterable[GraspCommand]]) -> str:
        holds = {s: sum(self.robot.holds(c, s) for c in commands) for s, commands in tries.items()}
        return max(holds, key=holds.get)

    def judge(self, outcome: GraspOutcome) -> str:
        return outcome.cause or ("held" if outcome.held else "dropped")

"""A tabletop manipulator in SAPIEN with a Kinect-like head camera: the shared base of PR2 and Baxter."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from dlrobo.backend import Backend
from dlrobo.types import RGBDFrame

TABLE_HEIGHT_M = 0.75
TABLE_HALF_SIZE = (0.45, 0.6, 0.02)


class SapienTabletopBackend(Backend):
    """A robot at a white table; its head camera looks down at the table top.

    Subclasses place the camera (`camera_eye`, `camera_target`, metres in the robot's base frame,
    x forward, z up) and declare their capabilities and limits.
    """

    kind = "manipulator"
    camera_eye: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 1.4)
    camera_target: ClassVar[tuple[float, float, float]] = (0.65, 0.0, TABLE_HEIGHT_M)

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.scene: Any = None
        self.camera: Any = None

    def _tabletop(self) -> None:
        """The table scene and head camera, built on the first capture (rendering costs seconds)."""
        from dlrobo_sapien.scene import KinectCamera, add_box, look_at, new_scene  # noqa: PLC0415 - heavy

        self.scene = new_scene()
        self.scene.add_ground(0.0)
        hx, hy, hz = TABLE_HALF_SIZE
        add_box(self.scene, TABLE_HALF_SIZE, (0.65, 0.0, TABLE_HEIGHT_M - hz), (0.92, 0.92, 0.9), name="table")
        add_box(
            self.scene,
            (0.03, 0.08, 0.04),
            (0.65, 0.0, TABLE_HEIGHT_M + 0.04),
            (0.8, 0.25, 0.1),
            name="object",
        )
        pose = look_at(np.array(self.camera_eye), np.array(self.camera_target))
        self.camera = KinectCamera(self.scene, pose, name=f"{self.name or 'robot'}_kinect")

    def _close(self) -> None:
        self.camera = None
        self.scene = None

    def _capture_rgbd(self) -> RGBDFrame:
        if self.camera is None:
            self._tabletop()
        return self.camera.capture()

"""SAPIEN scenes rendered on the CPU (Mesa lavapipe) and a Kinect-like RGB-D camera.

Every new scene pays 4-6 s for its first render (pipelines are compiled per scene), so a process keeps
one scene and swaps actors in and out rather than building scenes in a loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import sapien
from transforms3d.quaternions import mat2quat

from dlrobo.errors import DlroboError
from dlrobo.types import CameraIntrinsics, Pose, RGBDFrame

KINECT_WIDTH, KINECT_HEIGHT = 640, 480
KINECT_FOV_X_RAD = np.deg2rad(57.0)
KINECT_NEAR_M, KINECT_FAR_M = 0.4, 8.0


def new_scene(timestep: float = 1 / 500) -> sapien.Scene:
    """A scene with physics at `timestep` and soft ambient plus one directional light."""
    try:
        scene = sapien.Scene()
    except RuntimeError as exc:  # no Vulkan device: Mesa 25's lavapipe is missing
        raise DlroboError(
            f"SAPIEN found no rendering device ({exc}). Install Mesa 25's lavapipe driver: "
            "`bash scripts/install-system.sh` (run by `make test` and `make demo`)."
        ) from exc
    scene.set_timestep(timestep)
    scene.set_ambient_light([0.45, 0.45, 0.45])
    scene.add_directional_light([0.3, 0.6, -1.0], [0.7, 0.7, 0.65])
    return scene


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> Pose:
    """Pose of a SAPIEN camera (x forward, y left, z up) at `eye` looking at `target`."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    forward = target - eye
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    if np.linalg.norm(left) < 1e-6:  # looking straight along `up`
        left = np.cross(np.array([1.0, 0.0, 0.0]), forward)
    left /= np.linalg.norm(left)
    rot = np.stack([forward, left, np.cross(forward, left)], axis=1)
    return Pose(eye, mat2quat(rot))


def to_sapien(pose: Pose) -> sapien.Pose:
    return sapien.Pose(pose.position.astype(np.float32), pose.quaternion.astype(np.float32))


def add_box(
    scene: sapien.Scene,
    half_size: tuple[float, float, float],
    position: tuple[float, float, float],
    color: tuple[float, float, float],
    *,
    name: str,
    static: bool = True,
    density: float = 500.0,
) -> sapien.Entity:
    builder = scene.create_actor_builder()
    material = sapien.render.RenderMaterial(base_color=[*color, 1.0], roughness=0.7)
    builder.add_box_visual(half_size=list(half_size), material=material)
    builder.add_box_collision(half_size=list(half_size), density=density)
    actor = builder.build_static(name=name) if static else builder.build(name=name)
    actor.set_pose(sapien.Pose(list(position)))
    return actor


@dataclass
class KinectCamera:
    """A Kinect-like RGB-D camera: 640x480, 57 deg horizontal field of view, depth in metres.

    Depth is the z distance along the optical axis (as a Kinect reports it); pixels with no surface
    within range read NaN.
    """

    scene: sapien.Scene
    pose: Pose
    name: str = "kinect"
    width: int = KINECT_WIDTH
    height: int = KINECT_HEIGHT
    fov_x_rad: float = KINECT_FOV_X_RAD

    def __post_init__(self) -> None:
        self.intrinsics = CameraIntrinsics.from_fov(self.width, self.height, self.fov_x_rad)
        fov_y = 2.0 * np.arctan((self.height / 2.0) / self.intrinsics.fy)
        self._camera = self.scene.add_camera(self.name, self.width, self.height, fov_y, KINECT_NEAR_M, KINECT_FAR_M)
        self._camera.set_entity_pose(to_sapien(self.pose))

    def move(self, pose: Pose) -> None:
        """Put the camera at `pose` (world frame)."""
        self.pose = pose
        self._camera.set_entity_pose(to_sapien(pose))

    def capture(self) -> RGBDFrame:
        self.scene.update_render()
        self._camera.take_picture()
        rgba = self._camera.get_picture("Color")
        position = self._camera.get_picture("Position")  # OpenGL camera frame: -z is forward
        rgb = np.clip(rgba[..., :3] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        depth = (-position[..., 2]).astype(np.float32)
        depth[(depth <= 0) | (position[..., 3] >= 1.0)] = np.nan
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=self.intrinsics, camera_pose=self.pose, timestamp=time.time())

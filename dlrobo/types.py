"""Plain data crossing the task ⇄ backend boundary: numpy arrays and small dataclasses only.

No SAPIEN or pymavlink object ever appears here. Units are SI (metres, newtons, seconds); depth is in
metres with NaN where the sensor returned nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from dlrobo.errors import BadInputError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (principal point from the image's top-left corner)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_rad: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view `fov_x_rad`."""
        f = (width / 2.0) / np.tan(fov_x_rad / 2.0)
        return cls(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=width, height=height)


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position (m) and unit quaternion (w, x, y, z)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float).reshape(-1)
        q = np.asarray(self.quaternion, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise BadInputError("a Pose needs a finite 3-vector position and a finite 4-vector quaternion")
        norm = np.linalg.norm(q)
        if norm < 1e-9:
            raise BadInputError("a Pose quaternion must not be zero")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "quaternion", q / norm)

    @classmethod
    def from_yaw(cls, position, yaw_rad: float) -> Pose:
        """A pose at `position` turned by `yaw_rad` about the z axis."""
        return cls(np.asarray(position, dtype=float), np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]))

    @classmethod
    def from_matrix(cls, position, rotation) -> Pose:
        """A pose at `position` with the 3x3 rotation matrix `rotation`."""
        from scipy.spatial.transform import Rotation  # noqa: PLC0415

        x, y, z, w = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
        return cls(np.asarray(position, dtype=float), np.array([w, x, y, z]))

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation matrix of the quaternion."""
        w, x, y, z = self.quaternion
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )

    @property
    def yaw(self) -> float:
        """The heading of the pose's x axis about z (radians)."""
        r = self.rotation()
        return float(np.arctan2(r[1, 0], r[0, 0]))


@dataclass(frozen=True)
class RGBDFrame:
    """One registered colour + depth frame, as a Kinect-like sensor delivers it.

    rgb: (H, W, 3) uint8; depth: (H, W) float32 metres, NaN where the sensor returned nothing.
    camera_pose: the camera in the world (the robot's base frame); its own axes are x forward along the
    optical axis, y left and z up (the ROS / SAPIEN body convention).
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    camera_pose: Pose | None = None
    timestamp: float = 0.0

    def __post_init__(self) -> None:
        rgb, depth = np.asarray(self.rgb), np.asarray(self.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise BadInputError(f"colour image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if depth.shape != rgb.shape[:2]:
            raise BadInputError(f"depth {depth.shape} does not match the colour image {rgb.shape[:2]}")
        if rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise BadInputError("empty frame: the colour image has no pixels")
        depth = depth.astype(np.float32, copy=False)
        if np.any(depth[np.isfinite(depth)] < 0):
            raise BadInputError("depth must be non-negative metres (NaN marks a missing return)")
        if (self.intrinsics.width, self.intrinsics.height) != (rgb.shape[1], rgb.shape[0]):
            raise BadInputError("camera intrinsics do not match the image size")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)

    @property
    def valid_depth(self) -> np.ndarray:
        """Boolean mask of pixels with a depth return."""
        return np.isfinite(self.depth) & (self.depth > 0)

    def to_world(self, u, v, z) -> np.ndarray:
        """(N, 3) world points of pixels (u, v) (column, row; a pixel spans [u, u + 1)) at depth z (metres
        along the optical axis). Needs `camera_pose`."""
        if self.camera_pose is None:
            raise BadInputError("this frame has no camera pose, so its pixels cannot be placed in the world")
        k = self.intrinsics
        z = np.asarray(z, dtype=float)
        right = (np.asarray(u, dtype=float) + 0.5 - k.cx) * z / k.fx
        down = (np.asarray(v, dtype=float) + 0.5 - k.cy) * z / k.fy
        local = np.stack([z, -right, -down], axis=-1)
        return local @ self.camera_pose.rotation().T + self.camera_pose.position


class Limits(Protocol):
    """What a backend publishes about its safety limits; read by `Command.clipped`."""

    def get(self, key: str, default: float | None = None) -> float | None: ...


@dataclass(frozen=True)
class GraspCommand:
    """A parallel-jaw grasp: gripper pose where the approach ends (its x axis along the opening axis, the
    line the jaws close along), the approach direction (the way the gripper moves), jaw opening (m)."""

    pose: Pose
    approach: np.ndarray
    opening_m: float

    def clipped(self, limits: Limits) -> GraspCommand:
        max_open = limits.get("gripper_max_opening_m")
        opening = float(np.clip(self.opening_m, 0.0, max_open if max_open is not None else np.inf))
        approach = np.asarray(self.approach, dtype=float)
        norm = np.linalg.norm(approach)
        if not np.isfinite(norm) or norm < 1e-9:
            raise BadInputError("grasp approach vector must be finite and non-zero")
        return replace(self, approach=approach / norm, opening_m=opening)


@dataclass(frozen=True)
class GraspOutcome:
    """What a robot reports after executing a GraspCommand (approach, close, lift 30 cm, hold 1 s): the
    command as sent, whether the gripper still holds the object at the end, and why not: "unreachable"
    (no arm configuration within the joint limits), "collision" (the arm touched the table before the
    close), "dropped" (closed, but the object was not held after the lift); "held" on success."""

    sent: GraspCommand
    held: bool
    cause: str = ""


@dataclass(frozen=True)
class CutProgress:
    """How far the item at a cutting station is cut: what an experimenter sees when judging a cut, not a
    sensor a controller reads. Severed: cut to within 1 mm of the board (the rest parts as the knife lands)."""

    cut_m: float
    height_m: float

    @property
    def severed(self) -> bool:
        return self.cut_m >= self.height_m - 1e-3


@dataclass(frozen=True)
class EndEffectorWrench:
    """A Cartesian force (N) and torque (N·m) at the end effector, in the robot's base frame."""

    force: np.ndarray
    torque: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def clipped(self, limits: Limits) -> EndEffectorWrench:
        force = np.nan_to_num(np.asarray(self.force, dtype=float), nan=0.0)
        torque = np.nan_to_num(np.asarray(self.torque, dtype=float), nan=0.0)
        f_max = limits.get("force_limit_n")
        t_max = limits.get("torque_limit_nm")
        if f_max is not None:
            force = np.clip(force, -f_max, f_max)
        if t_max is not None:
            torque = np.clip(torque, -t_max, t_max)
        return EndEffectorWrench(force=force, torque=torque)


@dataclass(frozen=True)
class EndEffectorState:
    """What the robot senses at its end effector: pose, linear velocity (m/s), measured force (N)."""

    pose: Pose
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    timestamp: float = 0.0


@dataclass(frozen=True)
class PositionTarget:
    """A local NED position target (m) and yaw (rad) for a vehicle."""

    north: float
    east: float
    down: float
    yaw: float = 0.0

    def clipped(self, limits: Limits) -> PositionTarget:
        values = np.nan_to_num(np.array([self.north, self.east, self.down], dtype=float))
        reach = limits.get("max_target_distance_m")
        if reach is not None:
            dist = float(np.linalg.norm(values))
            if dist > reach:
                values = values * (reach / dist)
        ceiling = limits.get("max_altitude_m")
        if ceiling is not None:  # NED: down = -altitude, and the ground is down = 0
            values[2] = float(np.clip(values[2], -ceiling, 0.0))
        return PositionTarget(float(values[0]), float(values[1]), float(values[2]), float(self.yaw))


@dataclass(frozen=True)
class VehicleState:
    """What a vehicle reports: local NED position (m) and velocity (m/s), whether it is armed and flying."""

    position_ned: np.ndarray
    velocity_ned: np.ndarray
    armed: bool = False
    timestamp: float = 0.0

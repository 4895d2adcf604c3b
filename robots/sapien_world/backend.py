"""A tabletop manipulator in SAPIEN with a Kinect-like head camera: the shared base of PR2 and Baxter.

The robot stands at a white table. Its head camera looks at the workspace centre (`camera_target`, on
the table top); `reset(object_id=..., x=..., y=..., yaw=...)` puts one object of the procedural library
there (offsets in metres from the workspace centre, as the thesis's experiments placed objects inside a
25 cm square), `reset(object_id=None)` clears the table (for the background image). `grasp(command)`
executes a parallel-jaw grasp in SAPIEN physics: the gripper, oriented to the command's approach vector
and opening axis, moves along the approach to the commanded point (within the arm's positioning error),
closes, lifts 30 cm and holds 1 s; the robot reports whether it still holds the object. The arm reaches
from above: an approach more than MAX_TILT_DEG from straight down is refused. Nothing of the
simulator's state crosses the boundary: the task sees frames and outcomes only.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from dlrobo.backend import Backend
from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, GraspOutcome, Pose, RGBDFrame

TABLE_HEIGHT_M = 0.75
MAX_TILT_DEG = 75.0  # the steepest approach the arm takes, from straight down
NOVEL_LIBRARY_SEED = 1  # objects of another library draw than the datasets' (seed 0): new to a detector


class SapienTabletopBackend(Backend):
    """A robot at a white table; its head camera looks down at the table top.

    Subclasses place the camera (`camera_eye`, `camera_target`, metres in the robot's base frame,
    x forward, z up), declare their capabilities and limits, and their gripper settings: name ->
    (largest opening, closed width) in metres.
    """

    kind = "manipulator"
    camera_eye: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 1.4)
    camera_target: ClassVar[tuple[float, float, float]] = (0.65, 0.0, TABLE_HEIGHT_M)
    gripper_settings: ClassVar[dict[str, tuple[float, float]]] = {"default": (0.08, 0.0)}
    positioning_error_m: ClassVar[float] = 0.005

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.world: Any = None
        self.objects: Any = None
        self._scene: dict[str, Any] = {}

    @property
    def origin(self) -> np.ndarray:
        """The workspace centre (the simulator's table frame origin) in the robot's base frame."""
        return np.array(self.camera_target, dtype=float)

    def object_catalogue(self) -> list[dict[str, Any]]:
        """The objects `reset(object_id=...)` can place: id, category and name of each (what the
        experimenter knows about the objects on the shelf; their shapes stay in the simulator)."""
        from dlrobo_sapien.objects import library  # noqa: PLC0415

        return [{"object_id": o.object_id, "category": o.category, "name": o.name} for o in library(NOVEL_LIBRARY_SEED)]

    def _tabletop(self) -> None:
        """The table, its objects and the head camera, built on first use (rendering costs seconds)."""
        from dlrobo_sapien.grasping import GraspWorld  # noqa: PLC0415 - heavy
        from dlrobo_sapien.objects import library  # noqa: PLC0415

        eye = np.array(self.camera_eye, dtype=float) - self.origin
        self.world = GraspWorld(camera_eye=eye, camera_target=np.zeros(3))
        self.objects = library(NOVEL_LIBRARY_SEED)
        if not self._scene:
            self._set_table(object_id=0)

    def _set_table(
        self, object_id: int | None = 0, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, seed: int = 0,
        gripper: str | None = None,
    ) -> None:  # fmt: skip
        from dlrobo_sapien.grasping import Placement  # noqa: PLC0415

        if object_id is not None and not 0 <= int(object_id) < len(self.objects):
            raise BadInputError(f"object_id must be in 0..{len(self.objects) - 1}, got {object_id}")
        setting = gripper or next(iter(self.gripper_settings))
        if setting not in self.gripper_settings:
            raise BadInputError(f"unknown gripper setting {setting!r}; choose from {', '.join(self.gripper_settings)}")
        self._scene = {
            "spec": None if object_id is None else self.objects[int(object_id)],
            "placement": Placement(float(x), float(y), float(yaw)),
            "rng": np.random.default_rng([int(seed), 7]),
            "gripper": setting,
        }

    def _reset(self, **scene: Any) -> None:
        """A tabletop scene: `object_id` (None: the bare table), `x`, `y` (m from the workspace centre),
        `yaw` (rad), `seed` (sensor noise and arm positioning) and `gripper` (a gripper setting)."""
        known = {"object_id", "x", "y", "yaw", "seed", "gripper"}
        if set(scene) - known:
            raise BadInputError(
                f"{self.name or 'robot'} reset: unknown scene key(s) {', '.join(sorted(set(scene) - known))}"
            )
        if self.world is None:
            self._tabletop()
        self._set_table(**scene)

    def _close(self) -> None:
        self.world = None
        self.objects = None
        self._scene = {}

    def _capture_rgbd(self) -> RGBDFrame:
        if self.world is None:
            self._tabletop()
        s = self._scene
        frame, noisy = self.world.render(s["spec"], s["placement"], s["rng"])
        pose = Pose(frame.camera_pose.position + self.origin, frame.camera_pose.quaternion)
        return RGBDFrame(frame.rgb, noisy, frame.intrinsics, camera_pose=pose, timestamp=frame.timestamp)

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        from dlrobo_sapien.grasping import Grasp  # noqa: PLC0415

        if self.world is None:
            self._tabletop()
        s = self._scene
        widest, closed = self.gripper_settings[s["gripper"]]
        opening = min(command.opening_m, widest)
        sent = GraspCommand(command.pose, command.approach, opening)
        approach = np.asarray(command.approach, float) / np.linalg.norm(command.approach)
        if -approach[2] < np.cos(np.deg2rad(MAX_TILT_DEG)):
            raise BadInputError(f"this arm reaches from above: approach within {MAX_TILT_DEG:.0f} deg of (0, 0, -1)")
        if s["spec"] is None:
            return GraspOutcome(sent, False)
        r = self.positioning_error_m * np.sqrt(s["rng"].uniform())  # uniform in a disc of that radius
        phi = s["rng"].uniform(0, 2 * np.pi)
        x, y, z = command.pose.position - self.origin
        axis = tuple(command.pose.rotation()[:, 0])  # the pose's x axis is the opening axis
        grasp = Grasp(x + r * np.cos(phi), y + r * np.sin(phi), z, command.pose.yaw, opening, tuple(approach), axis)
        return GraspOutcome(sent, bool(self.world.trial(s["spec"], s["placement"], grasp, closed_m=closed)))

    def _send(self, command: Any) -> None:
        if isinstance(command, GraspCommand):  # act() executes it too; grasp() also says how it went
            self._grasp(command)
            return
        super()._send(command)

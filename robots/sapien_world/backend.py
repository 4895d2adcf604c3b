"""An articulated robot at a white table in SAPIEN with a head RGB-D camera: the shared base of PR2 and Baxter.

A subclass says which published description it is (`arm_spec`), where its table, workspace and head
camera are, and its gripper settings. `reset(object_id=..., x=..., y=..., yaw=...)` is the experimenter
placing one object of the procedural library (offsets in metres from the workspace centre, inside the
thesis's 25 cm square); `reset(object_id=None)` clears the table (for the background image).
`capture_rgbd()` is a head-camera frame with the arm stowed; `grasp(command)` is sec. 2.8's execution by
the robot's own arm (dlrobo_sapien.tabletop), its outcome naming the cause. The task sees frames and
outcomes only.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from dlrobo.backend import Backend
from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, GraspOutcome, RGBDFrame

NOVEL_LIBRARY_SEED = 1  # objects of another library draw than the datasets' (seed 0): new to a detector


class SapienTabletopBackend(Backend):
    """A robot from its description at a table. Subclasses implement `_robot_table()` (a
    dlrobo_sapien.tabletop.RobotTable) and declare `gripper_settings`: name -> (largest opening, closed
    width) in metres, the first the default."""

    kind = "manipulator"
    gripper_settings: ClassVar[dict[str, tuple[float, float]]] = {"default": (0.08, 0.0)}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.world: Any = None
        self.objects: Any = None
        self._scene: dict[str, Any] = {}
        self.last_run: Any = None  # the GraspRun of the latest grasp (joint trace, snapshots)
        self.keep_snapshots = False

    def object_catalogue(self) -> list[dict[str, Any]]:
        """The objects `reset(object_id=...)` can place: id, category and name of each (what the
        experimenter knows about the objects on the shelf; their shapes stay in the simulator)."""
        from dlrobo_sapien.objects import library  # noqa: PLC0415

        return [{"object_id": o.object_id, "category": o.category, "name": o.name} for o in library(NOVEL_LIBRARY_SEED)]

    def _robot_table(self):  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    def _tabletop(self) -> None:
        from dlrobo_sapien.objects import library  # noqa: PLC0415

        self.world = self._robot_table()
        self.objects = library(NOVEL_LIBRARY_SEED)
        if not self._scene:
            self._set_table(object_id=0)

    def _set_table(self, object_id: int | None = 0, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, seed: int = 0,
                   gripper: str | None = None) -> None:  # fmt: skip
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
        `yaw` (rad), `seed` (sensor noise) and `gripper` (a gripper setting)."""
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
        return self.world.capture(s["spec"], s["placement"], s["rng"])

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        if self.world is None:
            self._tabletop()
        s = self._scene
        widest, closed = self.gripper_settings[s["gripper"]]
        sent = GraspCommand(command.pose, command.approach, min(command.opening_m, widest))
        if s["spec"] is None:
            return GraspOutcome(sent, False, "nothing to grasp")
        approach = np.asarray(command.approach, float) / np.linalg.norm(command.approach)
        run = self.world.execute(
            s["spec"], s["placement"], command.pose.position, command.pose.rotation(), approach, widest, closed,
            snapshots=self.keep_snapshots,
        )
        self.last_run = run
        return GraspOutcome(sent, run.cause == "held", run.cause)

    def _send(self, command: Any) -> None:
        if isinstance(command, GraspCommand):  # act() executes it too; grasp() also says how it went
            self._grasp(command)
            return
        super()._send(command)

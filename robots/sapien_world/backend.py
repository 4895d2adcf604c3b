"""An articulated robot at a white table in SAPIEN with a head RGB-D camera: the shared base of PR2 and Baxter.

A subclass says which published description it is (`arm_spec`), where its table, workspace and head
camera are, and its gripper settings. The robot offers what a real one does: `capture_rgbd()` (a
head-camera frame with the arm stowed), `grasp(command)` (sec. 2.8's execution by its own arm,
dlrobo_sapien.tabletop, the outcome naming the cause) and `select_gripper(name)`. What only the simulator
can do is its experimenter's (`experimenter()`, a TableExperimenter): the objects on the shelf, placing
one inside the thesis's 25 cm square (offsets in metres from the workspace centre) or clearing the table,
trying hand-chosen grasps for viability with a floating gripper (the dataset labeller's), and judging a
trial by physics. `reset(object_id=..., x=..., y=..., yaw=..., seed=...)` places an object too.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

import numpy as np

from dlrobo.backend import Backend
from dlrobo.capabilities import Grasper, RGBDCamera
from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, GraspOutcome, RGBDFrame

NOVEL_LIBRARY_SEED = 1  # objects of another library draw than the datasets' (seed 0): new to a detector
HAND_GRASPS = 48  # hand-chosen grasps the experimenter tries at most per placement and setting


class SapienTabletopBackend(Backend, RGBDCamera, Grasper):
    """A robot from its description at a table. Subclasses implement `_robot_table()` (a
    dlrobo_sapien.tabletop.RobotTable) and declare `gripper_settings`: name -> (largest opening, closed
    width) in metres, the first the default."""

    kind = "manipulator"
    model = "articulated"
    gripper_settings: ClassVar[dict[str, tuple[float, float]]] = {"default": (0.08, 0.0)}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.world: Any = None
        self.objects: Any = None
        self._scene: dict[str, Any] = {}
        self.last_run: Any = None  # the GraspRun of the latest grasp (joint trace, snapshots)
        self.keep_snapshots = False
        self.gripper = next(iter(self.gripper_settings))

    def experimenter(self) -> TableExperimenter:
        return TableExperimenter(self)

    def _robot_table(self):  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    def _connect(self) -> None:
        """The objects on the shelf: the procedural library, or the meshes of the directory option `objects`
        (each read and decomposed now, so that a bad file is an error before anything starts)."""
        from dlrobo_sapien.objects import library, load_mesh_objects  # noqa: PLC0415

        shelf = self.options.get("objects")
        self.objects = load_mesh_objects(shelf) if shelf else library(NOVEL_LIBRARY_SEED)

    def _tabletop(self) -> None:
        self.world = self._robot_table()
        self._select_gripper(self.gripper)
        if not self._scene:
            self._set_table(object_id=0)

    def _set_table(self, object_id: int | None = 0, x: float = 0.0, y: float = 0.0, yaw: float = 0.0,
                   seed: int = 0) -> None:  # fmt: skip
        from dlrobo_sapien.grasping import Placement  # noqa: PLC0415

        if object_id is not None and not 0 <= int(object_id) < len(self.objects):
            raise BadInputError(f"object_id must be in 0..{len(self.objects) - 1}, got {object_id}")
        self._scene = {
            "spec": None if object_id is None else self.objects[int(object_id)],
            "placement": Placement(float(x), float(y), float(yaw)),
            "rng": np.random.default_rng([int(seed), 7]),
        }

    def _select_gripper(self, setting: str) -> None:
        if self.world is None:
            self._tabletop()
        self.gripper = setting

    def _reset(self, **scene: Any) -> None:
        """A tabletop scene: `object_id` (None: the bare table), `x`, `y` (m from the workspace centre),
        `yaw` (rad) and `seed` (sensor noise)."""
        known = {"object_id", "x", "y", "yaw", "seed"}
        if set(scene) - known:
            raise BadInputError(
                f"{self.name or 'robot'} reset: unknown scene key(s) {', '.join(sorted(set(scene) - known))}"
            )
        if self.world is None:
            self._tabletop()
        self._set_table(**scene)

    def _close(self) -> None:
        self.world = None
        self._scene = {}

    def _capture_rgbd(self) -> RGBDFrame:
        if self.world is None:
            self._tabletop()
        s = self._scene
        self._last_frame = self.world.capture(s["spec"], s["placement"], s["rng"])
        return self._last_frame

    def _seen_near(self, point: np.ndarray) -> np.ndarray | None:
        """Where the last head-camera frame saw something standing on the table within SERVO_RADIUS_M of
        `point` (the centroid of its points, robot frame): what the hand camera's view is servoed to."""
        from dlrobo_sapien.tabletop import SERVO_RADIUS_M  # noqa: PLC0415

        frame = getattr(self, "_last_frame", None)
        if frame is None:
            return None
        v, u = np.mgrid[0 : frame.depth.shape[0] : 2, 0 : frame.depth.shape[1] : 2]
        z = frame.depth[v, u]
        ok = np.isfinite(z)
        points = frame.to_world(u[ok], v[ok], z[ok])
        above = (points[:, 2] > self.world.table.top_z + 0.01) & (
            np.linalg.norm(points[:, :2] - point[:2], axis=1) < SERVO_RADIUS_M
        )
        return points[above].mean(axis=0) if above.sum() >= 20 else None

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        if self.world is None:
            self._tabletop()
        s = self._scene
        widest, closed = self.gripper_settings[self.gripper]
        sent = GraspCommand(command.pose, command.approach, min(command.opening_m, widest))
        if s["spec"] is None:
            return GraspOutcome(sent, False, "dropped")
        approach = np.asarray(command.approach, float) / np.linalg.norm(command.approach)
        centroid = self._seen_near(command.pose.position) if self.world.hand is not None else None
        run = self.world.execute(s["spec"], s["placement"], command.pose.position, command.pose.rotation(), approach,
                                 widest, closed, snapshots=self.keep_snapshots, centroid=centroid)  # fmt: skip
        self.last_run = run
        return GraspOutcome(sent, run.cause == "held", run.cause)

    def _send(self, command: Any) -> None:
        if isinstance(command, GraspCommand):  # act() executes it too; grasp() also says how it went
            self._grasp(command)
            return
        super()._send(command)


class TableExperimenter:
    """The simulator's experimenter at a SapienTabletopBackend's table (a dlrobo.capabilities
    TabletopExperimenter): places objects of the procedural library, tries hand-chosen grasps with the
    dataset labeller's floating gripper (dlrobo_sapien.grasping) on the very placement, and judges trials
    by physics."""

    _hands: Any = None  # one floating-gripper world per process

    def __init__(self, backend: SapienTabletopBackend) -> None:
        self.backend = backend

    def catalogue(self) -> list[dict[str, Any]]:
        return [{"object_id": o.object_id, "category": o.category, "name": o.name} for o in self.backend.objects]

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None:
        self.backend.reset(object_id=object_id, x=x, y=y, yaw=yaw, seed=seed)

    def clear(self) -> None:
        self.backend.reset(object_id=None)

    def _holds(self, command: GraspCommand, setting: str) -> bool:
        """Whether the experimenter's floating gripper, opened to the setting's width and sent to
        `command` (top-down, robot base frame), lifts the object and holds it."""
        from dlrobo_sapien.grasping import Grasp, GraspWorld  # noqa: PLC0415

        backend = self.backend
        spec = backend._scene.get("spec")
        if spec is None:
            return False
        if TableExperimenter._hands is None:
            TableExperimenter._hands = GraspWorld()
        widest, closed = backend.gripper_settings[setting]
        x, y, z = np.asarray(command.pose.position) - backend.world.table_origin()
        grasp = Grasp(float(x), float(y), float(z), command.pose.yaw, min(command.opening_m, widest))
        return TableExperimenter._hands.trial(spec, backend._scene["placement"], grasp, closed)

    def viable(self, commands: Iterable[GraspCommand], setting: str) -> bool:
        return any(self._holds(c, setting) for c, _ in zip(commands, range(HAND_GRASPS), strict=False))

    def setting_for(self, object_id: int, tries: Mapping[str, Iterable[GraspCommand]]) -> str:
        """The setting under which more of up to HAND_GRASPS hand-chosen grasps hold (a tie: the first
        declared). The settings' grasps are tried in turn, and the count stops once the rest could not
        change the answer (the same answer as counting them all)."""
        pending = {s: list(zip(commands, range(HAND_GRASPS), strict=False)) for s, commands in tries.items()}
        holds = dict.fromkeys(pending, 0)
        order = [s for s in self.backend.gripper_settings if s in pending]
        while any(pending.values()):
            for s in order:
                if pending[s]:
                    holds[s] += self._holds(pending[s].pop(0)[0], s)
            best = max(order, key=lambda s: holds[s])  # the first declared among equals
            if all(holds[s] + len(pending[s]) < holds[best] or (holds[s] + len(pending[s]) == holds[best]
                   and order.index(best) < order.index(s)) for s in order if s != best):  # fmt: skip
                break
        return max(self.backend.gripper_settings, key=lambda s: holds.get(s, -1))

    def judge(self, outcome: GraspOutcome) -> str:
        return outcome.cause or ("held" if outcome.held else "dropped")

    def film(self, on: bool = True) -> None:
        """Film the grasps from beside the table (an outside camera, as the thesis's videos were taken)."""
        self.backend.keep_snapshots = on

    def footage(self) -> dict[str, Any]:
        """The latest filmed grasp: outside views "close" and "lift" (RGB arrays) and "film" (their sequence,
        20 frames a second); empty when it was not filmed or never got to the close."""
        backend = self.backend
        run, s = backend.last_run, backend._scene
        if run is None or not run.snapshots or "lift" not in run.snapshots:
            return {}
        shots = {"close": run.snapshots["close"], "lift": run.snapshots["lift"], "film": run.snapshots["film"]}

        def view(qpos, pose):
            return backend.world.outside_view(qpos, s["spec"], s["placement"], pose)

        return {"close": view(*shots["close"]), "lift": view(*shots["lift"]), "film": [view(*f) for f in shots["film"]]}

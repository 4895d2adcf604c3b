"""The simulator's data-generation rigs as backends: what the datasets are rendered and labelled with.

`tabletop-lab`: the grasping dataset's rig. Option `object_set`: "household" (the default: real meshes
and textured procedural objects, dlrobo_sapien.household) or "primitives" (the earlier library of
flat-coloured primitives, dlrobo_sapien.objects.library); option `objects`: a directory of meshes instead.
A Kinect-like camera over a table (table frame: the top
at z = 0, objects placed around the origin), a floating parallel gripper that executes top-down
GraspCommands as the labelling trials (dlrobo_sapien.grasping.GraspWorld: it opens to the command's
opening, the rectangle's, closes fully, lifts 15 cm and holds 1 s), and its experimenter (LabExperimenter),
who places objects, stages the table and light, moves the camera, clears the table and knows the exact
depth of the last frame (the camera gives Kinect-noisy depth).

`outdoor-lab`: the obstacle dataset's camera. `reset(seed=..., obstacle_class=...)` stages the outdoor
scene the AirRobot simulator would fly through (dlrobo_sapien.outdoor), `capture_image()` renders it, and
its experimenter gives the obstacle ground truth and the scene's facts.

Tasks reach both through the backend registry like any robot, so that no task imports the simulator.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.backend import Backend
from dlrobo.capabilities import ColourCamera, Grasper, RGBDCamera
from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, GraspOutcome, RGBDFrame

DATASET_LIBRARY_SEED = 0  # the procedural library the datasets draw from (the robots' objects are seed 1)
OBJECT_SETS = ("household", "primitives")


class TabletopLab(Backend, RGBDCamera, Grasper):
    summary = "Simulated labelling rig: Kinect-like camera over a table, floating gripper, experimenter (SAPIEN)"
    kind = "simulator"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper"})
    limits = MappingProxyType({"gripper_max_opening_m": 0.08})
    gripper_settings = MappingProxyType({"labeller": (0.08, 0.0)})

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.world: Any = None
        self.objects: Any = None
        self.spec: Any = None
        self.placement: Any = None
        self.noise = np.random.default_rng(0)
        self.exact: np.ndarray | None = None

    def _connect(self) -> None:
        from dlrobo_sapien.grasping import GraspWorld, Placement  # noqa: PLC0415
        from dlrobo_sapien.household import household  # noqa: PLC0415
        from dlrobo_sapien.objects import library, load_mesh_objects  # noqa: PLC0415

        shelf, chosen = self.options.get("objects"), self.options.get("object_set", "household")
        self.notices: list[str] = []  # the household set's missing packages
        if chosen not in OBJECT_SETS:
            raise BadInputError(f"tabletop-lab: object_set must be one of {', '.join(OBJECT_SETS)}, got {chosen!r}")
        if shelf:
            self.objects = load_mesh_objects(shelf)
        elif chosen == "primitives":
            self.objects = library(DATASET_LIBRARY_SEED)
        else:
            self.objects = household(DATASET_LIBRARY_SEED, notify=self.notices.append)
        self.world = GraspWorld()
        self.placement = Placement(0.0, 0.0, 0.0)

    def _close(self) -> None:
        self.world = self.objects = self.spec = self.exact = None

    def experimenter(self) -> LabExperimenter:
        return LabExperimenter(self)

    def _capture_rgbd(self) -> RGBDFrame:
        from dataclasses import replace  # noqa: PLC0415

        frame, noisy = self.world.render(self.spec, self.placement, self.noise)
        self.exact = frame.depth
        return replace(frame, depth=noisy)

    def _select_gripper(self, setting: str) -> None:
        pass  # one setting

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        from dlrobo_sapien.grasping import Grasp  # noqa: PLC0415

        if self.spec is None:
            return GraspOutcome(command, False, "dropped")
        x, y, z = command.pose.position
        held = self.world.trial(self.spec, self.placement, Grasp(x, y, z, command.pose.yaw, command.opening_m))
        return GraspOutcome(command, held, "held" if held else "dropped")

    def _send(self, command: Any) -> None:
        if not isinstance(command, GraspCommand):
            super()._send(command)
        self._grasp(command)


class LabExperimenter:
    """The labelling rig's experimenter: the objects, their placement, the camera's viewpoint, the exact
    depth of the last frame, and trials judged by physics."""

    def __init__(self, lab: TabletopLab) -> None:
        self.lab = lab

    def describe(self) -> dict[str, Any]:
        """The object set: its name, objects by origin, the mesh packages' licences, notices of missing ones."""
        from dlrobo_sapien.household import PACKAGES  # noqa: PLC0415

        shelf, chosen = self.lab.options.get("objects"), self.lab.options.get("object_set", "household")
        if shelf:
            return {"name": f"meshes of {shelf}", "sources": {"directory": len(self.lab.objects)}, "notices": []}
        if chosen == "primitives":
            return {"name": "primitives", "sources": {"procedural primitives": len(self.lab.objects)}, "notices": []}
        counts: dict[str, int] = {}
        for o in self.lab.objects:
            origin = o.meta["source"].package if "source" in o.meta else "procedural"
            counts[origin] = counts.get(origin, 0) + 1
        return {"name": "household", "sources": counts, "licences": {p: PACKAGES[p] for p in counts if p in PACKAGES},
                "notices": list(self.lab.notices)}  # fmt: skip

    def catalogue(self) -> list[dict[str, Any]]:
        return [{"object_id": o.object_id, "category": o.category, "name": o.name} for o in self.lab.objects]

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None:
        from dlrobo_sapien.grasping import Placement  # noqa: PLC0415
        from dlrobo_sapien.household import realise  # noqa: PLC0415

        if not 0 <= int(object_id) < len(self.lab.objects):
            raise BadInputError(f"object_id must be in 0..{len(self.lab.objects) - 1}, got {object_id}")
        self.lab.spec = realise(self.lab.objects[int(object_id)])
        self.lab.placement = Placement(float(x), float(y), float(yaw))
        self.lab.noise = np.random.default_rng([int(seed), 7])

    def clear(self, seed: int = 0) -> None:
        """The bare table; `seed` draws the sensor noise of the frames that follow."""
        self.lab.spec = None
        self.lab.noise = np.random.default_rng([int(seed), 7])

    def look(self, eye, target=(0.0, 0.0, 0.0)) -> None:
        """Move the camera to `eye`, looking at `target` (table frame)."""
        self.lab.world.look(eye, target)

    def stage(self, seed: int, clutter: int = 0) -> None:
        """The table's texture and the light of the frames that follow, drawn from `seed`, and `clutter`
        small objects near the frame's edges (GraspWorld.stage)."""
        self.lab.world.stage(int(seed), int(clutter))

    def exact_depth(self) -> np.ndarray:
        """The noiseless depth of the last frame (the ground truth a real Kinect does not give)."""
        if self.lab.exact is None:
            raise BadInputError("no frame captured yet")
        return self.lab.exact

    def judge(self, outcome: GraspOutcome) -> str:
        return outcome.cause or ("held" if outcome.held else "dropped")


class OutdoorLab(Backend, ColourCamera):
    summary = "Simulated outdoor camera: the AirRobot's scenes rendered for the obstacle dataset (SAPIEN)"
    kind = "simulator"
    capabilities = frozenset({"colour_camera"})

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.world: Any = None
        self.scene: Any = None
        self.frame: Any = None

    def _connect(self) -> None:
        from dlrobo_sapien.outdoor import OutdoorWorld  # noqa: PLC0415

        self.world = OutdoorWorld()

    def _close(self) -> None:
        self.world = self.scene = self.frame = None

    def _reset(self, seed: int = 0, obstacle_class: str = "trees", **unknown: Any) -> None:
        from dlrobo_sapien.outdoor import sample_scene  # noqa: PLC0415

        if unknown:
            raise BadInputError(f"outdoor-lab reset: unknown scene key(s) {', '.join(sorted(unknown))}")
        seq = [int(s) for s in np.atleast_1d(seed)]
        self.scene, self.frame = sample_scene(np.random.default_rng(seq), obstacle_class), None

    def _render(self):
        if self.scene is None:
            raise BadInputError("outdoor-lab: reset(seed=..., obstacle_class=...) first")
        if self.frame is None:
            self.frame = self.world.render(self.scene)
        return self.frame

    def _capture_image(self) -> np.ndarray:
        return self._render().rgb

    def experimenter(self) -> OutdoorExperimenter:
        return OutdoorExperimenter(self)


class OutdoorExperimenter:
    """The outdoor camera's experimenter: the obstacle segmentation and the staged scene's facts."""

    def __init__(self, lab: OutdoorLab) -> None:
        self.lab = lab

    def ground_truth(self) -> np.ndarray:
        return self.lab._render().obstacle

    def scene_facts(self) -> dict[str, float]:
        """The nearest obstacle's distance (m) and the scene's sampled parameters."""
        return {"obstacle_distance_m": float(self.lab.scene.obstacle_distance_m),
                **{k: float(v) for k, v in self.lab.scene.meta.items()}}  # fmt: skip

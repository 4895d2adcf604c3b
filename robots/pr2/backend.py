"""The simulated PR2: head Kinect over a table, an 8 cm parallel gripper that closes fully (the arm lands
within 0.5 cm, sec. 2.8), and force control of a knife held in the gripper at a cutting station (30 N per
axis, 1 kHz control)."""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.types import CutProgress, EndEffectorState, EndEffectorWrench, Pose
from dlrobo_sapien.backend import TABLE_HEIGHT_M, SapienTabletopBackend


class PR2Backend(SapienTabletopBackend):
    summary = "Simulated Willow Garage PR2 in SAPIEN (head Kinect, parallel gripper, knife force control)"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper", "force_control"})
    limits = MappingProxyType(
        {"gripper_max_opening_m": 0.08, "force_limit_n": 30.0, "torque_limit_nm": 3.0, "control_period_s": 1e-3}
    )
    camera_eye = (0.05, 0.0, 1.35)
    camera_target = (0.7, 0.0, TABLE_HEIGHT_M)

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.station: Any = None
        self.library: Any = None

    def _connect(self) -> None:
        super()._connect()
        from dlrobo_sapien.cutting import load_library  # noqa: PLC0415 - the station imports SAPIEN
        from dlrobo_sapien.station import CuttingStation  # noqa: PLC0415

        self.library = load_library(self.options.get("materials_file"))
        self.station = CuttingStation()
        self._reset_station()

    def _close(self) -> None:
        super()._close()
        self.station = None

    def _reset(self, **scene: Any) -> None:
        """`reset(object_id=...)` sets the grasping table up (see dlrobo_sapien.backend); any other scene
        is an item at the cutting station."""
        if "object_id" in scene:
            super()._reset(**scene)
        else:
            self._reset_station(**scene)

    def _reset_station(
        self,
        material: str = "potato",
        knife: str = "paring",
        temperature_c: float | None = None,
        size: float = 1.0,
        toughness: float = 1.0,
        **unknown: Any,
    ) -> None:
        """A new item of `material` (scaled by `size`, `toughness`) on the board, `knife` in the gripper."""
        if unknown:
            raise BadInputError(f"pr2 reset: unknown scene key(s) {', '.join(sorted(unknown))}")
        materials, knives = self.library
        if material not in materials:
            raise BadInputError(f"unknown material {material!r}; known: {', '.join(sorted(materials))}")
        if knife not in knives:
            raise BadInputError(f"unknown knife {knife!r}; known: {', '.join(sorted(knives))}")
        self.station.load(materials[material].varied(size, toughness), knives[knife], temperature_c)

    def _send(self, command: Any) -> None:
        if isinstance(command, EndEffectorWrench):
            self.station.step(command.force, command.torque)
        else:
            super()._send(command)

    def cut_progress(self) -> CutProgress:
        """How deep the item at the station is cut (for judging a cut; controllers see only the knife)."""
        contact = self.station.contact
        return CutProgress(float(contact.depth), float(contact.material.height_m))

    def _end_effector_state(self) -> EndEffectorState:
        position, quaternion, velocity = self.station.state()
        fx, fz = self.station.contact_force
        return EndEffectorState(
            pose=Pose(position, quaternion),
            velocity=velocity,
            force=np.array([fx, 0.0, fz]),
            timestamp=self.station.time_s,
        )

"""The simulated PR2 from example-robot-data's pr2_description: torso up, head pointed at the table, the
Kinect on its head, the LEFT arm (the thesis used it) under joint position control with gravity
compensation, its 8 cm parallel gripper; and force control of a knife held in that gripper at a cutting
station on the table (30 N per axis, 1 kHz torque control of the arm: dlrobo_sapien.arm_station). The
option `cutting_arm="point-mass"` cuts with the earlier one-body model of the arm instead
(dlrobo_sapien.station), for comparison."""

from __future__ import annotations

from functools import cache
from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.capabilities import ForceArm
from dlrobo.errors import BadInputError
from dlrobo.types import CutProgress, EndEffectorState, EndEffectorWrench, Pose
from dlrobo_sapien.backend import SapienTabletopBackend, TableExperimenter

TORSO_M = 0.3  # of its 0.33 m: at 0.2 m, 12 of 40 random top-down grasps could not be lifted the 30 cm of sec. 2.8
TABLE_TOP_M = 0.75
WORKSPACE_XY = (0.62, 0.18)  # the 25 cm square's centre in the base frame: in front of the left shoulder
LEFT_ARM = ("l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint", "l_elbow_flex_joint",
            "l_forearm_roll_joint", "l_wrist_flex_joint", "l_wrist_roll_joint")  # fmt: skip
# the arms tucked beside the body (the PR2's own "tuck arms" posture), out of the head camera's view
LEFT_TUCK = (0.06, 1.25, 1.79, -1.68, -1.73, -0.10, -0.09)
RIGHT_TUCK = (-0.02, 1.11, -1.56, -2.12, -1.42, -1.84, 0.21)
STOW_TOOL_AT = (0.25, 0.6, 1.05)  # the left hand raised beside the table, out of the head camera's view
# the cutting board's top centre: on the table, in front of the left shoulder, the knife's blade along x
CUTTING_BOARD_AT = (0.6, 0.2, TABLE_TOP_M + 0.02)
CUTTING_SEED = (0.3, 0.3, 0.0, -1.2, 0.0, -0.6, 0.0)  # an IK start with the forearm forwards, elbow down
FINGERS = ("l_gripper_l_finger_joint", "l_gripper_r_finger_joint", "l_gripper_l_parallel_root_joint",
           "l_gripper_r_parallel_root_joint")  # fmt: skip
TIPS = ("l_gripper_l_finger_tip_link", "l_gripper_r_finger_tip_link")
FINGER_UPPER_RAD = 0.548  # the URDF's finger limit
# The 2010 URDF has no Kinect link. The PR2's Kinect sits on a bracket on top of the head: mounted here
# 12 cm above head_plate_frame and 10 cm behind it, looking along the head's x axis (approximate).
KINECT_ON_HEAD_PLATE = (-0.10, 0.0, 0.12)
# tool frame l_gripper_tool_frame: x along the fingers (the approach), y the line the jaws close along
TOOL_FROM_GRASP = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@cache
def _description():
    """(urdf, gap table, tip reach): measured once per process on the description's own geometry."""
    from dlrobo_sapien.descriptions import loadable_urdf  # noqa: PLC0415
    from dlrobo_sapien.tabletop import finger_gap_table, tip_reach  # noqa: PLC0415

    urdf = loadable_urdf("pr2")
    followers = ("l_gripper_l_finger_tip_joint", "l_gripper_r_finger_tip_joint")
    gaps, values = finger_gap_table(urdf, lambda v: dict.fromkeys((*FINGERS, *followers), v), TIPS,
                                    "l_gripper_palm_link", FINGER_UPPER_RAD)  # fmt: skip
    open_angle = float(np.interp(PR2Backend.gripper_settings["standard"][0], gaps, values))
    opened = dict.fromkeys((*FINGERS, *followers), open_angle)
    return urdf, gaps, values, tip_reach(urdf, TIPS, "l_gripper_tool_frame", axis=0, joints=opened)


def arm_spec():
    from dlrobo_sapien.arm import ArmSpec  # noqa: PLC0415

    urdf, gaps, values, _ = _description()
    home = {"torso_lift_joint": TORSO_M, "head_tilt_joint": 0.9}
    home.update(zip(LEFT_ARM, LEFT_TUCK, strict=True))
    home.update(zip([n.replace("l_", "r_", 1) for n in LEFT_ARM], RIGHT_TUCK, strict=True))

    def fingers(opening_m: float) -> dict[str, float]:
        angle = float(np.interp(opening_m, gaps, values))
        return dict.fromkeys(FINGERS, angle)

    return ArmSpec(
        urdf=urdf, arm_joints=LEFT_ARM, tool_link="l_gripper_tool_frame", tool_from_grasp=TOOL_FROM_GRASP,
        home=home, fingers=fingers, stiffness=1e4, damping=1e3, tip_links=TIPS,
        follower_joints={"l_gripper_l_finger_tip_joint": "l_gripper_l_finger_joint",
                         "l_gripper_r_finger_tip_joint": "l_gripper_r_finger_joint"},
    )  # fmt: skip


class PR2Backend(SapienTabletopBackend, ForceArm):
    summary = "Simulated Willow Garage PR2 in SAPIEN (pr2_description: head Kinect, left arm; knife force control)"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper", "force_control"})
    limits = MappingProxyType(
        {"gripper_max_opening_m": 0.08, "force_limit_n": 30.0, "torque_limit_nm": 3.0, "control_period_s": 1e-3}
    )
    gripper_settings = {"standard": (0.08, 0.0)}  # opens 8 cm, closes fully (sec. 2.8)

    def _robot_table(self):
        from dlrobo_sapien.tabletop import TOP_DOWN_GRASP, RobotTable, Table, point_head  # noqa: PLC0415

        mount = np.eye(4)
        mount[:3, 3] = KINECT_ON_HEAD_PLATE
        workspace = np.array([*WORKSPACE_XY, TABLE_TOP_M])
        table = Table(TABLE_TOP_M, (WORKSPACE_XY[0] + 0.12, WORKSPACE_XY[1] - 0.05), (0.32, 0.45))
        rt = RobotTable(arm_spec(), table, workspace, "head_plate_frame", mount, tip_reach_m=_description()[3])
        rt.stow(STOW_TOOL_AT, TOP_DOWN_GRASP)
        point_head(rt, "head_pan_joint", "head_tilt_joint", workspace)
        return rt

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.station: Any = None
        self.library: Any = None

    def _connect(self) -> None:
        super()._connect()
        from dlrobo_sapien.arm_station import ArmStation  # noqa: PLC0415
        from dlrobo_sapien.cutting import load_library  # noqa: PLC0415 - the station imports SAPIEN
        from dlrobo_sapien.station import CuttingStation  # noqa: PLC0415

        self.library = load_library(self.options.get("materials_file"))
        arm = self.options.get("cutting_arm", "articulated")
        self.model = arm  # what reports name the robot by (the table's arm is articulated either way)
        if arm == "articulated":
            self.station = ArmStation(arm_spec(), np.array(CUTTING_BOARD_AT), np.array(CUTTING_SEED))
        elif arm == "point-mass":
            self.station = CuttingStation()
        else:
            raise BadInputError(f"pr2: cutting_arm must be 'articulated' or 'point-mass', not {arm!r}")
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

    def experimenter(self) -> PR2Experimenter:
        return PR2Experimenter(self)

    def _end_effector_state(self) -> EndEffectorState:
        position, quaternion, velocity = self.station.state()
        fx, fz = self.station.contact_force
        return EndEffectorState(
            pose=Pose(position, quaternion),
            velocity=velocity,
            force=np.array([fx, 0.0, fz]),
            timestamp=self.station.time_s,
        )


class PR2Experimenter(TableExperimenter):
    """The simulator's experimenter of the PR2: at its table (TableExperimenter) and at its cutting station
    (a dlrobo.capabilities CuttingExperimenter: the material and knife library, how deep the item is cut)."""

    backend: PR2Backend

    def materials(self) -> list[str]:
        return sorted(self.backend.library[0])

    def knives(self) -> list[str]:
        return sorted(self.backend.library[1])

    def cut_progress(self) -> CutProgress:
        """How deep the item at the station is cut (for judging a cut; controllers see only the knife)."""
        contact = self.backend.station.contact
        return CutProgress(float(contact.depth), float(contact.material.height_m))

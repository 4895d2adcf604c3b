"""The simulated Baxter from example-robot-data's baxter_description: the LEFT arm (the thesis used it), the
electric parallel gripper with sec. 2.8's two finger settings (wide: opens 8 cm, closes to 4 cm; thin: opens
4 cm, closes fully), a head RGB-D camera about 1.75 m above the floor, and a compliant arm.

The settings move the fingers' mounting slots, as the real gripper's do: the description's finger joints
(a 2 x 2.08 cm stroke) are shifted outwards so that the closed gap is the setting's. `select_gripper("thin")`
swaps them. Baxter's arm is compliant (series-elastic joints): its joint drives are softer than the PR2's,
with gravity fed forward, and its joints carry static friction (`joint_friction`) so that the arm stops short
of its targets as the thesis's Baxter did; the hand camera can servo the pre-grasp (`servo`, off by default).
docs/notes/grasp.md has what each costs and gains.
"""

from __future__ import annotations

from functools import cache
from types import MappingProxyType

import numpy as np

from dlrobo_sapien.backend import SapienTabletopBackend

FLOOR_Z = -0.924  # the description's base frame is at the waist
TABLE_TOP_M = 0.6  # above the floor: the objects about 1.2 m below the camera (sec. 2.8)
CAMERA_HEIGHT_M = 1.75  # above the floor (sec. 2.8)
WORKSPACE_XY = (0.62, 0.22)  # the 25 cm square's centre in the base frame: in front of the left arm
LEFT_ARM = ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2")
START = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)  # Baxter's neutral pose: the seed of the stowed pose
STOW_TOOL_AT = (0.35, 0.75, 0.05)  # the hand beside the table, out of the head camera's view
FINGERS = ("l_gripper_l_finger_joint", "l_gripper_r_finger_joint")
TIPS = ("l_gripper_l_finger_tip", "l_gripper_r_finger_tip")
STROKE_M = 0.020833  # each finger's travel (the URDF's limit)
SETTINGS = {"wide": (0.08, 0.04), "thin": (0.04, 0.0)}  # (largest opening, closed width), m: sec. 2.8
# tool frame left_gripper: z along the fingers (the approach), y the line the jaws close along
TOOL_FROM_GRASP = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
ARM_STIFFNESS, ARM_DAMPING = 600.0, 30.0  # N·m/rad, N·m·s/rad: soft, as series-elastic joints are
# PhysX's joint friction coefficient of the arm's joints (the description gives 0): with the soft drives it
# stops the hand 1-2 cm short of its targets, the size of the errors the thesis saw (measured, docs/notes)
ARM_JOINT_FRICTION = 0.04
# the hand camera, on left_hand_camera_axis_link (the hand's axes): looking along the hand's z axis
HAND_CAMERA_MOUNT = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])


def _fingers_at(v: float) -> dict[str, float]:
    return {FINGERS[0]: v, FINGERS[1]: -v}


@cache
def _description(setting: str):
    """(urdf, gaps, values, tip reach) of a finger setting, measured on the description's geometry."""
    from dlrobo_sapien.descriptions import loadable_urdf  # noqa: PLC0415
    from dlrobo_sapien.tabletop import finger_gap_table, tip_reach  # noqa: PLC0415

    plain = loadable_urdf("baxter")
    gaps, _ = finger_gap_table(plain, _fingers_at, TIPS, "left_gripper_base_link", STROKE_M, samples=2)
    shift = (SETTINGS[setting][1] - gaps[0]) / 2  # each finger's slot moves outwards by this much

    def edit(text: str) -> str:
        for name, sign in ((FINGERS[0], 1), (FINGERS[1], -1)):
            head = f'<joint name="{name}" type="prismatic">'
            at = text.index(head)
            origin = text.index('<origin rpy="0 0 0" xyz="0.0 ', at)
            end = text.index('"/>', origin)
            x, y, z = (float(v) for v in text[origin + len('<origin rpy="0 0 0" xyz="') : end].split())
            text = text[:origin] + f'<origin rpy="0 0 0" xyz="{x} {y + sign * shift:.6f} {z}' + text[end:]
        return text

    urdf = loadable_urdf("baxter", edit, tag=setting)
    gaps, values = finger_gap_table(urdf, _fingers_at, TIPS, "left_gripper_base_link", STROKE_M)
    return urdf, gaps, values, tip_reach(urdf, TIPS, "left_gripper", axis=2)


def arm_spec(setting: str, joint_friction: float = ARM_JOINT_FRICTION):
    from dlrobo_sapien.arm import ArmSpec  # noqa: PLC0415

    urdf, gaps, values, _ = _description(setting)

    def fingers(opening_m: float) -> dict[str, float]:
        return _fingers_at(float(np.interp(opening_m, gaps, values)))

    return ArmSpec(
        urdf=urdf, arm_joints=LEFT_ARM, tool_link="left_gripper", tool_from_grasp=TOOL_FROM_GRASP,
        home=dict(zip(LEFT_ARM, START, strict=True)), fingers=fingers, stiffness=ARM_STIFFNESS,
        damping=ARM_DAMPING, tip_links=TIPS, finger_stiffness=2e3, finger_damping=20.0, finger_force_limit=20.0,
        max_joint_speed=0.8, joint_friction=joint_friction,
    )  # fmt: skip


class BaxterBackend(SapienTabletopBackend):
    summary = "Simulated Rethink Baxter in SAPIEN (baxter_description: head RGB-D camera, left arm, wide/thin gripper)"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper"})
    limits = MappingProxyType({"gripper_max_opening_m": 0.08})
    gripper_settings = SETTINGS

    def _robot_table(self):
        from dlrobo_sapien.tabletop import TOP_DOWN_GRASP, HandCamera, RobotTable, Table, aim_camera  # noqa: PLC0415

        setting = next(iter(SETTINGS))
        top = FLOOR_Z + TABLE_TOP_M
        workspace = np.array([*WORKSPACE_XY, top])
        table = Table(top, (WORKSPACE_XY[0] + 0.1, WORKSPACE_XY[1] - 0.1), (0.3, 0.45), floor_z=FLOOR_Z)
        rt = RobotTable(
            arm_spec(setting, self._friction()),
            table,
            workspace,
            "head",
            np.eye(4),
            tip_reach_m=_description(setting)[3],
        )
        rt.stow(STOW_TOOL_AT, TOP_DOWN_GRASP)
        aim_camera(rt, "head_pan", np.array([0.0, 0.0, CAMERA_HEIGHT_M + FLOOR_Z]), workspace)
        if self.options.get("servo", False):  # measured to hurt here (docs/notes/grasp.md): off by default
            rt.attach_hand_camera(HandCamera("left_hand_camera_axis_link", HAND_CAMERA_MOUNT))
        return rt

    def _select_gripper(self, setting: str) -> None:
        super()._select_gripper(setting)
        self.world.use(arm_spec(setting, self._friction()), _description(setting)[3])

    def _friction(self) -> float:
        """The arm joints' friction: options `joint_friction` (default ARM_JOINT_FRICTION; 0 a stiff arm)."""
        return float(self.options.get("joint_friction", ARM_JOINT_FRICTION))

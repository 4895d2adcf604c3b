"""The cutting station on an articulated arm: a knife welded into the robot's gripper as a link, the board
and item on the table in front of it, and the robot's own 1 kHz torque control in SAPIEN.

Each 1 ms step the task's end-effector wrench at the knife edge becomes joint torques through the arm's
Jacobian (pinocchio, the knife edge as a frame of the same URDF): tau = J^T [F; tau_hold], where tau_hold
is a Cartesian stiffness that keeps the knife's orientation, plus Coriolis compensation, clipped at the
description's effort limits. The arm's weight (the knife's included) is carried apart from the motors,
as the PR2's spring counterbalance carries it: its 30 N·m shoulder cannot hold the outstretched arm
alone (SAPIEN's passive gravity force, unclipped). The joints' viscous losses are the description's
damping. The item's force on the knife (dlrobo_sapien.cutting) acts on the knife link through the same
Jacobian: it is the environment's force, not a motor's, so it is not clipped. The other joints hold
their posture under their position drives.

The station frame is the one of thesis Fig. 3.4, its origin the item's centre on the board: X along the
blade, Y normal to it, Z up. Nothing here collides (the board and the item are the contact model's), so
the scene is physics only and never renders.
"""

from __future__ import annotations

import numpy as np
import sapien

from dlrobo.errors import DlroboError
from dlrobo_sapien.arm import ArmKinematics, ArmSpec, disable_self_collision
from dlrobo_sapien.cutting import CuttingContact, Knife, Material

CONTROL_PERIOD_S = 1e-3
START_CLEARANCE_M = 0.015
BLADE_HEIGHT_M = 0.024
HANDLE_M = 0.04  # from the tool frame (between the fingertips) to the blade's heel
ORIENTATION_STIFFNESS_NM_RAD, ORIENTATION_DAMPING_NMS_RAD = 30.0, 1.0
STICK_DAMPING_FRACTION = 0.5  # static friction removes this share of the blade's in-plane momentum per step


class ArmStation:
    """One physics scene per process holding the robot; `load` puts an item on the board and a knife in the
    gripper, `step(force, torque)` advances one control period with that wrench at the knife edge."""

    def __init__(self, spec: ArmSpec, origin: np.ndarray, seed_angles: np.ndarray) -> None:
        import pinocchio as pin  # noqa: PLC0415

        self.pin, self.spec = pin, spec
        self.origin = np.asarray(origin, float)  # the station frame's origin in the robot's base frame
        self.seed_angles = np.asarray(seed_angles, float)
        self.scene = sapien.Scene()
        self.scene.set_timestep(CONTROL_PERIOD_S)
        loader = self.scene.create_urdf_loader()
        builder = loader.load_file_as_articulation_builder(str(spec.urdf))
        for lb in builder.link_builders:
            lb.visual_records = []
            lb.collision_records = []  # the contact model is the only contact
        tool = next(lb for lb in builder.link_builders if lb.name == spec.tool_link)
        knife = builder.create_link_builder(tool)
        knife.set_name("knife")
        knife.set_joint_name("knife_weld")
        knife.set_joint_properties("fixed", [], sapien.Pose(), sapien.Pose())
        knife.set_mass_and_inertia(0.06, sapien.Pose(), [1e-5, 1e-5, 1e-5])
        self.robot = builder.build(fix_root_link=True, build_mimic_joints=False)
        disable_self_collision(self.robot)
        self.knife_link = next(link for link in self.robot.get_links() if link.name == "knife")
        joints = self.robot.get_active_joints()
        self.index = {j.name: k for k, j in enumerate(joints)}
        self.arm = np.array([self.index[n] for n in spec.arm_joints])
        for j in joints:
            j.set_friction(0.0)  # the description has none; PhysX's default 0.05 is stiction of several N·m
            if j.name not in spec.arm_joints:
                j.set_drive_property(spec.stiffness, spec.damping, 1e5)
        self.posture = np.zeros(len(joints))
        for name, value in spec.home.items():
            if name in self.index:
                self.posture[self.index[name]] = value
        for name, value in spec.fingers(0.0).items():  # the knife's handle clamped
            self.posture[self.index[name]] = value
        for name, j in zip(self.index, joints, strict=True):
            if name not in spec.arm_joints:
                j.set_drive_target(float(self.posture[self.index[name]]))
        self.kin = ArmKinematics(spec)
        model = self.kin.model
        self.effort = np.array([model.effortLimit[model.joints[j].idx_v] for j in self.kin.joint_ids])
        damping = [model.damping[model.joints[j].idx_v] for j in self.kin.joint_ids]
        for name, d in zip(spec.arm_joints, damping, strict=True):  # torque controlled; the joints' own losses
            joints[self.index[name]].set_drive_property(0.0, float(d))  # (implicit in PhysX, so always stable)
        self._base_model = model
        self.contact: CuttingContact | None = None
        self.time_s = 0.0
        self._contact_force = (0.0, 0.0)
        self.last_torque = np.zeros(len(self.arm))  # the motors' torques of the last step (N·m)

    def _edge_offset(self, knife: Knife) -> np.ndarray:
        """The middle of the blade's edge in the tool frame (x forwards along the blade, z up)."""
        return np.array([HANDLE_M + knife.blade_length_m / 2, 0.0, -BLADE_HEIGHT_M])

    def load(self, material: Material, knife: Knife, temperature_c: float | None = None) -> None:
        """Put a new item of `material` on the board and `knife` in the gripper, its edge just above."""
        pin = self.pin
        offset = self._edge_offset(knife)
        body = self.knife_link
        centre = np.array([HANDLE_M + knife.blade_length_m / 2, 0.0, -BLADE_HEIGHT_M / 2])
        body.set_mass(knife.mass_kg)
        body.set_cmass_local_pose(sapien.Pose(centre))
        dims = np.array([knife.blade_length_m, 0.002, BLADE_HEIGHT_M])
        box = knife.mass_kg / 12.0 * np.array([dims[1] ** 2 + dims[2] ** 2, dims[0] ** 2 + dims[2] ** 2,
                                               dims[0] ** 2 + dims[1] ** 2])  # fmt: skip
        body.set_inertia(box.astype(np.float32))
        # pinocchio's model of the same arm with the knife: its mass on the wrist, its edge as a frame
        model = pin.Model(self._base_model)
        tool_frame = model.frames[self.kin.frame]
        parent = tool_frame.parentJoint
        in_joint = tool_frame.placement
        model.appendBodyToJoint(parent, pin.Inertia(knife.mass_kg, centre, np.diag(box)), in_joint)
        edge_in_joint = in_joint * pin.SE3(np.eye(3), offset)
        self.edge_frame = model.addFrame(
            pin.Frame("knife_edge", parent, self.kin.frame, edge_in_joint, pin.FrameType.OP_FRAME)
        )
        self.model, self.data = model, model.createData()
        # the arm put where the edge is just above the item, the blade along X, its edge down
        edge = np.eye(4)
        edge[:3, 3] = self.origin + [0.0, 0.0, material.height_m + START_CLEARANCE_M]
        tool = edge.copy()
        tool[:3, 3] -= offset
        angles = self.kin.solve(tool, self.seed_angles)
        if angles is None:
            raise DlroboError(f"the arm cannot reach the cutting pose above a {material.name} on the board")
        qpos = self.posture.copy()
        qpos[self.arm] = angles
        self.robot.set_qpos(qpos.astype(np.float32))
        self.robot.set_qvel(np.zeros(len(qpos), np.float32))
        self.rotation = np.eye(3)  # the knife's orientation to hold
        q = self._q()
        pin.computeJointJacobians(self.model, self.data, q)
        pin.framesForwardKinematics(self.model, self.data, q)
        jac = pin.getFrameJacobian(self.model, self.data, self.edge_frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        mass = pin.crba(self.model, self.data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        #: the operational-space inertia of the edge's translation (kg): what the item's contact moves
        self.apparent_mass = np.linalg.inv(jac @ np.linalg.solve(mass, jac.T))
        self.contact = CuttingContact(material, knife, float(self.apparent_mass[2, 2]), temperature_c)
        self.time_s = 0.0
        self._contact_force = (0.0, 0.0)
        self._update()

    def _q(self) -> np.ndarray:
        return self.kin.to_q(np.asarray(self.robot.get_qpos(), float)[self.arm])

    def _update(self) -> None:
        """Kinematics at the current joint state: the edge's pose and velocity, the Jacobian."""
        pin = self.pin
        qd = np.asarray(self.robot.get_qvel(), float)[self.arm]
        self.jacobian = pin.computeFrameJacobian(self.model, self.data, self._q(), self.edge_frame,
                                                 pin.LOCAL_WORLD_ALIGNED)  # fmt: skip
        pin.updateFramePlacement(self.model, self.data, self.edge_frame)
        pose = self.data.oMf[self.edge_frame]
        self._position = np.asarray(pose.translation, float) - self.origin
        self._rotation = np.asarray(pose.rotation, float)
        twist = self.jacobian @ qd
        self._velocity, self._omega, self._qd = twist[:3], twist[3:], qd

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m, station frame), orientation (w, x, y, z) and linear velocity (m/s) of the edge's middle."""
        quat = self.pin.Quaternion(self._rotation)
        return self._position.copy(), np.array([quat.w, quat.x, quat.y, quat.z]), self._velocity.copy()

    @property
    def contact_force(self) -> tuple[float, float]:
        """The item's (F_x, F_z) on the knife during the last step."""
        return self._contact_force

    def step(self, force: np.ndarray, torque: np.ndarray) -> None:
        pin = self.pin
        (x, _, z), (vx, _, vz) = self._position, self._velocity
        fx, fz, stuck = self.contact.force(x, z, vx, vz, float(force[0]), float(force[2]))
        self._contact_force = (fx, fz)
        external = np.array([fx, 0.0, fz])
        if stuck:  # static friction holds the blade: it takes the in-plane momentum out
            plane = self.apparent_mass @ np.array([vx, 0.0, vz])
            external -= STICK_DAMPING_FRACTION * plane * np.array([1.0, 0.0, 1.0]) / CONTROL_PERIOD_S
        hold = (ORIENTATION_STIFFNESS_NM_RAD * pin.log3(self.rotation @ self._rotation.T)
                - ORIENTATION_DAMPING_NMS_RAD * self._omega + np.asarray(torque, float))  # fmt: skip
        gravity = np.asarray(self.robot.compute_passive_force(True, False), float)
        coriolis = np.asarray(self.robot.compute_passive_force(False, True), float)[self.arm]
        motor = coriolis + self.jacobian.T @ np.concatenate([np.asarray(force, float), hold])
        motor = np.clip(motor, -self.effort, self.effort)
        self.last_torque = motor
        qf = gravity  # the counterbalance carries the arm's weight; the motors do the rest
        qf[self.arm] += motor + self.jacobian[:3].T @ external
        self.robot.set_qf(qf.astype(np.float32))
        self.scene.step()
        self.time_s += CONTROL_PERIOD_S
        self._update()

    def knife_pose(self) -> np.ndarray:
        """The knife link's 4x4 pose in the base frame, as SAPIEN has it (tests check the kinematics by it)."""
        return self.knife_link.entity_pose.to_transformation_matrix()

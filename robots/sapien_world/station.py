"""The cutting station: a board, one food item and the knife in a PR2 gripper, simulated in SAPIEN at 1 kHz.

The knife and the gripper holding it are one SAPIEN rigid body with the apparent mass of the PR2 arm at
its wrist (ARM_MASS_KG, plus the knife's own) and the arm's viscous joint losses (ARM_DAMPING_NS_M), with
gravity compensated as PR2's controllers do. Each 1 ms step PhysX integrates the commanded wrench, the
item's contact force (dlrobo_sapien.cutting.CuttingContact) and the stiffness hold of the axes the task
does not control (orientation, as in sec. 3.3). There is no URDF of the PR2 here (nothing can be
downloaded), so the arm is this operational-space model, not a joint chain.
"""

from __future__ import annotations

import numpy as np
import sapien

from dlrobo_sapien.cutting import CuttingContact, Knife, Material

CONTROL_PERIOD_S = 1e-3
ARM_MASS_KG = 2.0
ARM_DAMPING_NS_M = 4.0
ORIENTATION_STIFFNESS_NM_RAD, ORIENTATION_DAMPING_NMS_RAD = 20.0, 0.5
START_CLEARANCE_M = 0.015


class CuttingStation:
    """One scene per process; `load` swaps the item and knife, `step` advances one control period."""

    def __init__(self) -> None:
        self.scene = sapien.Scene()
        self.scene.set_timestep(CONTROL_PERIOD_S)
        board = self.scene.create_actor_builder()
        board.add_box_visual(sapien.Pose([0, 0, -0.01]), [0.2, 0.15, 0.01])
        board.build_static(name="board")
        self._item = None
        self._knife_entity = None
        self.contact: CuttingContact | None = None
        self.time_s = 0.0

    def load(self, material: Material, knife: Knife, temperature_c: float | None = None) -> None:
        """Put a new item of `material` on the board and `knife` in the gripper, its edge just above."""
        for entity in (self._item, self._knife_entity):
            if entity is not None:
                self.scene.remove_entity(entity)
        item = self.scene.create_actor_builder()
        half = [material.width_m / 2, material.width_m / 2, material.height_m / 2]
        if material.shape == "round":
            item.add_sphere_visual(sapien.Pose([0, 0, material.height_m / 2]), material.height_m / 2)
        else:
            item.add_box_visual(sapien.Pose([0, 0, material.height_m / 2]), half)
        self._item = item.build_static(name=f"item_{material.name}")
        builder = self.scene.create_actor_builder()
        builder.add_box_visual(sapien.Pose([0, 0, 0.012]), [knife.blade_length_m / 2, 0.001, 0.012])
        mass = ARM_MASS_KG + knife.mass_kg
        builder.set_mass_and_inertia(mass, sapien.Pose(), [0.02, 0.02, 0.02])
        self._knife_entity = builder.build(name=f"knife_{knife.name}")
        self._body = self._knife_entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        self._body.disable_gravity = True
        self._body.set_linear_damping(0.0)
        self._body.set_angular_damping(0.0)
        self._knife_entity.set_pose(sapien.Pose([0.0, 0.0, material.height_m + START_CLEARANCE_M]))
        self._body.set_linear_velocity([0.0, 0.0, 0.0])
        self._body.set_angular_velocity([0.0, 0.0, 0.0])
        self.contact = CuttingContact(material, knife, mass, temperature_c)
        self.time_s = 0.0
        self._contact_force = (0.0, 0.0)

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), orientation (w, x, y, z) and linear velocity (m/s) of the knife edge's middle."""
        pose = self._knife_entity.pose
        return np.asarray(pose.p, float), np.asarray(pose.q, float), np.asarray(self._body.linear_velocity, float)

    @property
    def contact_force(self) -> tuple[float, float]:
        """The item's (F_x, F_z) on the knife during the last step."""
        return self._contact_force

    def step(self, force: np.ndarray, torque: np.ndarray) -> None:
        pose = self._knife_entity.pose
        x, _, z = (float(v) for v in pose.p)
        vel = self._body.linear_velocity
        vx, vy, vz = float(vel[0]), float(vel[1]), float(vel[2])
        fx_cmd = float(force[0]) - ARM_DAMPING_NS_M * vx
        fz_cmd = float(force[2]) - ARM_DAMPING_NS_M * vz
        fx, fz, stuck = self.contact.force(x, z, vx, vz, fx_cmd, fz_cmd)
        self._contact_force = (fx, fz)
        if stuck:  # static friction holds the blade: no motion in the blade's plane this step
            self._body.set_linear_velocity([0.0, vy, 0.0])
        w, qx, qy, qz = (float(v) for v in pose.q)
        sign = 1.0 if w >= 0 else -1.0
        omega = self._body.angular_velocity
        hold = [
            -ORIENTATION_STIFFNESS_NM_RAD * 2.0 * sign * q - ORIENTATION_DAMPING_NMS_RAD * float(o)
            for q, o in zip((qx, qy, qz), omega, strict=True)
        ]
        self._body.add_force_torque(
            [fx_cmd + fx, float(force[1]) - ARM_DAMPING_NS_M * vy, fz_cmd + fz],
            [float(torque[i]) + hold[i] for i in range(3)],
        )
        self.scene.step()
        self.time_s += CONTROL_PERIOD_S

"""An articulated robot from its URDF in a SAPIEN scene: joint drives, gravity compensation, IK and motions.

Physics follows what the descriptions need in SAPIEN 3.0.3: the articulation is built with a fixed base
and without SAPIEN's mimic couplings (they fight the PR2 gripper's limits), so the fingers are driven
joint by joint; a robot's own links never collide with each other (overlapping non-adjacent links blow
the PR2 up); each step the passive forces (gravity, Coriolis) are fed forward where the robot's own
controllers compensate gravity. Kinematics is pinocchio's, on the arm's seven joints of the same URDF
(the others locked where the robot stands); IK is damped least squares with the joint limits clamped.

Nothing here knows a task: motions take world poses and joint values, and report what the joints did.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sapien

ROBOT_COLLISION_BIT = 1 << 31  # shapes sharing this bit and group id 7 ignore each other (SAPIEN's filter)
ROBOT_COLLISION_GROUP = 7


@dataclass(frozen=True)
class ArmSpec:
    """What a backend says of its robot. Joint names are the URDF's; `tool_link` is the frame that must
    reach a grasp's fingertip point, its rotation `tool_from_grasp` in a grasp frame (x along the opening
    axis, z back along the approach); `fingers(opening_m)` gives the finger joints' targets for an inner
    gap; `stiffness`/`damping` are the drives' gains (N·m/rad, N·m·s/rad) of every joint."""

    urdf: Path
    arm_joints: tuple[str, ...]
    tool_link: str
    tool_from_grasp: np.ndarray
    home: dict[str, float]
    fingers: Callable[[float], dict[str, float]]
    stiffness: float = 1e4
    damping: float = 1e3
    gravity_compensation: bool = True
    follower_joints: dict[str, str] = field(default_factory=dict)  # joint -> the joint whose angle it follows
    # the fingers: a stiff position loop with a force limit, so a closed grip squeezes with a bounded force
    finger_stiffness: float = 1e3
    finger_damping: float = 10.0
    finger_force_limit: float = 5.0
    tip_links: tuple[str, ...] = ()  # links whose surfaces grip: tape or rubber on the real fingertips
    tip_friction: tuple[float, float] = (1.5, 1.2)  # static, dynamic
    max_joint_speed: float = 1.0  # rad/s of the largest joint move in a joint-space motion
    joint_friction: float = 0.0  # PhysX's friction coefficient of the arm joints (their gearboxes)


class ArmKinematics:
    """Pinocchio's model of the arm's joints, the rest locked at `spec.home`."""

    def __init__(self, spec: ArmSpec) -> None:
        import pinocchio as pin  # noqa: PLC0415

        self.pin = pin
        full = pin.buildModelFromUrdf(str(spec.urdf))
        q_ref = pin.neutral(full)
        for name, value in spec.home.items():
            if full.existJointName(name):
                _set_joint(pin, full, q_ref, full.getJointId(name), value)
        lock = [j for j in range(1, full.njoints) if full.names[j] not in spec.arm_joints]
        self.model = pin.buildReducedModel(full, lock, q_ref)
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(spec.tool_link)
        self.joint_ids = [self.model.getJointId(n) for n in spec.arm_joints]
        lower, upper = self.model.lowerPositionLimit, self.model.upperPositionLimit
        self.limits = []
        for j in self.joint_ids:
            jm = self.model.joints[j]
            if jm.nq == 1:
                self.limits.append((float(lower[jm.idx_q]), float(upper[jm.idx_q])))
            else:  # continuous
                self.limits.append((-np.inf, np.inf))

    def to_q(self, angles: np.ndarray) -> np.ndarray:
        q = self.pin.neutral(self.model)
        for j, a in zip(self.joint_ids, angles, strict=True):
            _set_joint(self.pin, self.model, q, j, float(a))
        return q

    def angles(self, q: np.ndarray) -> np.ndarray:
        out = []
        for j in self.joint_ids:
            jm = self.model.joints[j]
            out.append(q[jm.idx_q] if jm.nq == 1 else np.arctan2(q[jm.idx_q + 1], q[jm.idx_q]))
        return np.array(out, dtype=float)

    def forward(self, angles: np.ndarray) -> np.ndarray:
        """4x4 world pose of the tool frame at these arm angles."""
        pin = self.pin
        pin.framesForwardKinematics(self.model, self.data, self.to_q(angles))
        return self.data.oMf[self.frame].homogeneous.copy()

    def solve(self, target: np.ndarray, seed: np.ndarray, tries: int = 6, rng=None) -> np.ndarray | None:
        """Arm angles that put the tool frame at the 4x4 `target` (within 1 mm and 0.01 rad), nearest the
        seed first; None when no start converges (out of reach or past the joint limits)."""
        rng = rng if rng is not None else np.random.default_rng(0)
        starts = [np.asarray(seed, float)]
        for _ in range(tries - 1):
            starts.append(np.array([rng.uniform(max(lo, -np.pi), min(hi, np.pi)) for lo, hi in self.limits]))
        for start in starts:
            found = self._dls(target, start)
            if found is not None:
                return _nearest_turn(found, seed, self.limits)
        return None

    def _dls(self, target: np.ndarray, start: np.ndarray, iterations: int = 150) -> np.ndarray | None:
        pin = self.pin
        goal = pin.SE3(target[:3, :3], target[:3, 3])
        q = self.to_q(start)
        for _ in range(iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            err = pin.log6(self.data.oMf[self.frame].actInv(goal)).vector
            if np.linalg.norm(err[:3]) < 1e-3 and np.linalg.norm(err[3:]) < 1e-2:
                return self.angles(q)
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame, pin.LOCAL)
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
            q = pin.integrate(self.model, q, dq)
            a = self.angles(q)
            q = self.to_q(np.array([np.clip(v, lo, hi) for v, (lo, hi) in zip(a, self.limits, strict=True)]))
        return None


def _set_joint(pin, model, q: np.ndarray, joint_id: int, value: float) -> None:
    jm = model.joints[joint_id]
    if jm.nq == 1:
        q[jm.idx_q] = value
    elif jm.nq == 2:  # continuous: (cos, sin)
        q[jm.idx_q], q[jm.idx_q + 1] = np.cos(value), np.sin(value)


def _nearest_turn(angles: np.ndarray, reference: np.ndarray, limits) -> np.ndarray:
    """Continuous joints turned by whole turns to lie nearest the reference (no needless spin)."""
    out = angles.copy()
    for k, (lo, hi) in enumerate(limits):
        if not np.isfinite(lo) and not np.isfinite(hi):
            out[k] = reference[k] + (angles[k] - reference[k] + np.pi) % (2 * np.pi) - np.pi
    return out


def disable_self_collision(robot) -> None:
    for link in robot.get_links():
        for shape in link.get_collision_shapes():
            g = shape.get_collision_groups()
            g[2] |= ROBOT_COLLISION_BIT
            g[3] = ROBOT_COLLISION_GROUP
            shape.set_collision_groups(g)


def load_robot(scene: sapien.Scene, urdf: Path, *, visual: bool = True):
    """The URDF as a fixed-base articulation without mimic couplings (visual: False drops its meshes, for
    a physics scene that is never rendered)."""
    loader = scene.create_urdf_loader()
    builder = loader.load_file_as_articulation_builder(str(urdf))
    if not visual:
        for lb in builder.link_builders:
            lb.visual_records = []
    robot = builder.build(fix_root_link=True, build_mimic_joints=False)
    robot.set_name(urdf.stem)
    return robot


class Arm:
    """A robot in a physics scene under joint position control, stepping its scene.

    `move_to(angles)` runs a minimum-jerk joint trajectory; `follow(waypoints)` drives through joint
    waypoints (IK of a tool path: dlrobo_sapien.tabletop); `grip(opening)` ramps the fingers. Each step
    sets every drive target and, with gravity compensation, the passive forces. `trace` keeps
    (time, commanded, measured arm angles) per step.
    """

    def __init__(self, scene: sapien.Scene, spec: ArmSpec, kinematics: ArmKinematics, *, visual: bool = False,
                 home: dict[str, float] | None = None):  # fmt: skip
        self.scene, self.spec, self.kin = scene, spec, kinematics
        self.robot = load_robot(scene, spec.urdf, visual=visual)
        disable_self_collision(self.robot)
        self.joints = {j.name: j for j in self.robot.get_active_joints()}
        self.index = {j.name: k for k, j in enumerate(self.robot.get_active_joints())}
        finger_joints = set(spec.fingers(0.0)) | set(spec.follower_joints)
        for name, j in self.joints.items():
            j.set_friction(spec.joint_friction if name in spec.arm_joints else 0.0)
            if name in finger_joints:
                j.set_drive_property(spec.finger_stiffness, spec.finger_damping, spec.finger_force_limit)
            else:
                j.set_drive_property(spec.stiffness, spec.damping, 1e5)
        grip = sapien.physx.PhysxMaterial(*spec.tip_friction, 0.0)
        for link in self.robot.get_links():
            if link.name in spec.tip_links:
                for shape in link.get_collision_shapes():
                    shape.set_physical_material(grip)
        self.target = np.zeros(len(self.joints))
        for name, value in (home or spec.home).items():
            if name in self.index:
                self.target[self.index[name]] = value
        self.robot.set_qpos(self.target.astype(np.float32))
        self._apply()
        self.arm_index = [self.index[n] for n in spec.arm_joints]
        self.tool = next(link for link in self.robot.get_links() if link.name == spec.tool_link)
        self.time_s = 0.0
        self.trace: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.keep_trace = False
        self.watch: Callable[[], bool] | None = None  # asked every step of a motion; True stops it
        self.recorder: Callable[[], None] | None = None  # called after every step (filming)

    @property
    def dt(self) -> float:
        return float(self.scene.get_timestep())

    def arm_angles(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos(), float)[self.arm_index]

    def arm_targets(self) -> np.ndarray:
        return self.target[self.arm_index].copy()

    def tool_pose(self) -> np.ndarray:
        return self.tool.entity_pose.to_transformation_matrix()

    def set_fingers(self, opening_m: float) -> None:
        for name, value in self.spec.fingers(opening_m).items():
            self.target[self.index[name]] = value

    def teleport(self, opening_m: float) -> None:
        """Put every joint at its target at once (a robot at rest before a trial), fingers at `opening_m`."""
        self.set_fingers(opening_m)
        self.robot.set_qpos(self.target.astype(np.float32))
        self.robot.set_qvel(np.zeros(len(self.target), np.float32))
        self._apply()

    def _apply(self) -> None:
        qpos = self.robot.get_qpos()
        for name, leader in self.spec.follower_joints.items():
            self.target[self.index[name]] = qpos[self.index[leader]]
        for name, joint in self.joints.items():
            joint.set_drive_target(float(self.target[self.index[name]]))

    def step(self) -> None:
        self._apply()
        if self.spec.gravity_compensation:
            self.robot.set_qf(self.robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
        self.scene.step()
        self.time_s += self.dt
        if self.keep_trace:
            self.trace.append((self.time_s, self.arm_targets(), self.arm_angles()))
        if self.recorder is not None:
            self.recorder()

    def hold(self, seconds: float) -> bool:
        for _ in range(max(1, round(seconds / self.dt))):
            self.step()
            if self.watch is not None and self.watch():
                return False
        return True

    def move_to(self, angles: np.ndarray, duration: float | None = None) -> bool:
        """Minimum-jerk joint motion of the arm to `angles`; False when `watch` stopped it."""
        start = self.arm_targets()
        angles = np.asarray(angles, float)
        if duration is None:
            duration = max(0.4, float(np.max(np.abs(angles - start))) / self.spec.max_joint_speed * 1.875)
        steps = max(1, round(duration / self.dt))
        for k in range(1, steps + 1):
            s = k / steps
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5
            self.target[self.arm_index] = start + (angles - start) * blend
            self.step()
            if self.watch is not None and self.watch():
                return False
        return True

    def grip(self, opening_m: float, seconds: float = 0.5) -> bool:
        """Ramp the fingers from their targets to `opening_m` over `seconds`."""
        names = list(self.spec.fingers(opening_m))
        start = np.array([self.target[self.index[n]] for n in names])
        end = np.array([self.spec.fingers(opening_m)[n] for n in names])
        steps = max(1, round(seconds / self.dt))
        for k in range(1, steps + 1):
            for n, v in zip(names, start + (end - start) * k / steps, strict=True):
                self.target[self.index[n]] = v
            self.step()
            if self.watch is not None and self.watch():
                return False
        return True

    def follow(self, waypoints: list[np.ndarray], seconds: float) -> bool:
        """Drive the arm through joint waypoints in `seconds`, linearly between them (a Cartesian line)."""
        start = self.arm_targets()
        path = [start, *waypoints]
        steps = max(1, round(seconds / self.dt))
        for k in range(1, steps + 1):
            s = (10 * (k / steps) ** 3 - 15 * (k / steps) ** 4 + 6 * (k / steps) ** 5) * (len(path) - 1)
            i = min(int(s), len(path) - 2)
            self.target[self.arm_index] = path[i] + (path[i + 1] - path[i]) * (s - i)
            self.step()
            if self.watch is not None and self.watch():
                return False
        return True

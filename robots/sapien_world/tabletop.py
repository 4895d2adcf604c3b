"""A robot from its published description at a white table, in SAPIEN: the shared machinery of PR2 and Baxter.

Two scenes, as for the dataset: a render scene (robot, table, object visuals and the robot's cameras),
kept for the process because every new scene pays seconds of shader compilation, and a fresh physics
scene for every grasp (PhysX carries contact state from trial to trial otherwise). The render scene's
robot is posed from joint values only; the physics scene's robot is driven by its joint controllers.

A grasp follows sec. 2.8: IK for the pre-grasp 10 cm back from the grasping point along the approach and
for the path 14 cm forwards, a joint-space motion there from the stowed arm (out of the camera's view),
the fingers opened to the setting's full width, the straight drive forwards, close, lift 30 cm, hold 1 s;
the object held at the end is a success. Every outcome has its cause: unreachable (no IK solution
within the joint limits), collision (an arm link touched the table before the close), dropped, held.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sapien

from dlrobo.types import Pose, RGBDFrame
from dlrobo_sapien.arm import Arm, ArmKinematics, ArmSpec, load_robot
from dlrobo_sapien.grasping import Placement, _add_collision, _pose, kinect_noise
from dlrobo_sapien.objects import ObjectSpec, surface_file
from dlrobo_sapien.scene import KinectCamera, look_at, new_scene, to_sapien

PRE_GRASP_M = 0.10  # sec. 2.8: the gripper starts 10 cm back from the grasping point
DRIVE_M = 0.14  # ... and is driven 14 cm forwards
LIFT_M, HOLD_S = 0.30, 1.0
HELD_RISE_M = 0.15  # the object must end at least this far above where it lay
TIMESTEP_S = 1 / 500
TABLE_COLOUR = (0.93, 0.93, 0.9)
FLOOR_COLOUR = (0.35, 0.3, 0.25)


@dataclass(frozen=True)
class Table:
    top_z: float  # metres in the robot's base frame
    centre_xy: tuple[float, float]
    half_xy: tuple[float, float]
    thickness: float = 0.05
    floor_z: float = 0.0

    def add(self, scene: sapien.Scene, visual: bool) -> None:
        if visual:
            floor = sapien.render.RenderMaterial(base_color=[*FLOOR_COLOUR, 1.0])
            scene.add_ground(self.floor_z, render_material=floor)
        else:
            scene.add_ground(self.floor_z)
        b = scene.create_actor_builder()
        pose = sapien.Pose([*self.centre_xy, self.top_z - self.thickness / 2])
        half = [*self.half_xy, self.thickness / 2]
        b.add_box_collision(pose, half)
        if visual:
            b.add_box_visual(pose, half, sapien.render.RenderMaterial(base_color=[*TABLE_COLOUR, 1.0], roughness=0.8))
        b.build_static(name="table")


@dataclass
class GraspRun:
    """What one executed grasp did: its cause, the joint trace (time, commanded, measured arm angles), the
    tool's distance to the pre-grasp target when it got there (and after visual servoing, with the servo's
    steps), and snapshots for pictures."""

    cause: str
    trace: list
    pre_grasp_error_m: float | None = None
    snapshots: dict | None = None
    servo_error_m: float | None = None
    servo_steps: int = 0
    grasp_error_m: float | None = None  # across the approach, of the tool at the end of the drive (before closing)


@dataclass(frozen=True)
class HandCamera:
    """A colour camera on a link of the arm (Baxter's hand camera): `mount` (4x4) in the link's frame, a
    SAPIEN camera frame (x forward, y left, z up)."""

    link: str
    mount: np.ndarray
    width: int = 320
    height: int = 200
    fov_x_rad: float = np.deg2rad(60.0)


SERVO_STEPS = 4  # visual-servoing corrections at most
FILM_EVERY = 25  # physics steps between the frames of a filmed grasp (20 per second at 500 Hz)
HOVER_STEP = 10  # the servo runs this many cm into the 14 cm drive: the fingertips still above the object
SERVO_DONE_M = 0.003  # stop correcting once the hand camera puts the hand this close
SERVO_RADIUS_M = 0.07  # the part of the object both cameras' centroids are taken over, around the grasp point
SEGMENT_THRESHOLD = 60  # summed |RGB difference| from the table's colour that makes a pixel the object's


class RobotTable:
    """The render scene and per-grasp physics of one robot at a table.

    `camera_link` and `camera_mount` (4x4, in that link's frame) place the head RGB-D camera; the joint
    values `spec.home` stow the arm out of its view."""

    def __init__(self, spec: ArmSpec, table: Table, workspace: np.ndarray, camera_link: str, camera_mount: np.ndarray,
                 tip_reach_m: float = 0.0):  # fmt: skip
        self.spec, self.table, self.workspace = spec, table, np.asarray(workspace, float)
        self.tip_reach_m = tip_reach_m
        self.kin = ArmKinematics(spec)
        self.scene = new_scene(TIMESTEP_S)
        table.add(self.scene, visual=True)
        self.robot = load_robot(self.scene, spec.urdf, visual=True)
        self.index = {j.name: k for k, j in enumerate(self.robot.get_active_joints())}
        self.links = {link.name: link for link in self.robot.get_links()}
        self.home = np.zeros(len(self.index))
        for name, value in spec.home.items():
            self.home[self.index[name]] = value
        self.pose_robot(self.home)
        self.camera_link, self.camera_mount = camera_link, np.asarray(camera_mount, float)
        self.camera = KinectCamera(self.scene, self.camera_pose(), name="head_rgbd")
        self._outside = None
        self._object_entity = None
        self._meshes = tempfile.TemporaryDirectory(prefix="dlrobo-robot-objects-")
        self.hand: HandCamera | None = None
        self._hand_camera = None
        self._hand_calibration: dict = {}  # finger joints -> (own pixels, table colour)

    def attach_hand_camera(self, hand: HandCamera) -> None:
        """Mount a hand camera: from then on every grasp is corrected by visual servoing on the way down
        (`execute`)."""
        self.hand = hand
        fov_y = 2.0 * np.arctan(np.tan(hand.fov_x_rad / 2) * hand.height / hand.width)
        self._hand_camera = self.scene.add_camera("hand", hand.width, hand.height, fov_y, 0.02, 5.0)

    def hand_camera_pose(self, qpos: np.ndarray) -> np.ndarray:
        """The hand camera's world pose (4x4) with the robot at `qpos`."""
        self.pose_robot(qpos)
        return self.link_pose(self.hand.link) @ self.hand.mount

    def hand_image(self, qpos: np.ndarray, spec: ObjectSpec | None, placement: Placement,
                   object_pose: np.ndarray | None) -> np.ndarray:  # fmt: skip
        """The hand camera's colour image (H, W, 3) uint8 with the robot at `qpos` and the object (placed at
        `placement` on a body at the world pose `object_pose`, or nothing)."""
        m = self.hand_camera_pose(qpos)
        self._hand_camera.set_entity_pose(to_sapien(Pose.from_matrix(m[:3, 3], m[:3, :3])))
        self.place_visual(spec, placement, object_pose)
        self.scene.update_render()
        self._hand_camera.take_picture()
        rgb = np.clip(self._hand_camera.get_picture("Color")[..., :3] * 255 + 0.5, 0, 255).astype(np.uint8)
        self.pose_robot(self.home)
        return rgb

    def _own_pixels(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the hand-camera pixels where the robot's own gripper shows at this finger opening, the table's
        colour): a look at the bare table, as a robot calibrates its hand camera once per finger opening."""
        key = tuple(np.round(np.asarray(qpos)[[self.index[n] for n in self.spec.fingers(0.0)]], 3))
        if key not in self._hand_calibration:
            image = self.hand_image(qpos, None, Placement(0.0, 0.0, 0.0), None).astype(int)
            table = np.median(image.reshape(-1, 3), axis=0)
            own = np.abs(image - table).sum(axis=2) > SEGMENT_THRESHOLD
            self._hand_calibration[key] = (own, table)
        return self._hand_calibration[key]

    def _servo(self, arm: Arm, spec: ObjectSpec, placement: Placement, obj, pre: np.ndarray, pre_angles, tool,
               centroid, grasp_xy: np.ndarray) -> tuple[np.ndarray, int]:  # fmt: skip
        """Visual servoing (thesis sec. 2.8, Baxter) with the hand at `pre` (joint angles `pre_angles`): segment
        the object by colour in the hand camera, back-project it from where the hand should be, and shift the
        hand by the difference between the centroid of its part within SERVO_RADIUS_M of the grasp point and
        where the head camera saw that part (`centroid`), integrating, until within SERVO_DONE_M. Returns
        (the correction applied, steps)."""
        shift, steps = np.zeros(3), 0
        for steps in range(1, SERVO_STEPS + 1):
            qpos = np.asarray(arm.robot.get_qpos(), float)
            own, table = self._own_pixels(qpos)
            image = self.hand_image(qpos, spec, placement, obj.get_pose().to_transformation_matrix()).astype(int)
            mask = (np.abs(image - table).sum(axis=2) > SEGMENT_THRESHOLD) & ~own
            if mask.sum() < 20:
                return shift, steps - 1  # the object is not in view: nothing to correct by
            v, u = np.nonzero(mask)
            wanted = qpos.copy()
            wanted[arm.arm_index] = pre_angles
            cam = self.hand_camera_pose(wanted)
            k = self.hand
            f = (k.width / 2) / np.tan(k.fov_x_rad / 2)
            rays = np.stack([np.ones(u.size), -(u + 0.5 - k.width / 2) / f, -(v + 0.5 - k.height / 2) / f])
            rays = cam[:3, :3] @ rays
            points = cam[:3, 3, None] + rays * (centroid[2] - cam[2, 3]) / rays[2]  # on the centroid's height
            near = np.linalg.norm(points[:2].T - grasp_xy, axis=1) < SERVO_RADIUS_M
            if near.sum() < 20:
                return shift, steps - 1
            seen = points[:, near].mean(axis=1)
            error = np.array([centroid[0] - seen[0], centroid[1] - seen[1], 0.0])  # the hand is off by this
            if np.linalg.norm(error) < SERVO_DONE_M:
                return shift, steps
            shift -= error
            angles = self.kin.solve(tool(pre + shift), arm.arm_targets(), tries=2)
            if angles is None:
                return shift + error, steps
            arm.move_to(angles, 0.4)
            arm.hold(0.2)
        return shift, steps

    def use(self, spec: ArmSpec, tip_reach_m: float) -> None:
        """Execute grasps with another hand on the same arm (a finger setting); the render scene stays."""
        self.spec, self.tip_reach_m = spec, tip_reach_m

    def home_joints(self) -> dict[str, float]:
        return {name: float(self.home[k]) for name, k in self.index.items()}

    def stow(self, tool_position, rotation: np.ndarray) -> None:
        """Make the arm's home the IK solution that holds the tool at `tool_position` (a place beside the
        table, out of the head camera's view), its fingers turned by `rotation` (a grasp frame)."""
        target = np.eye(4)
        target[:3, :3], target[:3, 3] = rotation @ self.spec.tool_from_grasp, tool_position
        seed = np.array([self.spec.home[n] for n in self.spec.arm_joints])
        angles = self.kin.solve(target, seed, tries=12)
        if angles is None:
            raise RuntimeError(f"the stowed pose {tool_position} is out of the arm's reach")
        for name, value in zip(self.spec.arm_joints, angles, strict=True):
            self.home[self.index[name]] = value
        self.pose_robot(self.home)

    # -- the render scene -------------------------------------------------------------------------
    def pose_robot(self, qpos: np.ndarray) -> None:
        self.robot.set_qpos(np.asarray(qpos, np.float32))

    def link_pose(self, name: str) -> np.ndarray:
        return self.links[name].entity_pose.to_transformation_matrix()

    def camera_pose(self) -> Pose:
        """The head camera in the robot's base frame, from the robot's own link pose."""
        m = self.link_pose(self.camera_link) @ self.camera_mount
        return Pose.from_matrix(m[:3, 3], m[:3, :3])

    def _mesh_file(self, spec: ObjectSpec) -> Path:
        return surface_file(spec, self._meshes.name)

    def place_visual(self, spec: ObjectSpec | None, placement: Placement, pose: np.ndarray | None = None) -> None:
        """Show `spec` at `placement` on a body at the table origin, or at the body's world `pose` (a
        physics snapshot); None clears."""
        if self._object_entity is not None:
            self.scene.remove_entity(self._object_entity)
            self._object_entity = None
        if spec is None:
            return
        b = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(
            base_color=[*spec.color, 1.0],
            roughness=0.15 if spec.surface == "glossy" else 0.7,
            metallic=0.3 if spec.surface == "glossy" else 0.0,
        )
        local = sapien.Pose([placement.x, placement.y, 0.0], _yaw_quat(placement.yaw))
        b.add_visual_from_file(str(self._mesh_file(spec)), local, (1.0, 1.0, 1.0), mat)
        self._object_entity = b.build_static(name="object")
        origin = self.table_origin()
        self._object_entity.set_pose(sapien.Pose(origin) if pose is None else sapien.Pose(pose))

    def table_origin(self) -> np.ndarray:
        return np.array([self.workspace[0], self.workspace[1], self.table.top_z])

    def capture(self, spec: ObjectSpec | None, placement: Placement, rng: np.random.Generator) -> RGBDFrame:
        """A head-camera frame with the arm stowed and the object (or nothing) on the table, Kinect noise."""
        self.pose_robot(self.home)
        self.place_visual(spec, placement)
        self.camera.move(self.camera_pose())
        frame = self.camera.capture()
        seg = self.camera._camera.get_picture("Segmentation")[..., 1]
        on_object = (
            seg == self._object_entity.per_scene_id if self._object_entity is not None else np.zeros(seg.shape, bool)
        )
        noisy = kinect_noise(frame.depth, on_object, spec, rng, frame.intrinsics.fx)
        return RGBDFrame(frame.rgb, noisy, frame.intrinsics, camera_pose=frame.camera_pose, timestamp=frame.timestamp)

    def outside_view(self, qpos: np.ndarray, spec: ObjectSpec | None, placement: Placement,
                     object_pose: np.ndarray | None) -> np.ndarray:  # fmt: skip
        """An RGB picture of the robot at `qpos` and the object (placed at `placement` on a body now at the
        world pose `object_pose`), from beside the table."""
        if self._outside is None:
            c = self.table_origin()
            eye = c + np.array([0.9, -1.3, 0.75])
            look = look_at(eye, c + np.array([-0.3, 0.0, 0.15]))
            self._outside = self.scene.add_camera("outside", 480, 360, np.deg2rad(50), 0.05, 10.0)
            self._outside.set_entity_pose(to_sapien(look))
        self.pose_robot(qpos)
        self.place_visual(spec, placement, object_pose)
        self.scene.update_render()
        self._outside.take_picture()
        rgb = np.clip(self._outside.get_picture("Color")[..., :3] * 255 + 0.5, 0, 255).astype(np.uint8)
        self.pose_robot(self.home)
        return rgb

    # -- physics ------------------------------------------------------------------------------------
    def new_trial(self, spec: ObjectSpec, placement: Placement, opening_m: float):
        """A fresh physics scene: floor, table, the object resting where it was placed, the robot at home."""
        scene = sapien.Scene()
        scene.set_timestep(TIMESTEP_S)
        self.table.add(scene, visual=False)
        b = scene.create_actor_builder()
        material = sapien.physx.PhysxMaterial(0.9, 0.7, 0.0)
        for part in spec.parts:
            _add_collision(b, part, _pose(part, placement), material, spec.density)
        obj = b.build(name="object")
        obj.set_pose(sapien.Pose(self.table_origin()))
        arm = Arm(scene, self.spec, self.kin, home=self.home_joints())
        arm.teleport(opening_m)
        return scene, arm, obj

    def execute(self, spec: ObjectSpec, placement: Placement, end: np.ndarray, rotation: np.ndarray,
                approach: np.ndarray, opening_m: float, closed_m: float, *, snapshots: bool = False,
                centroid: np.ndarray | None = None) -> GraspRun:  # fmt: skip
        """Sec. 2.8's grasp of the object: `end` is where the fingertips stop, `rotation` the grasp frame (x
        along the opening axis, z back along the approach). With a hand camera and `centroid` (where the head
        camera saw the object, robot frame) the drive stops HOVER_STEP cm in for visual servoing, and the rest
        of the path is shifted by its correction."""
        scene, arm, obj = self.new_trial(spec, placement, opening_m)
        tool_r = rotation @ self.spec.tool_from_grasp
        approach = np.asarray(approach, float) / np.linalg.norm(approach)

        def tool(point):
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = tool_r, point
            return m

        end = np.asarray(end, float) - self.tip_reach_m * approach  # the tool frame, not the fingertips
        pre = end - DRIVE_M * approach  # PRE_GRASP_M back from the grasping point, 14 cm from the end
        top = end + np.array([0.0, 0.0, LIFT_M])
        pre_angles = self.kin.solve(tool(pre), arm.arm_targets(), tries=8)
        forward = lift = None
        if pre_angles is not None:
            forward = _line_ik(self.kin, [tool(pre + (end - pre) * k / 14) for k in range(1, 15)], pre_angles)
        if forward is not None:
            lift = _line_ik(self.kin, [tool(end + (top - end) * k / 15) for k in range(1, 16)], forward[-1])
        if lift is None:
            return GraspRun("unreachable", [])
        arm.keep_trace = True
        arm.watch = _table_watch(scene, arm)
        film: list = []
        if snapshots:  # every FILM_EVERY steps: the joints and the object, for an outside view

            def record() -> None:
                if len(arm.trace) % FILM_EVERY == 0:
                    film.append((np.asarray(arm.robot.get_qpos(), float), obj.get_pose().to_transformation_matrix()))

            arm.recorder = record
        start_z = float(obj.get_pose().p[2])
        if not arm.move_to(pre_angles) or not arm.hold(0.3):
            return GraspRun("collision", arm.trace)
        error = float(np.linalg.norm(arm.tool_pose()[:3, 3] - pre))
        servoed, steps = None, 0
        if self.hand is not None and centroid is not None:  # drive to the hover, servo there, then the rest
            hover = pre + (end - pre) * HOVER_STEP / 14
            if not arm.follow(forward[:HOVER_STEP], 1.0 * HOVER_STEP / 14) or not arm.hold(0.2):
                return GraspRun("collision", arm.trace, error)
            shift, steps = self._servo(arm, spec, placement, obj, hover, forward[HOVER_STEP - 1], tool,
                                       np.asarray(centroid, float), np.asarray(end, float)[:2])  # fmt: skip
            servoed = float(np.linalg.norm((arm.tool_pose()[:3, 3] - hover)[:2]))
            rest = 14 - HOVER_STEP
            forward = _line_ik(self.kin, [tool(hover + shift + (end - hover) * k / rest) for k in range(1, rest + 1)],
                               arm.arm_targets())  # fmt: skip
            lift = forward and _line_ik(self.kin, [tool(end + shift + (top - end) * k / 15) for k in range(1, 16)],
                                        forward[-1])  # fmt: skip
            if not lift:
                return GraspRun("unreachable", arm.trace, error, None, servoed, steps)
        if not arm.follow(forward, 1.0 * len(forward) / 14) or not arm.hold(0.2):
            return GraspRun("collision", arm.trace, error, None, servoed, steps)
        miss = arm.tool_pose()[:3, 3] - end
        miss = float(np.linalg.norm(miss - (miss @ approach) * approach))
        arm.watch = None  # from the close on, the fingers may press the object onto the table
        arm.grip(closed_m, 0.6)
        arm.hold(0.2)
        shots = {}
        if snapshots:
            shots["close"] = (np.asarray(arm.robot.get_qpos(), float), obj.get_pose().to_transformation_matrix())
        arm.follow(lift, 1.2)
        arm.hold(HOLD_S)
        if snapshots:
            shots["lift"] = (np.asarray(arm.robot.get_qpos(), float), obj.get_pose().to_transformation_matrix())
            shots["film"] = film
        held = float(obj.get_pose().p[2]) - start_z > HELD_RISE_M
        return GraspRun("held" if held else "dropped", arm.trace, error, shots, servoed, steps, miss)


def _line_ik(kin: ArmKinematics, poses: list[np.ndarray], seed: np.ndarray) -> list[np.ndarray] | None:
    out = []
    for pose in poses:
        angles = kin.solve(pose, seed, tries=1)
        if angles is None:
            return None
        out.append(angles)
        seed = angles
    return out


def _table_watch(scene: sapien.Scene, arm: Arm):
    """True once a robot link touches the table (asked every 10 steps)."""
    robot_links = {link.entity for link in arm.robot.get_links()}
    count = [0]

    def touched() -> bool:
        count[0] += 1
        if count[0] % 10:
            return False
        for contact in scene.get_contacts():
            a, b = contact.bodies[0].entity, contact.bodies[1].entity
            on_table = "table" in (a.name, b.name) and (a in robot_links or b in robot_links)
            if on_table and any(p.impulse.any() for p in contact.points):
                return True
        return False

    return touched


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def finger_gap_table(urdf: Path, fingers_at: Callable[[float], dict[str, float]], tips: tuple[str, str], frame: str,
                     upper: float, samples: int = 24) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(gaps, values): the inner gap (m) between the two fingertip links' collision shapes across `frame`'s y
    axis, measured on the description's own geometry with the finger joints at `fingers_at(value)`."""
    scene = sapien.Scene()
    robot = load_robot(scene, urdf, visual=False)
    index = {j.name: k for k, j in enumerate(robot.get_active_joints())}
    links = {link.name: link for link in robot.get_links()}
    values = np.linspace(0.0, upper, samples)
    gaps = []
    for v in values:
        q = np.zeros(len(index), np.float32)
        for name, value in fingers_at(float(v)).items():
            q[index[name]] = value
        robot.set_qpos(q)
        inv = np.linalg.inv(links[frame].entity_pose.to_transformation_matrix())
        a, b = (_shape_points(links[tip]) @ inv[:3, :3].T[:, 1] + inv[1, 3] for tip in tips)
        gaps.append(a.min() - b.max() if a.mean() > b.mean() else b.min() - a.max())
    return np.array(gaps), values


def _shape_points(link) -> np.ndarray:
    out = []
    for shape in link.get_collision_shapes():
        local = shape.get_local_pose().to_transformation_matrix()
        world = link.entity_pose.to_transformation_matrix() @ local
        if hasattr(shape, "get_vertices"):
            v = np.asarray(shape.get_vertices()) * np.asarray(shape.get_scale())
        else:  # a box
            h = np.asarray(shape.half_size)
            v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        out.append(v @ world[:3, :3].T + world[:3, 3])
    return np.concatenate(out)


def tip_reach(urdf: Path, tips: tuple[str, ...], tool_link: str, axis: int,
              joints: dict[str, float] | None = None) -> float:  # fmt: skip
    """How far the fingertips reach past the tool frame along its `axis` (the approach), in metres, with the
    finger `joints` where they are during the approach (fully open: a PR2's tips swing back as they open)."""
    scene = sapien.Scene()
    robot = load_robot(scene, urdf, visual=False)
    if joints:
        index = {j.name: k for k, j in enumerate(robot.get_active_joints())}
        q = np.zeros(len(index), np.float32)
        for name, value in joints.items():
            q[index[name]] = value
        robot.set_qpos(q)
    links = {link.name: link for link in robot.get_links()}
    inv = np.linalg.inv(links[tool_link].entity_pose.to_transformation_matrix())
    pts = np.concatenate([_shape_points(links[t]) for t in tips])
    return float((pts @ inv[:3, :3].T + inv[:3, 3])[:, axis].max())


def aim_camera(rt: RobotTable, pan: str, eye: np.ndarray, target: np.ndarray) -> None:
    """Pan the head towards `target`, then mount the camera on the head link at the world point `eye`, looking
    at `target` (a camera on a fixed bracket: the head has no tilt joint)."""
    head = rt.link_pose(rt.camera_link)
    rt.home[rt.index[pan]] = np.arctan2(target[1] - head[1, 3], target[0] - head[0, 3])
    rt.pose_robot(rt.home)
    view = look_at(eye, target)
    world = np.eye(4)
    world[:3, :3], world[:3, 3] = view.rotation(), view.position
    rt.camera_mount = np.linalg.inv(rt.link_pose(rt.camera_link)) @ world
    rt.camera.move(rt.camera_pose())


def point_head(rt: RobotTable, pan: str, tilt: str | None, target: np.ndarray, iterations: int = 6) -> None:
    """Turn the head joints so the camera's optical axis passes through `target` (a few fixed-point steps)."""
    for _ in range(iterations):
        rt.pose_robot(rt.home)
        pose = rt.camera_pose()
        forward = pose.rotation()[:, 0]
        want = target - pose.position
        want /= np.linalg.norm(want)
        d_pan = np.arctan2(want[1], want[0]) - np.arctan2(forward[1], forward[0])
        rt.home[rt.index[pan]] += d_pan
        if tilt is not None:
            d_tilt = np.arcsin(-want[2]) - np.arcsin(-forward[2])
            rt.home[rt.index[tilt]] += d_tilt
    rt.pose_robot(rt.home)


TOP_DOWN_GRASP = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # jaws along y, approach -z

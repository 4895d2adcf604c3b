"""Tabletop grasping in SAPIEN: a Kinect-like view of one object, and simulated grasp trials that label
grasp rectangles (as Jacquard was labelled): a parallel-jaw gripper opened to the rectangle's opening
descends vertically at the grasp point with its jaws across the rectangle's opening axis, closes, lifts
30 cm and holds 1 s; the grasp is positive when the object is still held. A plate that lands on the
object instead of beside it makes the grasp fail, as it would on the real robot. A grasp may also come
along another approach vector (the robots of sec. 2.8 approach along the surface normal): the gripper
then starts 30 cm back along it, is driven to the grasp point with that orientation, closes and lifts.

Objects look as their trimesh surfaces (`dlrobo_sapien.objects.mesh`) and collide as their primitive
parts. Two scenes per process: one that renders (table, lights, camera) and one for physics only (never
rendered, so it pays no shader compilation). The gripper floats on x, y, z and yaw joints with two
prismatic fingers under PD drives whose targets are ramped (a step target yanks the object away); for a
tilted approach two more revolute joints (pitch, roll) sit between the yaw joint and the palm.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sapien
from transforms3d.euler import euler2quat, mat2euler

from dlrobo_sapien.objects import ObjectSpec, Part, surface_file
from dlrobo_sapien.scene import KinectCamera, look_at, new_scene

GRIPPER_MAX_OPENING_M = 0.08
FINGER_HALF = (0.01, 0.005, 0.03)  # half sizes: along the palm, across (jaw thickness), height
KINECT_BASELINE_M, KINECT_DISPARITY_STEP = 0.075, 1 / 8
APPROACH_START_M = 0.30  # a tilted approach starts this far back along its vector
DATASET_CAMERA_EYE = (-0.28, 0.0, 0.52)  # the fixed viewpoint of the datasets: 0.59 m away, 62 deg down
LIFT_M, LIFT_STEPS, HOLD_STEPS = 0.3, 400, 500  # a trial lifts 30 cm in 0.8 s, then holds 1 s (500 Hz)
LEFT_BEHIND_M = 0.19  # past this lift, an object left resting on the table can no longer end 15 cm up


@dataclass(frozen=True)
class Placement:
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Grasp:
    """Gripper centre (x, y) and fingertip height where the approach ends, in the table frame; the direction
    of the opening axis (the line the jaws close along) and how far the jaws open before closing (the
    rectangle's opening: its short edges are where the plates go down), in metres and radians. `approach`:
    the unit direction the gripper moves in (top-down by default). A tilted approach takes the opening axis
    from `axis` (made perpendicular to the approach); a top-down one, or one without `axis`, from `yaw`."""

    x: float
    y: float
    fingertip_z: float
    yaw: float
    opening: float = GRIPPER_MAX_OPENING_M
    approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
    axis: tuple[float, float, float] | None = None

    @property
    def top_down(self) -> bool:
        return tuple(self.approach) == (0.0, 0.0, -1.0)

    def palm_euler(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll), rotating axes z-y-x, of the palm: its z axis against the approach, its y axis
        (the fingers close along it) on the opening axis."""
        a = np.asarray(self.approach, float) / np.linalg.norm(self.approach)
        o = np.asarray(self.axis if self.axis is not None else (np.cos(self.yaw), np.sin(self.yaw), 0.0), float)
        o = o - (o @ a) * a
        o /= np.linalg.norm(o)
        z = -a
        return mat2euler(np.stack([np.cross(o, z), o, z], axis=1), "rzyx")


def _pose(part: Part, placement: Placement) -> sapien.Pose:
    c, s = np.cos(placement.yaw), np.sin(placement.yaw)
    x, y, z = part.position
    q_place = euler2quat(0, 0, placement.yaw)
    from transforms3d.quaternions import qmult  # noqa: PLC0415

    return sapien.Pose(
        [placement.x + c * x - s * y, placement.y + s * x + c * y, z], qmult(q_place, euler2quat(*part.euler))
    )


def _add_collision(builder, part: Part, pose: sapien.Pose, material, density: float) -> None:
    """The physics shape of one part (objects look as their trimesh surface, see `_mesh_file`)."""
    if part.shape == "box":
        builder.add_box_collision(pose, part.size, material, density=density)
    elif part.shape == "sphere":
        builder.add_sphere_collision(pose, part.size[0], material, density=density)
    elif part.shape == "capsule":
        builder.add_capsule_collision(pose, *part.size, material, density=density)
    elif part.shape == "convex":
        builder.add_convex_collision_from_file(part.mesh_file, pose, (1.0, 1.0, 1.0), material, density=density)
    else:
        builder.add_cylinder_collision(pose, *part.size, material, density=density)


class GraspWorld:
    """One render scene, reused for every image of a process, and a fresh physics scene per grasp trial."""

    def __init__(self, camera_eye=DATASET_CAMERA_EYE, camera_target=(0.0, 0.0, 0.0)) -> None:
        """The camera looks from `camera_eye` at `camera_target` (table frame: the table top at z = 0,
        objects placed around the origin); the default is the dataset's camera, about 0.6 m away."""
        self.render_scene = new_scene()
        table = self.render_scene.create_actor_builder()
        self._table_material = sapien.render.RenderMaterial(base_color=[0.93, 0.93, 0.9, 1.0], roughness=0.8)
        table.add_box_visual(sapien.Pose([0, 0, -0.02]), [0.6, 0.6, 0.02], self._table_material)
        table.build_static(name="table")
        self._light = next(c for e in self.render_scene.get_entities() for c in e.components
                           if isinstance(c, sapien.render.RenderDirectionalLightComponent))  # fmt: skip
        self._clutter: list = []
        pose = look_at(np.array(camera_eye, dtype=float), np.array(camera_target, dtype=float))
        self.camera = KinectCamera(self.render_scene, pose, name="kinect")
        self._meshes = tempfile.TemporaryDirectory(prefix="dlrobo-objects-")
        self.early_exit = True  # end a trial once its failure is certain (False: always the full 1.45 s)

    def look(self, eye, target=(0.0, 0.0, 0.0)) -> None:
        """Move the camera to `eye`, looking at `target` (table frame)."""
        self.camera.move(look_at(np.array(eye, dtype=float), np.array(target, dtype=float)))

    # -- rendering ----------------------------------------------------------------------------------
    def _mesh_file(self, spec: ObjectSpec) -> Path:
        return surface_file(spec, self._meshes.name)

    def stage(self, seed: int, clutter: int = 0) -> None:
        """The table and light of one image (the same for its background frame): a table top texture
        (`textures.table_top`), the key light's direction and colour and the ambient level drawn from `seed`,
        and `clutter` small objects of the procedural household set near the frame's edges (seen, never
        touched: they stand 20-30 cm from the object, outside any grasp's reach)."""
        from dlrobo_sapien.textures import table_top  # noqa: PLC0415

        rng = np.random.default_rng([int(seed), 11])
        top = table_top(rng)
        self._table_material.base_color = [1.0, 1.0, 1.0, 1.0]
        self._table_material.base_color_texture = sapien.render.RenderTexture2D(
            np.ascontiguousarray(np.dstack([top, np.full(top.shape[:2], 255, np.uint8)])), "R8G8B8A8Unorm", srgb=False
        )
        azimuth, elevation = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(35, 80))
        direction = -np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation),
                               np.sin(elevation)])  # fmt: skip
        self._light.set_entity_pose(sapien.Pose(q=_direction_quat(direction)))
        self._light.set_color(list(np.array([0.7, 0.7, 0.67]) * rng.uniform(0.85, 1.15) * rng.uniform(0.97, 1.03, 3)))
        self.render_scene.set_ambient_light(list(np.full(3, rng.uniform(0.4, 0.55))))
        for entity in self._clutter:
            self.render_scene.remove_entity(entity)
        self._clutter = []
        if clutter:
            from dlrobo_sapien.household import household, realise  # noqa: PLC0415

            shelf = household(int(seed), procedural=19, real=False)
            for k in range(clutter):
                spec = realise(shelf[int(rng.integers(len(shelf)))])
                angle = rng.uniform(0, 2 * np.pi)
                at = np.array([np.cos(angle), np.sin(angle)]) * rng.uniform(0.2, 0.3)
                b = self.render_scene.create_actor_builder()
                pose = sapien.Pose([*at, 0.0], euler2quat(0, 0, rng.uniform(0, 2 * np.pi)))
                b.add_visual_from_file(spec.meta["mesh"], pose, (1.0, 1.0, 1.0), object_material(spec, rng))
                self._clutter.append(b.build_static(name=f"clutter{k}"))

    def render(self, spec: ObjectSpec | None, placement: Placement, rng: np.random.Generator):
        """(rgb, depth with Kinect noise and dropouts, exact depth) with the object placed, or the bare table.
        A textured object's look (hue, gloss, roughness) varies with `rng`."""
        entity = None
        if spec is not None:
            b = self.render_scene.create_actor_builder()
            pose = sapien.Pose([placement.x, placement.y, 0.0], euler2quat(0, 0, placement.yaw))
            b.add_visual_from_file(str(self._mesh_file(spec)), pose, (1.0, 1.0, 1.0), object_material(spec, rng))
            entity = b.build_static(name="object")
        try:
            frame = self.camera.capture()
            seg = self.camera._camera.get_picture("Segmentation")[..., 1]
        finally:
            if entity is not None:
                self.render_scene.remove_entity(entity)
        on_object = seg == entity.per_scene_id if entity is not None else np.zeros(seg.shape, bool)
        return frame, kinect_noise(frame.depth, on_object, spec, rng, frame.intrinsics.fx)

    # -- physics ----------------------------------------------------------------------------------------
    def _new_physics(self, tilted: bool = False) -> None:
        """A fresh physics scene (ground and gripper) for each trial: PhysX keeps state across steps and
        removed bodies (contact caches, solver order), so a reused scene makes a trial's outcome depend on
        the trials before it; a fresh one makes every trial a function of its grasp alone. `tilted`: the
        gripper with pitch and roll joints too."""
        self.physics = sapien.Scene()
        self.physics.set_timestep(1 / 500)
        self.physics.add_ground(0.0)
        ab = self.physics.create_articulation_builder()
        base = ab.create_link_builder()

        def link(parent, jtype, limits, q):
            lb = ab.create_link_builder(parent)
            lb.set_joint_properties(jtype, limits, sapien.Pose([0, 0, 0], q), sapien.Pose([0, 0, 0], q))
            lb.set_mass_and_inertia(0.5, sapien.Pose(), [1e-3] * 3)
            return lb

        lx = link(base, "prismatic", [[-1, 1]], euler2quat(0, 0, 0))
        ly = link(lx, "prismatic", [[-1, 1]], euler2quat(0, 0, np.pi / 2))
        lz = link(ly, "prismatic", [[0, 1.5]], euler2quat(0, -np.pi / 2, 0))
        palm = link(lz, "revolute", [[-2 * np.pi, 2 * np.pi]], euler2quat(0, -np.pi / 2, 0))  # yaw
        if tilted:
            pitch = link(palm, "revolute", [[-np.pi / 2, np.pi / 2]], euler2quat(0, 0, np.pi / 2))
            palm = link(pitch, "revolute", [[-np.pi, np.pi]], euler2quat(0, 0, 0))  # roll
        palm.add_box_collision(sapien.Pose([0, 0, 2 * FINGER_HALF[2] + 0.01]), [0.02, 0.06, 0.01])
        grip = sapien.physx.PhysxMaterial(1.5, 1.2, 0.0)
        for side in (1, -1):
            f = ab.create_link_builder(palm)
            q = euler2quat(0, 0, side * np.pi / 2)
            f.set_joint_properties(
                "prismatic", [[0, GRIPPER_MAX_OPENING_M / 2]], sapien.Pose([0, 0, 0], q), sapien.Pose([0, 0, 0], q)
            )
            f.add_box_collision(sapien.Pose([0, 0, FINGER_HALF[2]]), FINGER_HALF, grip, density=500)
        self.gripper = ab.build(fix_root_link=True)
        self.joints = self.gripper.get_active_joints()
        for j in self.joints[:-2]:
            j.set_drive_properties(2e4, 2e3)
        for j in self.joints[-2:]:
            j.set_drive_properties(1e3, 1e2)

    def trial(self, spec: ObjectSpec, placement: Placement, grasp: Grasp, closed_m: float = 0.0) -> bool:
        """Whether the gripper, sent to `grasp`, lifts the object 15 cm and still holds it after 1 s. The
        fingers close until their inner faces are `closed_m` apart (a gripper setting's closed width). A
        trial whose object stays on the table while the gripper rises past LEFT_BEHIND_M, or falls back
        onto it, ends there as a failure: it could not rise 15 cm any more (same outcomes; a dataset trial
        takes a quarter less time, as most of them fail)."""
        self._new_physics(tilted=not grasp.top_down)
        b = self.physics.create_actor_builder()
        material = sapien.physx.PhysxMaterial(0.9, 0.7, 0.0)
        for part in spec.parts:
            _add_collision(b, part, _pose(part, placement), material, spec.density)
        obj = b.build(name="object")
        try:
            start_z = float(obj.get_pose().p[2])
            # the plates' inner faces at the rectangle's short edges
            open_half = min(grasp.opening / 2 + FINGER_HALF[1], GRIPPER_MAX_OPENING_M / 2)
            end = np.array([grasp.x, grasp.y, max(grasp.fingertip_z, 0.004)])
            if grasp.top_down:
                palm_yaw = grasp.yaw - np.pi / 2  # the fingers close along the palm's y axis
                target = np.array([grasp.x, grasp.y, 0.35, palm_yaw, open_half, open_half])
            else:
                start = end - APPROACH_START_M * np.asarray(grasp.approach, float) / np.linalg.norm(grasp.approach)
                target = np.array([*start, *grasp.palm_euler(), open_half, open_half])
            fingers = [len(target) - 2, len(target) - 1]
            self.gripper.set_qpos(target.copy())
            for j, v in zip(self.joints, target, strict=True):
                j.set_drive_target(v)
            self._ramp(target, [0, 1, 2], end, 300)
            self._ramp(target, fingers, closed_m / 2 + FINGER_HALF[1] if closed_m > 0 else 0.0, 250)

            def resting() -> bool:  # the object still (or again) lies where it was: risen under 1 cm
                return float(obj.get_pose().p[2]) - start_z < 0.01

            def left_behind(k: int) -> bool:  # past LEFT_BEHIND_M of lift it cannot be brought 15 cm up any more
                return (k + 1) * LIFT_M / LIFT_STEPS > LEFT_BEHIND_M and resting()

            if not self._ramp(
                target, [2], end[2] + LIFT_M, LIFT_STEPS, give_up=left_behind if self.early_exit else None
            ):
                return False
            for k in range(HOLD_STEPS):
                self.physics.step()
                if self.early_exit and k % 10 == 9 and resting():
                    return False  # dropped back on the table
            return float(obj.get_pose().p[2]) - start_z > 0.15
        finally:
            self.physics = None  # the trial's scene goes with it

    def _ramp(self, target: np.ndarray, idx: list[int], to, steps: int, give_up=None) -> bool:
        """Drive the joints `idx` linearly from their targets to `to` (one value or one per joint); False
        as soon as `give_up(step)`, asked every 10 steps, says so."""
        start = target[idx].copy()
        for k in range(steps):
            target[idx] = start + (to - start) * (k + 1) / steps
            for j, v in zip(self.joints, target, strict=True):
                j.set_drive_target(v)
            self.physics.step()
            if give_up is not None and k % 10 == 9 and give_up(k):
                return False
        return True


_TEXTURES: dict[str, np.ndarray] = {}


def object_material(spec: ObjectSpec, rng: np.random.Generator | None = None):
    """The object's render material: its colour, or its texture (`meta["texture"]`); glossy surfaces shine.
    With `rng`, a textured object's hue, saturation, gloss and roughness are drawn for this image."""
    glossy = spec.surface == "glossy"
    if "texture" not in spec.meta:
        return sapien.render.RenderMaterial(base_color=[*spec.color, 1.0], roughness=0.15 if glossy else 0.7,
                                            metallic=0.3 if glossy else 0.0)  # fmt: skip
    import cv2  # noqa: PLC0415

    from dlrobo_sapien.textures import vary  # noqa: PLC0415

    path = spec.meta["texture"]
    if path not in _TEXTURES:
        _TEXTURES[path] = np.ascontiguousarray(cv2.imread(path, cv2.IMREAD_COLOR)[..., ::-1])
    texture = _TEXTURES[path]
    if rng is None:
        roughness, metallic = (0.15, 0.3) if glossy else (0.7, 0.0)
    else:
        texture = vary(texture, rng)
        roughness = rng.uniform(0.05, 0.25) if glossy else rng.uniform(0.45, 0.9)
        metallic = rng.uniform(0.1, 0.4) if glossy else 0.0
    if spec.surface == "dark":
        texture = (texture * 0.3).astype(np.uint8)
    rgba = np.ascontiguousarray(np.dstack([texture, np.full(texture.shape[:2], 255, np.uint8)]))
    material = sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=float(roughness),
                                            metallic=float(metallic))  # fmt: skip
    material.base_color_texture = sapien.render.RenderTexture2D(rgba, "R8G8B8A8Unorm", srgb=False)
    return material


def _direction_quat(direction: np.ndarray) -> np.ndarray:
    """The quaternion turning SAPIEN's light axis (+x) onto `direction`."""
    from transforms3d.quaternions import axangle2quat  # noqa: PLC0415

    d = np.asarray(direction, float) / np.linalg.norm(direction)
    axis = np.cross([1.0, 0.0, 0.0], d)
    if np.linalg.norm(axis) < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0]) if d[0] > 0 else np.array([0.0, 0.0, 0.0, 1.0])
    return axangle2quat(axis, np.arccos(np.clip(d[0], -1, 1)))


def kinect_noise(depth: np.ndarray, on_object: np.ndarray, spec: ObjectSpec | None, rng, focal_px: float) -> np.ndarray:
    """Disparity quantisation (1/8 px steps), noise, missing returns on glossy and dark surfaces and at edges."""
    d = depth.copy()
    valid = np.isfinite(d)
    disparity = focal_px * KINECT_BASELINE_M / np.where(valid, d, 1.0)
    disparity = np.round((disparity + rng.normal(0, 0.05, d.shape)) / KINECT_DISPARITY_STEP) * KINECT_DISPARITY_STEP
    d = np.where(valid, focal_px * KINECT_BASELINE_M / np.maximum(disparity, 1e-3), np.nan).astype(np.float32)
    if spec is not None and spec.surface in ("glossy", "dark"):
        p = 0.35 if spec.surface == "glossy" else 0.7
        import cv2  # noqa: PLC0415

        blobs = cv2.GaussianBlur(rng.random(d.shape).astype(np.float32), (0, 0), 3) > 0.5 + 0.1 * (1 - p)
        d[on_object & blobs] = np.nan
    gy, gx = np.gradient(np.nan_to_num(depth, nan=0.0))
    edges = np.hypot(gx, gy) > 0.02
    d[edges & (rng.random(d.shape) < 0.5)] = np.nan
    return d

"""Outdoor scenes for the aerial robot: trees, buildings, light poles and fences in SAPIEN.

A scene is sampled from a seed as plain data (`OutdoorScene`), then built, rendered from the vehicle's
camera and torn down again in one long-lived SAPIEN scene (each new SAPIEN scene costs seconds of shader
compilation). Labels come from SAPIEN's per-pixel segmentation: a pixel is an obstacle when it shows one
of the foreground obstacles placed 2-10 m ahead of the camera. Distant clutter (tree lines, buildings
and hills 35-90 m away) is background, as in the thesis, where it is what caused false positives.

The sky is drawn where no surface was hit, and distance haze (aerial perspective) is blended in with the
rendered depth, before sensor noise is added.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import sapien
import trimesh
from transforms3d.euler import euler2quat

from dlrobo_sapien import textures
from dlrobo_sapien.scene import look_at, to_sapien

OBSTACLE_CLASSES = ("trees", "buildings", "poles", "fences")
CAMERA_WIDTH, CAMERA_HEIGHT = 320, 240
CAMERA_FOV_X_RAD = np.deg2rad(62.0)


@dataclass
class Part:
    """One visual: a primitive ("box", "sphere") or a unit mesh ("cylinder") with a texture."""

    shape: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]  # box: half sizes; sphere: (r, r, r); cylinder: (r, r, height)
    texture: np.ndarray
    yaw: float = 0.0


@dataclass
class Thing:
    """An object made of parts; `obstacle` marks the foreground obstacles that are labelled."""

    kind: str
    parts: list[Part]
    obstacle: bool


@dataclass
class OutdoorScene:
    obstacle_class: str
    things: list[Thing]
    camera_eye: tuple[float, float, float]
    camera_target: tuple[float, float, float]
    ambient: tuple[float, float, float]
    sun_direction: tuple[float, float, float]
    sun_color: tuple[float, float, float]
    ground_texture: np.ndarray
    sky_top: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    visibility_m: float
    noise_sigma: float
    blur_px: float
    obstacle_distance_m: float
    meta: dict = field(default_factory=dict)


# -- sampling: plain data from a seed ---------------------------------------------------------------
def _tree(rng: np.random.Generator, x: float, y: float, obstacle: bool, autumn: float) -> Thing:
    r = rng.uniform(0.12, 0.35) if obstacle else rng.uniform(0.15, 0.4)
    h = rng.uniform(2.0, 4.5)
    parts = [Part("cylinder", (x, y, 0.0), (r, r, h), textures.bark(rng))]
    for _ in range(int(rng.integers(3, 7))):
        cr = rng.uniform(0.8, 2.0)
        parts.append(
            Part(
                "sphere",
                (x + rng.normal(0, 0.8), y + rng.normal(0, 0.8), h + rng.uniform(-0.3, 1.5)),
                (cr, cr, cr),
                textures.foliage(rng, autumn=autumn),
            )
        )
    return Thing("trees", parts, obstacle)


def _building(rng: np.random.Generator, x: float, y: float, obstacle: bool) -> Thing:
    w, d, h = rng.uniform(8, 22), rng.uniform(6, 12), rng.uniform(6, 18)
    tex = textures.facade(rng, floors=max(2, int(h / 3)), bays=max(2, int(w / 3)))
    return Thing("buildings", [Part("box", (x + d / 2, y, h / 2), (d / 2, w / 2, h / 2), tex)], obstacle)


def _pole(rng: np.random.Generator, x: float, y: float, obstacle: bool) -> Thing:
    r, h = rng.uniform(0.06, 0.13), rng.uniform(4.0, 7.5)
    tex = textures.metal(rng)
    arm = rng.uniform(0.6, 1.4)
    parts = [
        Part("cylinder", (x, y, 0.0), (r, r, h), tex),
        Part("box", (x, y + arm / 2, h), (0.05, arm / 2, 0.05), tex),
        Part("box", (x, y + arm, h - 0.1), (0.15, 0.25, 0.08), textures.metal(rng)),
    ]
    return Thing("poles", parts, obstacle)


def _fence(rng: np.random.Generator, x: float, y: float, obstacle: bool) -> Thing:
    length, height = rng.uniform(6, 16), rng.uniform(1.0, 2.2)
    picket, gap = rng.uniform(0.06, 0.12), rng.uniform(0.02, 0.07)
    painted = bool(rng.random() < 0.5)
    tex = textures.wood(rng, painted=painted)
    yaw = rng.uniform(-0.35, 0.35)
    c, s = np.cos(yaw), np.sin(yaw)
    parts = []
    n = int(length / (picket + gap))
    for k in range(n):
        t = -length / 2 + k * (picket + gap)
        parts.append(Part("box", (x - s * t, y + c * t, height / 2), (0.015, picket / 2, height / 2), tex, yaw))
    for z in (0.25 * height, 0.8 * height):
        parts.append(Part("box", (x + 0.03, y, z), (0.02, length / 2, 0.04), tex, yaw))
    return Thing("fences", parts, obstacle)


def _bush(rng: np.random.Generator, x: float, y: float, autumn: float) -> Thing:
    r = rng.uniform(0.2, 0.45)
    tex = textures.foliage(rng, autumn=autumn)
    parts = [Part("sphere", (x + rng.normal(0, 0.3), y + rng.normal(0, 0.3), 0.0), (r, r, r), tex) for _ in range(3)]
    return Thing("bushes", parts, False)


def _make(kind: str, rng: np.random.Generator, x: float, y: float, obstacle: bool, autumn: float) -> Thing:
    if kind == "trees":
        return _tree(rng, x, y, obstacle, autumn)
    return {"buildings": _building, "poles": _pole, "fences": _fence}[kind](rng, x, y, obstacle)


def sample_scene(rng: np.random.Generator, obstacle_class: str) -> OutdoorScene:
    """A random scene whose foreground obstacles are of `obstacle_class`, 2-10 m from the camera."""
    if obstacle_class not in OBSTACLE_CLASSES:
        raise ValueError(f"unknown obstacle class {obstacle_class!r}; choose from {OBSTACLE_CLASSES}")
    autumn = float(rng.choice([0.0, 0.0, rng.uniform(0.3, 1.0)]))
    distance = float(rng.uniform(2.0, 10.0))
    things: list[Thing] = []
    count = {"trees": rng.integers(1, 4), "poles": rng.integers(1, 3)}.get(obstacle_class, 1)
    for k in range(int(count)):
        x = distance + (0.0 if k == 0 else rng.uniform(0.0, 4.0))
        if obstacle_class == "buildings":
            y = rng.uniform(-4, 4)
        else:
            y = rng.uniform(-0.5, 0.5) * x * 0.6 if k == 0 else rng.uniform(-1, 1) * x * 0.7
        things.append(_make(obstacle_class, rng, x, y, True, autumn))
    for _ in range(int(rng.integers(6, 16))):  # background clutter, not obstacles at this range
        kind = str(rng.choice(["trees", "trees", "buildings", "poles", "fences"]))
        bx, by = rng.uniform(25, 80), rng.uniform(-50, 50)
        things.append(_make(kind, rng, bx, by, False, autumn))
    for _ in range(int(rng.integers(0, 6))):  # low bushes and hedges on the ground: passable, not obstacles
        things.append(_bush(rng, rng.uniform(3, 25), rng.uniform(-12, 12), autumn))
    height = float(rng.uniform(1.2, 3.5))
    yaw, pitch = rng.uniform(-0.2, 0.2), rng.uniform(-0.25, -0.03)
    eye = np.array([0.0, 0.0, height])
    target = eye + np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    sun_el, sun_az = rng.uniform(0.3, 1.3), rng.uniform(0, 2 * np.pi)
    warm = rng.uniform(-0.1, 0.15)
    light = rng.uniform(0.6, 1.4)
    sky = np.array([0.45, 0.62, 0.9]) * rng.uniform(0.7, 1.1)
    if rng.random() < 0.3:  # overcast
        sky = np.array([0.72, 0.74, 0.78]) * rng.uniform(0.8, 1.1)
    return OutdoorScene(
        obstacle_class=obstacle_class,
        things=things,
        camera_eye=tuple(eye),
        camera_target=tuple(target),
        ambient=tuple(np.full(3, rng.uniform(0.25, 0.55))),
        sun_direction=(-np.cos(sun_el) * np.cos(sun_az), -np.cos(sun_el) * np.sin(sun_az), -np.sin(sun_el)),
        sun_color=tuple(light * np.array([1.0 + warm, 1.0, 1.0 - warm])),
        ground_texture=textures.grass(rng, leaves=float(rng.choice([0.0, rng.uniform(0.2, 1.0)]))),
        sky_top=tuple(np.clip(sky, 0, 1)),
        sky_horizon=tuple(np.clip(sky * 0.5 + 0.5, 0, 1)),
        visibility_m=float(rng.uniform(120, 400)),
        noise_sigma=float(rng.uniform(1.5, 5.0)),
        blur_px=float(rng.uniform(0.3, 1.3)),
        obstacle_distance_m=distance,
        meta={"camera_height_m": height, "autumn": autumn, "count": int(count)},
    )


def sample_series(rng: np.random.Generator) -> OutdoorScene:
    """Fig. 4.8's course: a fence across the way 4-6 m ahead, then a light pole 12-15 m ahead near the
    line of flight, in a scene like the dataset's (light, ground, distant clutter); the camera starts below
    the fence's top. Both are labelled obstacles (foreground)."""
    base = sample_scene(rng, "fences")
    fence_x, pole_x = float(rng.uniform(4.0, 6.0)), float(rng.uniform(12.0, 15.0))
    autumn = float(base.meta["autumn"])
    fence = _fence(rng, fence_x, float(rng.uniform(-1.0, 1.0)), True)
    pole = _pole(rng, pole_x, float(rng.uniform(-0.6, 0.6)), True)
    clutter = [t for t in base.things if not t.obstacle and not (0.0 < t.parts[0].position[0] < 20.0)]
    top = max(p.position[2] + p.size[2] for p in fence.parts)
    height = float(max(1.0, top - rng.uniform(0.3, 0.6)))
    pitch = float(rng.uniform(-0.2, -0.05))
    eye = (0.0, 0.0, height)
    target = (float(np.cos(pitch)), 0.0, height + float(np.sin(pitch)))
    meta = {**base.meta, "camera_height_m": height, "autumn": autumn, "count": 2, "course": "fence, pole"}
    return replace(base, obstacle_class="series", things=[fence, pole, *clutter], camera_eye=eye,
                   camera_target=target, obstacle_distance_m=fence_x, meta=meta)  # fmt: skip


# -- building and rendering in SAPIEN -----------------------------------------------------------------
def _write_meshes(folder: Path) -> dict[str, Path]:
    """Unit meshes with texture coordinates (SAPIEN's own cylinder primitive has none)."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=24)
    cyl.apply_translation([0, 0, 0.5])
    v = cyl.vertices
    uv = np.stack([(np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi)) % 1.0, v[:, 2]], axis=1)
    cyl.visual = trimesh.visual.TextureVisuals(uv=uv)
    ground = trimesh.Trimesh(
        vertices=np.array([[-200, -200, 0], [200, -200, 0], [200, 200, 0], [-200, 200, 0]], float),
        faces=np.array([[0, 1, 2], [0, 2, 3]]),
        process=False,
    )
    ground.visual = trimesh.visual.TextureVisuals(uv=ground.vertices[:, :2] / 6.0)  # a 6 m tile
    paths = {"cylinder": folder / "unit_cylinder.obj", "ground": folder / "ground.obj"}
    cyl.export(paths["cylinder"])
    ground.export(paths["ground"])
    return paths


def _material(texture: np.ndarray) -> sapien.render.RenderMaterial:
    rgba = np.concatenate([texture, np.full(texture.shape[:2] + (1,), 255, np.uint8)], axis=2)
    material = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1], roughness=0.9, metallic=0.0)
    material.base_color_texture = sapien.render.RenderTexture2D(
        np.ascontiguousarray(rgba),
        "R8G8B8A8Unorm",
        address_mode="mirror",  # mirrored tiles: no seams
    )
    return material


@dataclass
class OutdoorFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    obstacle: np.ndarray  # (H, W) bool: a foreground obstacle
    depth: np.ndarray  # (H, W) float32 m, NaN for sky


class OutdoorWorld:
    """One SAPIEN scene kept for a whole process; `render(scene)` builds, renders and clears a scene."""

    def __init__(self, width: int = CAMERA_WIDTH, height: int = CAMERA_HEIGHT) -> None:
        from dlrobo_sapien.scene import new_scene  # noqa: PLC0415

        self.scene = new_scene()
        self._tmp = tempfile.TemporaryDirectory(prefix="dlrobo-outdoor-")
        self.meshes = _write_meshes(Path(self._tmp.name))
        fov_y = 2 * np.arctan(np.tan(CAMERA_FOV_X_RAD / 2) * height / width)
        self.camera = self.scene.add_camera("vehicle", width, height, fov_y, 0.1, 400.0)
        self.width, self.height = width, height
        self._lights: list = []

    def _build(self, thing: Thing) -> sapien.Entity:
        builder = self.scene.create_actor_builder()
        for part in thing.parts:
            material = _material(part.texture)
            quat = euler2quat(0, 0, part.yaw)
            if part.shape == "box":
                builder.add_box_visual(sapien.Pose(part.position, quat), list(part.size), material)
            elif part.shape == "sphere":
                builder.add_sphere_visual(sapien.Pose(part.position), float(part.size[0]), material)
            else:
                builder.add_visual_from_file(
                    str(self.meshes["cylinder"]), sapien.Pose(part.position, quat), tuple(part.size), material
                )
        return builder.build_static(name=thing.kind)

    def render(self, spec: OutdoorScene) -> OutdoorFrame:
        entities = []
        try:
            ground = self.scene.create_actor_builder()
            ground.add_visual_from_file(str(self.meshes["ground"]), material=_material(spec.ground_texture))
            entities.append(ground.build_static(name="ground"))
            obstacle_ids = set()
            for thing in spec.things:
                entity = self._build(thing)
                entities.append(entity)
                if thing.obstacle:
                    obstacle_ids.add(entity.per_scene_id)
            self.scene.set_ambient_light(list(spec.ambient))
            self._lights.append(self.scene.add_directional_light(list(spec.sun_direction), list(spec.sun_color)))
            pose = look_at(np.array(spec.camera_eye), np.array(spec.camera_target))
            self.camera.set_entity_pose(to_sapien(pose))
            self.scene.update_render()
            self.camera.take_picture()
            rgba = self.camera.get_picture("Color")
            position = self.camera.get_picture("Position")
            seg = self.camera.get_picture("Segmentation")[..., 1]
        finally:
            for entity in entities:
                self.scene.remove_entity(entity)
            for light in self._lights:
                self.scene.remove_light(light)
            self._lights.clear()
        depth = (-position[..., 2]).astype(np.float32)
        sky = (depth <= 0) | (position[..., 3] >= 1.0)
        depth[sky] = np.nan
        rgb = self._compose(rgba[..., :3], depth, sky, spec)
        obstacle = np.isin(seg, list(obstacle_ids)) & ~sky
        return OutdoorFrame(rgb=rgb, obstacle=obstacle, depth=depth)

    def _compose(self, color: np.ndarray, depth: np.ndarray, sky: np.ndarray, spec: OutdoorScene) -> np.ndarray:
        h = color.shape[0]
        t = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
        sky_rgb = (1 - t) * np.array(spec.sky_top, np.float32) + t * np.array(spec.sky_horizon, np.float32)
        sky_rgb = np.broadcast_to(sky_rgb, color.shape)
        haze = 1.0 - np.exp(-np.nan_to_num(depth, nan=1e4) / spec.visibility_m)[..., None]
        out = np.where(sky[..., None], sky_rgb, (1 - haze) * color + haze * np.array(spec.sky_horizon, np.float32))
        import cv2  # noqa: PLC0415

        out = cv2.GaussianBlur(out.astype(np.float32), (0, 0), spec.blur_px)  # small lens, some defocus
        rng = np.random.default_rng(int(spec.visibility_m * 1000))
        noisy = out * 255.0 + rng.normal(0.0, spec.noise_sigma, out.shape)
        return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)

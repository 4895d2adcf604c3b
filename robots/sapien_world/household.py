"""The household object set of the grasping datasets: real object meshes from installed packages beside
procedural objects with real shapes, every one textured.

Real meshes are read where their package put them (found through importlib.metadata; nothing is copied
into this repository): robosuite's household objects (MJCF assets: OBJ with UVs and a texture each) and
pybullet's pybullet_data (the duck, teddy, mug, lego brick, jenga block and the `random_urdfs` shapes, each
with its URDF's scale and its own convex collision pieces where the package has them). A package that is
not installed is left out with a one-line notice; the set then holds the procedural objects alone.

Procedural objects where no mesh exists: bodies of revolution from profiles (cups, mugs with handles,
bottles, bowls, jars, cans, tape), tools with shaped heads (spatulas, spoons, knives, screwdrivers,
wrenches, markers), boxes and remotes with printed surfaces, and toys. Each has a base-colour texture
(`dlrobo_sapien.textures.object_texture`: labels, stripes, wood, noise, marks, or plain white and pale
surfaces, the hard cases of sec. 2.8) and an exact convex decomposition built with its shape (frustums of
the profile, sectors of a wall), so no mesh decomposition is needed.

An object of the set is an ObjectSpec whose parts are filled in by `realise` the first time it is used:
its visual surface (OBJ with texture coordinates), texture (PNG) and convex pieces are written once into
the user's cache (~/.cache/dlrobo/household/KEY, atomically) and reused by every process after that.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dlrobo_sapien.objects import CATEGORIES, ObjectSpec, Part, _cache_dir, cached_folder, mtl_texture, write_obj

VERSION = 7  # of the recipes below: a change of geometry or texture drawing makes new cache entries
PACKAGES = {  # distribution: (licence, where it says so)
    "robosuite": "MIT (robosuite's LICENSE; the wheel's metadata names none)",
    "pybullet": "zlib (the wheel's classifier: zlib/libpng License)",
}
ROBOSUITE_OBJECTS = {"bottle": "containers", "can": "containers", "milk": "containers", "cereal": "containers",
                     "bread": "others", "lemon": "others"}  # fmt: skip
PYBULLET_OBJECTS = {"duck_vhacd.urdf": ("duck", "toys"), "teddy_vhacd.urdf": ("teddy", "toys"),
                    "objects/mug.urdf": ("mug", "containers"), "lego/lego.urdf": ("lego brick", "toys"),
                    "jenga/jenga.urdf": ("jenga block", "toys")}  # fmt: skip
RANDOM_MESHES = 50  # of pybullet's 1 000 random_urdfs, drawn by the set's seed from the elongated ones:
MIN_ELONGATION = 1.5  # longest over middle side (about one in six; most of them are blobs under 7 cm across)
PROCEDURAL = 228  # procedural objects in the set, templates drawn in proportion to COPIES
RANDOM_SIZE_M = (0.16, 0.26)  # a random_urdfs shape is scaled so its longest side lies in this range ...
GRASP_WIDTH_M = 0.07  # ... and then down, if its narrower side across the table is wider than this
MAX_SIZE_M = 0.30  # a real mesh longer than this is scaled down to it
SURFACES = ("matte", "matte", "matte", "glossy", "dark")


@dataclass(frozen=True)
class Source:
    """One real mesh in an installed package: the visual file, its collision file (None: the visual's
    convex hull, as MuJoCo collides robosuite's meshes), the scale to metres and its texture."""

    package: str
    name: str
    category: str
    visual: Path
    collision: Path | None
    scale: tuple[float, float, float]
    texture: Path | None


def _package_root(distribution: str, folder: str) -> Path | None:
    try:
        root = Path(str(importlib.metadata.distribution(distribution).locate_file(folder)))
    except importlib.metadata.PackageNotFoundError:
        return None
    return root if root.is_dir() else None


def _scale(text: str | None) -> tuple[float, float, float]:
    values = [float(v) for v in (text or "1 1 1").split()]
    return tuple(values * 3)[:3] if len(values) == 1 else tuple(values[:3])  # type: ignore[return-value]


def _urdf_source(urdf: Path, name: str, category: str) -> Source | None:
    """The first link's visual and collision meshes of a pybullet_data URDF."""
    try:
        link = ET.parse(urdf).getroot().find("link")
        visual, collision = link.find("visual/geometry/mesh"), link.find("collision/geometry/mesh")
    except (ET.ParseError, OSError, AttributeError):
        return None
    if visual is None or not (urdf.parent / visual.get("filename", "")).is_file():
        return None
    vis = urdf.parent / visual.get("filename")
    col = urdf.parent / collision.get("filename") if collision is not None else None
    return Source("pybullet", name, category, vis, col if col is not None and col.is_file() else None,
                  _scale(visual.get("scale")), mtl_texture(vis))  # fmt: skip


def _elongation(obj: Path) -> float:
    """Longest over middle side of an OBJ's axis-aligned box (vertex lines only: cheap); 0 if unreadable."""
    try:
        rows = [line.split()[1:4] for line in obj.read_text(errors="replace").splitlines() if line.startswith("v ")]
        v = np.array(rows, float)
    except (OSError, ValueError):
        return 0.0
    v = v[np.isfinite(v).all(axis=1)] if v.ndim == 2 and v.shape[1] == 3 else v[:0]
    if len(v) < 4:
        return 0.0
    side = np.sort(np.ptp(v, axis=0))
    return float(side[2] / max(side[1], 1e-9))


def real_meshes(random_meshes: int = RANDOM_MESHES, seed: int = 0) -> tuple[list[Source], list[str]]:
    """(the real meshes of the installed packages, a one-line notice for each package that is missing)."""
    sources, notices = [], []
    assets = _package_root("robosuite", "robosuite/models/assets/objects")
    if assets is None:
        notices.append("robosuite is not installed: its household meshes are left out of the object set")
    else:
        for name, category in ROBOSUITE_OBJECTS.items():
            obj = assets / "meshes" / f"{name}.obj"
            try:
                mesh = ET.parse(assets / f"{name}.xml").getroot().find("asset/mesh")
            except (ET.ParseError, OSError):
                mesh = None
            if obj.is_file() and mesh is not None:
                sources.append(Source("robosuite", name, category, obj, None, _scale(mesh.get("scale")),
                                      mtl_texture(obj)))  # fmt: skip
    data = _package_root("pybullet", "pybullet_data")
    if data is None:
        notices.append("pybullet is not installed: pybullet_data's meshes are left out of the object set")
    else:
        for rel, (name, category) in PYBULLET_OBJECTS.items():
            found = _urdf_source(data / rel, name, category)
            if found is not None:
                sources.append(found)
        shapes = sorted(p for p in (data / "random_urdfs").glob("*/*.urdf"))
        picked = []
        for k in np.random.default_rng([seed, 35]).permutation(len(shapes)):
            if len(picked) >= random_meshes:
                break
            found = _urdf_source(shapes[k], f"random shape {shapes[k].stem}", "others")
            if found is not None and _elongation(found.visual) >= MIN_ELONGATION:
                picked.append((k, found))
        sources += [found for _, found in sorted(picked, key=lambda t: t[0])]
    return sources, notices


def household(seed: int = 0, procedural: int = PROCEDURAL, random_meshes: int = RANDOM_MESHES,
              notify=None, real: bool = True) -> list[ObjectSpec]:  # fmt: skip
    """The set: the installed real meshes (none unless `real`), then `procedural` procedural objects drawn
    from `seed` (the same seed, the same objects). Parts are filled in by `realise` on first use. `notify`
    gets each notice."""
    sources, notices = real_meshes(random_meshes, seed) if real else ([], [])
    for line in notices:
        if notify is not None:
            notify(line)
    out = []
    rng = np.random.default_rng([seed, 2026])
    for src in sources:
        surface = "matte" if src.texture is not None else str(rng.choice(SURFACES))
        out.append(ObjectSpec(len(out), src.category, src.name, (), (0.8, 0.8, 0.8), surface,
                              meta={"source": src, "seed": int(rng.integers(2**31))}))  # fmt: skip
    names = _template_order()
    for k in range(procedural):
        category, name = names[k % len(names)]
        out.append(ObjectSpec(len(out), category, name, (), (0.8, 0.8, 0.8), str(rng.choice(SURFACES)),
                              meta={"template": name, "seed": int(rng.integers(2**31))}))  # fmt: skip
    return out


# -- meshes with texture coordinates ------------------------------------------------------------------------
@dataclass
class Shape:
    """A procedural object under construction: visual pieces (trimesh) with their UV mapping, convex
    collision pieces (point sets), the texture kind."""

    pieces: list
    hulls: list
    texture: str


def _corner_uv(mesh, mode: str) -> np.ndarray:
    """(faces, 3, 2) texture coordinates: "cylinder" wraps the texture once round the z axis over the full
    height (labels round bottles), "box" projects each face along its dominant normal axis, one texture
    repeat per 12 cm (flat and boxy things). Texture addressing repeats, so a face across the cylinder's seam
    is given continuous coordinates past 1."""
    corners = mesh.vertices[mesh.faces]  # (F, 3, 3)
    if mode == "cylinder":
        centre = (mesh.bounds[0] + mesh.bounds[1]) / 2
        u = (np.arctan2(corners[..., 1] - centre[1], corners[..., 0] - centre[0]) / (2 * np.pi)) % 1.0
        wrap = u.max(axis=1) - u.min(axis=1) > 0.5
        u[wrap] = np.where(u[wrap] < 0.5, u[wrap] + 1.0, u[wrap])
        low, high = mesh.bounds[0][2], mesh.bounds[1][2]
        v = (corners[..., 2] - low) / max(high - low, 1e-6)
        return np.stack([u, v], axis=-1)
    axis = np.abs(mesh.face_normals).argmax(axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # the two coordinates across the dominant axis
    uv = np.take_along_axis(corners, keep[:, None, :], axis=2) / 0.12
    return uv


def _revolved(profile, sections: int = 40):
    """A closed body of revolution round z from a profile [(radius, z), ...] running from the axis at the
    bottom to the axis at the top."""
    import trimesh  # noqa: PLC0415

    mesh = trimesh.creation.revolve(np.asarray(profile, float), sections=sections)
    mesh.merge_vertices()
    mesh.fix_normals()
    return mesh


def _ring(r: float, z: float, n: int = 24, start: float = 0.0, stop: float = 2 * np.pi) -> np.ndarray:
    a = np.linspace(start, stop, n)
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], axis=1)


def _solid_hulls(outer) -> list[np.ndarray]:
    """Convex frustums between consecutive profile points of a solid body: an exact decomposition of a
    profile whose radius changes monotonically between points."""
    return [np.concatenate([_ring(max(r0, 1e-3), z0), _ring(max(r1, 1e-3), z1)])
            for (r0, z0), (r1, z1) in zip(outer[:-1], outer[1:], strict=True) if z1 > z0 + 1e-5]  # fmt: skip


def _wall_hulls(radius: float, thickness: float, z0: float, z1: float, sectors: int = 10,
                flare: float = 0.0) -> list[np.ndarray]:  # fmt: skip
    """A thin wall of revolution (radius at z0, radius + flare at z1) as `sectors` convex pieces."""
    out = []
    for k in range(sectors):
        a0, a1 = 2 * np.pi * k / sectors, 2 * np.pi * (k + 1) / sectors
        pts = [_ring(r, z, 4, a0, a1) for r, z in ((radius - thickness, z0), (radius, z0),
                                                  (radius + flare - thickness, z1), (radius + flare, z1))]  # fmt: skip
        out.append(np.concatenate(pts))
    return out


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _vessel(rng, name: str) -> Shape:
    """Cups, mugs, bowls and jars: an open wall of revolution on a floor; a mug has a handle."""
    import trimesh  # noqa: PLC0415

    if name == "bowl":
        r0, h, flare = _u(rng, 0.04, 0.055), _u(rng, 0.045, 0.065), _u(rng, 0.025, 0.04)
    elif name == "jar":
        r0, h, flare = _u(rng, 0.03, 0.04), _u(rng, 0.07, 0.12), 0.0
    else:  # cup, mug
        r0, h, flare = _u(rng, 0.03, 0.04), _u(rng, 0.07, 0.11), _u(rng, 0.0, 0.01) if name == "cup" else 0.0
    t = 0.004
    profile = [(0.0, 0.0), (r0, 0.0), (r0 + flare, h), (r0 + flare - t, h), (r0 - t, t), (0.0, t)]
    pieces = [(_revolved(profile), "cylinder")]
    hulls = [np.concatenate([_ring(r0, 0.0), _ring(r0, t)])] + _wall_hulls(r0, t, t, h, flare=flare)
    if name == "mug":  # a handle: a half torus standing on the side
        rr, tube = _u(rng, 0.018, 0.028), _u(rng, 0.004, 0.007)
        torus = trimesh.creation.torus(rr, tube, major_sections=24, minor_sections=10)
        turn = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
        turn[:3, 3] = [r0 + rr * 0.4, 0.0, h * 0.55]
        torus.apply_transform(turn)
        pieces.append((torus, "cylinder"))
        for a0 in np.linspace(-np.pi / 2, np.pi / 2, 4)[:-1]:  # its outer half as three pieces
            a = np.linspace(a0, a0 + np.pi / 3, 4)
            ring = np.stack([r0 + rr * 0.4 + rr * np.cos(a), np.zeros_like(a), h * 0.55 + rr * np.sin(a)], 1)
            corners = np.array([[tube, tube, 0], [-tube, -tube, 0], [tube, -tube, 0], [-tube, tube, 0]])
            hulls.append(np.concatenate([ring + d for d in corners]))
    return Shape(pieces, hulls, str(rng.choice(["label", "stripes", "marks", "plain", "noise"])))


def _solid(rng, name: str) -> Shape:
    """Bottles, cans and tapered cylinders: solid bodies of revolution."""
    if name == "bottle":
        lying = rng.random() < 0.5  # as a bottle or a can often is on a table; standing ones under 16 cm
        r, h, neck = _u(rng, 0.025, 0.035), _u(rng, 0.18, 0.28) if lying else _u(rng, 0.12, 0.16), _u(rng, 0.008, 0.013)
        shoulder = h * _u(rng, 0.6, 0.75)
        outer = [(0.0, 0.0), (r, 0.0), (r, shoulder), (neck, shoulder + 0.025), (neck, h), (0.0, h)]
    else:  # can, standing
        lying = rng.random() < 0.5
        r, h = _u(rng, 0.025, 0.037), _u(rng, 0.06, 0.13)
        outer = [(0.0, 0.0), (r * 0.92, 0.0), (r, 0.006), (r, h - 0.006), (r * 0.92, h), (0.0, h)]
    hulls = _solid_hulls(outer[1:-1])
    mesh = _revolved(outer)
    if lying:
        import trimesh  # noqa: PLC0415

        turn = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
        mesh.apply_transform(turn)
        hulls = [h @ turn[:3, :3].T for h in hulls]
    return Shape([(mesh, "cylinder")], hulls, str(rng.choice(["label", "label", "stripes", "plain"])))


def _prism(polygon, z0: float, z1: float):
    """A convex polygon [(x, y), ...] extruded from z0 to z1: (mesh, hull points)."""
    import trimesh  # noqa: PLC0415

    pts = np.asarray(polygon, float)
    pts = np.concatenate([np.c_[pts, np.full(len(pts), z0)], np.c_[pts, np.full(len(pts), z1)]])
    return trimesh.Trimesh(pts).convex_hull, pts


def _handle(rng, length: float, r: float):
    """A tool handle lying along x from 0 to `length`, radius `r`, resting on the table."""
    import trimesh  # noqa: PLC0415

    profile = [(0.0, 0.0), (r * 0.8, 0.0), (r, 0.01), (r, length - 0.01), (r * 0.85, length), (0.0, length)]
    mesh = _revolved(profile, 20)
    m = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    m[:3, 3] = [0.0, 0.0, r]
    mesh.apply_transform(m)
    hulls = [h @ m[:3, :3].T + m[:3, 3] for h in _solid_hulls(profile[1:-1])]
    return mesh, hulls


def _tool(rng, name: str) -> Shape:
    """Handles with shaped heads, all lying on the table along x."""
    import trimesh  # noqa: PLC0415

    length, r = _u(rng, 0.12, 0.18), _u(rng, 0.008, 0.014)
    handle, hulls = _handle(rng, length, r)
    pieces = [(handle, "box")]
    x = length
    if name == "spatula":  # a flat blade with rounded corners
        w, d = _u(rng, 0.04, 0.06), _u(rng, 0.07, 0.10)
        a = np.linspace(-np.pi / 2, np.pi / 2, 9)
        poly = [(x, -w * 0.4), (x + d - w / 2, -w)] + [(x + d - w / 2 + w / 2 * np.cos(t), w * np.sin(t)) for t in a]
        poly += [(x, w * 0.4)]
        mesh, pts = _prism(poly, 0.0, 0.004)
    elif name == "knife":  # a flat blade tapering to its point
        d, w = _u(rng, 0.10, 0.15), _u(rng, 0.015, 0.028)
        mesh, pts = _prism([(x, -w / 2), (x + 0.8 * d, -w / 2), (x + d, 0.15 * w), (x, w / 2)], 0.0, 0.002)
    elif name == "spoon":  # a shallow elliptical bowl
        rr = _u(rng, 0.02, 0.03)
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale([rr * 1.4, rr, rr * 0.35])
        mesh.apply_translation([x + rr * 1.3, 0.0, rr * 0.35])
        pts = mesh.vertices.copy()
    elif name == "screwdriver":  # a thin shaft and tip
        sl = _u(rng, 0.06, 0.12)
        mesh = trimesh.creation.cylinder(radius=0.003, height=sl, sections=12)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        mesh.apply_translation([x + sl / 2, 0.0, r])
        pts = mesh.vertices.copy()
    elif name == "wrench":  # a flat bar ending in an open jaw (two convex prongs)
        w, d = _u(rng, 0.012, 0.018), _u(rng, 0.025, 0.035)
        meshes = []
        for side in (-1, 1):
            m, p = _prism([(x, side * w * 0.3), (x + d, side * w * 0.6), (x + d, side * (w * 0.6 + 0.009)),
                           (x, side * (w * 0.3 + 0.012))][:: side], 0.0, 0.006)  # fmt: skip
            meshes.append(m)
            hulls.append(p)
        mesh = trimesh.util.concatenate(meshes)
        pts = None
    else:  # marker: a cap on the handle's end
        mesh = trimesh.creation.cylinder(radius=r * 1.1, height=0.03, sections=20)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        mesh.apply_translation([x - 0.015, 0.0, r * 1.1])
        pts = mesh.vertices.copy()
    pieces.append((mesh, "box"))
    if pts is not None:
        hulls.append(pts)
    return Shape(pieces, hulls, str(rng.choice(["wood", "stripes", "noise", "plain", "marks"])))


def _boxy(rng, name: str) -> Shape:
    """Boxes with printed sides, remotes with buttons, a roll of tape, sunglasses."""
    import trimesh  # noqa: PLC0415

    if name == "tape":
        r, w = _u(rng, 0.04, 0.06), _u(rng, 0.015, 0.03)
        ring = trimesh.creation.annulus(r_min=r - 0.012, r_max=r, height=w, sections=40)
        ring.apply_translation([0.0, 0.0, w / 2])
        return Shape([(ring, "cylinder")], _wall_hulls(r, 0.012, 0.0, w, sectors=12), "stripes")
    if name == "sunglasses":
        w = _u(rng, 0.03, 0.037)
        pieces, hulls = [], []
        for cx in (w + 0.006, -w - 0.006):  # folded: the temples under the lenses make them 1.2 cm thick
            lens = trimesh.creation.cylinder(radius=w * 0.8, height=0.012, sections=24)
            lens.apply_scale([1.0, 0.75, 1.0])
            lens.apply_translation([cx, 0.0, 0.006])
            pieces.append((lens, "box"))
            hulls.append(lens.vertices.copy())
        bridge = trimesh.creation.box(extents=[0.016, 0.005, 0.008])
        bridge.apply_translation([0.0, 0.01, 0.008])
        pieces.append((bridge, "box"))
        hulls.append(bridge.vertices.copy())
        return Shape(pieces, hulls, "plain" if rng.random() < 0.3 else "noise")
    if name == "remote":
        ext = [_u(rng, 0.17, 0.23), _u(rng, 0.04, 0.055), _u(rng, 0.015, 0.025)]
        kind = "marks"
    else:  # a box: tea, crackers, a phone's
        ext = [_u(rng, 0.14, 0.26), _u(rng, 0.035, 0.065), _u(rng, 0.03, 0.10)]
        kind = str(rng.choice(["label", "label", "stripes", "plain", "marks"]))
    mesh = trimesh.creation.box(extents=ext)
    mesh.apply_translation([0.0, 0.0, ext[2] / 2])
    return Shape([(mesh, "box")], [mesh.vertices.copy()], kind)


def _toy(rng, name: str) -> Shape:
    import trimesh  # noqa: PLC0415

    if name == "ball":
        r = _u(rng, 0.03, 0.038)
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=r)
        mesh.apply_translation([0.0, 0.0, r])
        return Shape([(mesh, "cylinder")], [mesh.vertices.copy()], str(rng.choice(["stripes", "marks", "noise"])))
    if name == "block":
        s = _u(rng, 0.015, 0.03)
        ext = [s * 2, s * _u(rng, 3.0, 6.0), s * 2]
        mesh = trimesh.creation.box(extents=ext)
        mesh.apply_translation([0.0, 0.0, ext[2] / 2])
        return Shape([(mesh, "box")], [mesh.vertices.copy()], str(rng.choice(["wood", "marks", "plain"])))
    # "figure": a body and a head, as a rubber duck or a doll
    r = _u(rng, 0.03, 0.045)
    body = trimesh.creation.icosphere(subdivisions=3, radius=r)
    body.apply_scale([1.3, 1.0, 0.9])
    body.apply_translation([0.0, 0.0, r * 0.9])
    head = trimesh.creation.icosphere(subdivisions=3, radius=r * 0.6)
    head.apply_translation([r * 0.7, 0.0, r * 1.9])
    return Shape([(body, "cylinder"), (head, "cylinder")], [body.vertices.copy(), head.vertices.copy()],
                 str(rng.choice(["noise", "marks", "plain"])))  # fmt: skip


TEMPLATES = {
    "kitchen tools": ("spatula", "spoon", "knife"),
    "lab tools": ("screwdriver", "wrench", "marker"),
    "containers": ("cup", "mug", "bowl", "jar", "bottle", "can", "box"),
    "toys": ("ball", "block", "figure"),
    "others": ("remote", "tape", "sunglasses"),
}
# Copies of each template in 228: long things (tools, lying bottles, boxes, remotes) more often than compact
# ones (balls, figures, tape), as on Cornell's table, whose objects span 150-250 px of the frame.
COPIES = {"spatula": 16, "spoon": 16, "knife": 16, "screwdriver": 16, "wrench": 16, "marker": 16, "bottle": 20,
          "box": 20, "remote": 14, "cup": 8, "mug": 10, "bowl": 8, "jar": 8, "can": 10, "ball": 4, "block": 10,
          "figure": 4, "tape": 6, "sunglasses": 10}  # fmt: skip


def _template_order() -> list[tuple[str, str]]:
    """(category, template) of COPIES, interleaved so that any first k hold each template in proportion."""
    names = [(c, n) for c in CATEGORIES for n in TEMPLATES[c]]
    slots = [((i + 0.5) / COPIES[n], j) for j, (_, n) in enumerate(names) for i in range(COPIES[n])]
    return [names[j] for _, j in sorted(slots)]


_BUILDERS = {"cup": _vessel, "mug": _vessel, "bowl": _vessel, "jar": _vessel, "bottle": _solid, "can": _solid,
             "box": _boxy, "remote": _boxy, "tape": _boxy, "sunglasses": _boxy, "ball": _toy, "block": _toy,
             "figure": _toy, "spatula": _tool, "spoon": _tool, "knife": _tool, "screwdriver": _tool,
             "wrench": _tool, "marker": _tool}  # fmt: skip


# -- realising an object into the cache --------------------------------------------------------------------
def _key(spec: ObjectSpec) -> str:
    if "source" in spec.meta:
        src: Source = spec.meta["source"]
        stat = src.visual.stat()
        what = (src.package, str(src.visual), stat.st_size, src.scale, str(src.collision), spec.meta["seed"])
    else:
        what = (spec.meta["template"], spec.meta["seed"])
    return hashlib.sha256(repr((VERSION, what)).encode()).hexdigest()[:16]


def _rest(hulls: list[np.ndarray], keep_upright: bool) -> np.ndarray:
    """The 4x4 transform that centres an object on the origin, resting on z = 0. A real mesh (not
    `keep_upright`) is first laid on a stable face (trimesh's stable poses of its convex hull): of those
    with probability >= 0.05, the one that turns it least from how its package authored it (robosuite's
    and pybullet's meshes are mostly modelled standing as they are used)."""
    import trimesh  # noqa: PLC0415

    hull = trimesh.Trimesh(np.concatenate(hulls)).convex_hull
    best = np.eye(4)
    if not keep_upright:
        poses, prob = trimesh.poses.compute_stable_poses(hull)
        likely = [pose for pose, p in zip(poses, prob, strict=True) if p >= 0.05] or list(poses[:1])
        best = max(likely, key=lambda pose: float(np.trace(pose[:3, :3])))  # the smallest rotation
    v = trimesh.transform_points(hull.vertices, best)
    low, high = v.min(axis=0), v.max(axis=0)
    best = best.copy()
    best[:3, 3] -= [(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]]
    return best


def _touching(pieces: list) -> list:
    """The largest group (by hull volume) of pieces whose bounding boxes touch within 1 mm: some of
    pybullet's random shapes hold pieces that float apart from the rest, which no rigid object does."""
    from scipy.sparse.csgraph import connected_components  # noqa: PLC0415

    low = np.array([p.bounds[0] for p in pieces])
    high = np.array([p.bounds[1] for p in pieces])
    touch = np.all((low[:, None] <= high[None] + 1e-3) & (low[None] <= high[:, None] + 1e-3), axis=2)
    _, group = connected_components(touch, directed=False)
    volume = np.bincount(group, weights=[float(p.convex_hull.volume) for p in pieces])
    return [p for p, g in zip(pieces, group, strict=True) if g == int(np.argmax(volume))]


def _real(spec: ObjectSpec, rng) -> tuple[object, np.ndarray | None, list[np.ndarray], np.ndarray]:
    """(visual mesh in metres on its resting face, its per-vertex UVs or None, convex pieces, texture)."""
    import cv2  # noqa: PLC0415
    import trimesh  # noqa: PLC0415

    from dlrobo_sapien.textures import object_texture  # noqa: PLC0415

    src: Source = spec.meta["source"]
    visual = trimesh.load(src.visual, force="mesh", process=False)
    uv = getattr(visual.visual, "uv", None)
    uv = np.asarray(uv, float) if uv is not None and len(uv) == len(visual.vertices) else None
    visual.apply_scale(src.scale)
    if src.collision is not None:
        col = trimesh.load(src.collision, force="mesh")
        col.apply_scale(src.scale)
        pieces = [p for p in col.split(only_watertight=False) if len(p.vertices) >= 4]
        if src.collision == src.visual:  # a shape made of its collision pieces: drop the ones floating apart
            pieces = _touching(pieces)
            visual = trimesh.util.concatenate(pieces)
            uv = None
        hulls = [p.convex_hull.vertices for p in pieces]
    else:
        hulls = [visual.convex_hull.vertices]
    size = np.ptp(np.concatenate(hulls), axis=0)
    factor = 1.0
    if src.name.startswith("random shape"):  # a size drawn for it, its proportions kept
        factor = _u(rng, *RANDOM_SIZE_M) / max(float(size.max()), 1e-6)
    factor = min(factor, MAX_SIZE_M / max(float(size.max()), 1e-6))
    hulls = [h * factor for h in hulls]
    visual.apply_scale(factor)
    pose = _rest(hulls, keep_upright=False)
    visual.apply_transform(pose)
    hulls = [trimesh.transform_points(h, pose) for h in hulls]
    across = float(np.ptp(np.concatenate(hulls)[:, :2], axis=0).min())
    if src.name.startswith("random shape") and across > GRASP_WIDTH_M:  # about the origin: it stays centred
        shrink = GRASP_WIDTH_M / across
        hulls = [h * shrink for h in hulls]
        visual.apply_scale(shrink)
    texture = None if src.texture is None else cv2.imread(str(src.texture), cv2.IMREAD_COLOR)
    if texture is not None:
        texture = np.ascontiguousarray(texture[..., ::-1])
    if texture is None or uv is None:
        texture, uv = object_texture(str(rng.choice(["noise", "marks", "stripes", "plain", "wood"])), rng), None
    elif max(texture.shape[:2]) > 512:
        texture = cv2.resize(texture, (512, 512), interpolation=cv2.INTER_AREA)
    return visual, uv, hulls, texture


def realise(spec: ObjectSpec) -> ObjectSpec:
    """`spec` with its parts: convex pieces, `meta["mesh"]` (the visual OBJ) and `meta["texture"]` (PNG),
    written into the cache once (atomically) and reused."""
    if spec.parts or ("template" not in spec.meta and "source" not in spec.meta):
        return spec
    import trimesh  # noqa: PLC0415

    from dlrobo.frames import encode_png  # noqa: PLC0415
    from dlrobo_sapien.textures import object_texture  # noqa: PLC0415

    def fill(scratch: Path) -> None:
        rng = np.random.default_rng(spec.meta["seed"])
        if "source" in spec.meta:
            visual, uv, hulls, texture = _real(spec, rng)
            write_obj(scratch / "surface.obj", visual, uv if uv is not None else _corner_uv(visual, "box"))
        else:
            shape = _BUILDERS[spec.meta["template"]](rng, spec.meta["template"])
            pose = _rest(shape.hulls, keep_upright=True)
            meshes, uvs = [], []
            for mesh, mode in shape.pieces:
                mesh = mesh.copy()
                mesh.apply_transform(pose)
                meshes.append(mesh)
                uvs.append(_corner_uv(mesh, mode))
            visual = trimesh.util.concatenate(meshes)
            hulls = [trimesh.transform_points(h, pose) for h in shape.hulls]
            write_obj(scratch / "surface.obj", visual, np.concatenate(uvs))
            texture = object_texture(shape.texture, rng)
        (scratch / "texture.png").write_bytes(encode_png(np.ascontiguousarray(texture[..., ::-1])))
        for k, points in enumerate(hulls):
            trimesh.Trimesh(points).convex_hull.export(scratch / f"hull_{k:02d}.obj")

    folder = cached_folder(_cache_dir().parent / "household" / _key(spec), fill)
    parts = tuple(Part("convex", (), (0.0, 0.0, 0.0), mesh_file=str(h)) for h in sorted(folder.glob("hull_*.obj")))
    meta = {**spec.meta, "mesh": str(folder / "surface.obj"), "texture": str(folder / "texture.png")}
    return replace(spec, parts=parts, meta=meta)

"""A procedural library of graspable household objects, built from primitives (thesis sec. 2.6.1's
categories: kitchen tools, lab tools, containers, toys, others).

An object is plain data: a list of parts (box, sphere, capsule, cylinder) with sizes in metres, poses in
the object frame (z up, resting on z = 0), a colour and a surface (matte, glossy or dark: the latter two
lose Kinect returns). `library(seed)` gives a fixed list of at least 280 objects; the same seed, the same
objects.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError

CATEGORIES = ("kitchen tools", "lab tools", "containers", "toys", "others")


@dataclass(frozen=True)
class Part:
    # "box" (half sizes), "sphere" (r), "capsule" (r, half length along x), "cylinder" (r, half length along x),
    # "convex" (a convex piece of a user's mesh: `mesh_file`)
    shape: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw
    mesh_file: str = ""


@dataclass(frozen=True)
class ObjectSpec:
    object_id: int
    category: str
    name: str
    parts: tuple[Part, ...]
    color: tuple[float, float, float]
    surface: str = "matte"  # "matte", "glossy" or "dark"
    density: float = 400.0
    meta: dict = field(default_factory=dict)


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _handle_tool(rng, name, head):
    length, r = _u(rng, 0.10, 0.16), _u(rng, 0.008, 0.014)
    parts = [Part("capsule", (r, length / 2), (0.0, 0.0, r))]
    if head == "flat":
        hx, hy = _u(rng, 0.03, 0.05), _u(rng, 0.025, 0.04)
        parts.append(Part("box", (hx, hy, 0.004), (length / 2 + hx, 0.0, 0.004)))
    elif head == "bowl":
        rr = _u(rng, 0.018, 0.028)
        parts.append(Part("sphere", (rr,), (length / 2 + rr, 0.0, rr)))
    elif head == "blade":
        bx = _u(rng, 0.05, 0.09)
        parts.append(Part("box", (bx, 0.012, 0.002), (length / 2 + bx, 0.0, 0.012)))
    elif head == "shaft":
        sl = _u(rng, 0.05, 0.10)
        parts.append(Part("cylinder", (0.003, sl / 2), (length / 2 + sl / 2, 0.0, r)))
    return parts


def _container(rng, name):
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.06, 0.14)
    parts = [Part("cylinder", (r, h / 2), (0.0, 0.0, h / 2), (0.0, -np.pi / 2, 0.0))]
    if name == "mug":
        parts.append(Part("box", (0.006, 0.012, h * 0.3), (r + 0.012, 0.0, h / 2)))
    if name == "bottle":
        parts.append(Part("cylinder", (r * 0.4, 0.02), (0.0, 0.0, h + 0.02), (0.0, -np.pi / 2, 0.0)))
    if name == "box":
        bx, by, bz = _u(rng, 0.03, 0.08), _u(rng, 0.02, 0.05), _u(rng, 0.02, 0.06)
        parts = [Part("box", (bx, by, bz), (0.0, 0.0, bz))]
    if name == "lying can":
        parts = [Part("cylinder", (r, h / 2), (0.0, 0.0, r))]
    return parts


def _toy(rng, name):
    if name == "ball":
        r = _u(rng, 0.025, 0.04)
        return [Part("sphere", (r,), (0.0, 0.0, r))]
    if name == "duck":
        r = _u(rng, 0.025, 0.035)
        return [Part("sphere", (r,), (0.0, 0.0, r)), Part("sphere", (r * 0.6,), (r * 0.7, 0.0, r * 1.8))]
    if name == "block":
        s = _u(rng, 0.015, 0.03)
        return [Part("box", (s, s * _u(rng, 1.0, 2.5), s), (0.0, 0.0, s))]
    s = _u(rng, 0.012, 0.02)  # "dumbbell"
    return [
        Part("capsule", (s * 0.5, 0.04), (0.0, 0.0, s)),
        Part("sphere", (s,), (0.045, 0.0, s)),
        Part("sphere", (s,), (-0.045, 0.0, s)),
    ]


def _other(rng, name):
    if name == "remote":
        return [Part("box", (_u(rng, 0.06, 0.09), _u(rng, 0.02, 0.03), 0.01), (0.0, 0.0, 0.01))]
    if name == "sunglasses":
        w = _u(rng, 0.025, 0.032)
        return [
            Part("box", (w, 0.018, 0.004), (w + 0.006, 0.0, 0.004)),
            Part("box", (w, 0.018, 0.004), (-w - 0.006, 0.0, 0.004)),
            Part("box", (0.008, 0.003, 0.003), (0.0, 0.012, 0.006)),
        ]
    if name == "tape":
        r = _u(rng, 0.03, 0.045)
        return [Part("cylinder", (r, 0.012), (0.0, 0.0, 0.012), (0.0, -np.pi / 2, 0.0))]
    return [Part("box", (_u(rng, 0.04, 0.1), _u(rng, 0.005, 0.02), _u(rng, 0.005, 0.02)), (0.0, 0.0, 0.02))]  # "bar"


TEMPLATES = {
    "kitchen tools": [("spatula", "flat"), ("spoon", "bowl"), ("knife", "blade")],
    "lab tools": [("screwdriver", "shaft"), ("marker", None), ("wrench", "flat")],
    "containers": [("cup", None), ("mug", None), ("bottle", None), ("box", None), ("lying can", None)],
    "toys": [("ball", None), ("duck", None), ("block", None), ("dumbbell", None)],
    "others": [("remote", None), ("sunglasses", None), ("tape", None), ("bar", None)],
}


def _parts(rng, category, name, head):
    if category in ("kitchen tools", "lab tools"):
        return _handle_tool(rng, name, head)
    return {"containers": _container, "toys": _toy, "others": _other}[category](rng, name)


def library(seed: int = 0, per_template: int = 18) -> list[ObjectSpec]:
    """The fixed object library: every template drawn `per_template` times (19 templates x 18 = 342)."""
    rng = np.random.default_rng([seed, 2024])
    out = []
    for category in CATEGORIES:
        for name, head in TEMPLATES[category]:
            for _ in range(per_template):
                surface = str(rng.choice(["matte", "matte", "matte", "glossy", "dark"]))
                color = tuple(
                    float(c) for c in (rng.uniform(0.05, 0.25, 3) if surface == "dark" else rng.uniform(0.2, 0.95, 3))
                )
                out.append(
                    ObjectSpec(len(out), category, name, tuple(_parts(rng, category, name, head)), color, surface)
                )
    return out


def mesh(spec: ObjectSpec):
    """The object's surface as one trimesh mesh (object frame, z up), used for its appearance."""
    import trimesh  # noqa: PLC0415
    from transforms3d.euler import euler2mat  # noqa: PLC0415

    if "mesh" in spec.meta:  # a user's mesh, normalised by load_mesh_objects
        return trimesh.load(spec.meta["mesh"], force="mesh")

    along_x = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])  # trimesh's z axis -> SAPIEN's x
    pieces = []
    for part in spec.parts:
        if part.shape == "box":
            piece = trimesh.creation.box(extents=[2 * s for s in part.size])
        elif part.shape == "sphere":
            piece = trimesh.creation.icosphere(subdivisions=3, radius=part.size[0])
        elif part.shape == "capsule":
            piece = trimesh.creation.capsule(height=2 * part.size[1], radius=part.size[0])
            piece.apply_transform(along_x)
        else:
            piece = trimesh.creation.cylinder(radius=part.size[0], height=2 * part.size[1], sections=32)
            piece.apply_transform(along_x)
        pose = np.eye(4)
        pose[:3, :3] = euler2mat(*part.euler)
        pose[:3, 3] = part.position
        piece.apply_transform(pose)
        pieces.append(piece)
    return trimesh.util.concatenate(pieces)


def surface_file(spec: ObjectSpec, folder: str | Path) -> Path:
    """The object's surface as an OBJ file: a user's normalised mesh, or the library object's trimesh surface
    written once into `folder` (a process's scratch directory)."""
    if "mesh" in spec.meta:
        return Path(spec.meta["mesh"])
    path = Path(folder) / f"object_{spec.object_id:04d}.obj"
    if not path.exists():
        mesh(spec).export(path)
    return path


# -- files: OBJ surfaces with texture coordinates, their materials' textures ----------------------------
def mtl_texture(obj: Path) -> Path | None:
    """The diffuse map (map_Kd) of an OBJ's material library, if it names one that exists."""
    try:
        text = obj.read_text(errors="replace")
    except OSError:
        return None
    lib = re.search(r"^mtllib\s+(.+)$", text, re.M)
    if lib is None or not (obj.parent / lib.group(1).strip()).is_file():
        return None
    mtl = obj.parent / lib.group(1).strip()
    found = re.search(r"^\s*map_Kd\s+(.+)$", mtl.read_text(errors="replace"), re.M)
    if found is None:
        return None
    path = (mtl.parent / found.group(1).strip()).resolve()
    return path if path.is_file() else None


def write_obj(path: Path, mesh, uv: np.ndarray | None) -> None:
    """An OBJ with smooth vertex normals and, with `uv` ((F, 3, 2) per corner or (V, 2) per vertex), texture
    coordinates as given (OBJ's v runs up from the image's bottom row)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in mesh.vertex_normals]
    faces = mesh.faces + 1
    if uv is None:
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in faces]
    else:
        per_vertex = uv.ndim == 2
        coords = uv if per_vertex else uv.reshape(-1, 2)
        lines += [f"vt {s:.5f} {t:.5f}" for s, t in coords]
        for k, (a, b, c) in enumerate(faces):
            ta, tb, tc = (a, b, c) if per_vertex else (3 * k + 1, 3 * k + 2, 3 * k + 3)
            lines.append(f"f {a}/{ta}/{a} {b}/{tb}/{b} {c}/{tc}/{c}")
    path.write_text("\n".join(lines) + "\n")


# -- user objects: a directory of meshes ---------------------------------------------------------------
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
MAX_HULLS = 16  # convex pieces of one object's collision shape at most
USER_COLOURS = ((0.85, 0.3, 0.2), (0.2, 0.5, 0.85), (0.9, 0.75, 0.2), (0.3, 0.7, 0.35), (0.6, 0.35, 0.75))


def _cache_dir() -> Path:
    import os  # noqa: PLC0415

    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dlrobo" / "meshes"


def _read_mesh(path: Path):
    """The file's surface as one trimesh mesh, checked: a BadInputError naming the file otherwise."""
    import trimesh  # noqa: PLC0415

    try:
        surface = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds for a bad file
        raise BadInputError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(surface, trimesh.Trimesh) or len(surface.faces) < 4:
        raise BadInputError(f"{path}: holds no surface (fewer than 4 triangles)")
    if not np.all(np.isfinite(surface.vertices)):
        raise BadInputError(f"{path}: has vertices that are not finite numbers")
    extents = surface.bounding_box.extents
    if extents.min() < 1e-3 or extents.max() > 1.0:
        raise BadInputError(f"{path}: is {extents.round(4).tolist()} m across; meshes must be in metres, "
                            "each side between 1 mm and 1 m (a degenerate or mis-scaled mesh)")  # fmt: skip
    if surface.area < 1e-6:
        raise BadInputError(f"{path}: is degenerate (no surface area)")
    return surface


def cached_folder(folder: Path, fill) -> Path:
    """`folder`, made once: `fill(scratch)` writes its files into a scratch folder beside it, which then
    becomes `folder` by one rename (atomic: a half-written folder is never used; when another process
    finished first, its folder is kept)."""
    import shutil  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    if (folder / "done").exists():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    try:
        fill(scratch)
        (scratch / "done").write_text("")
        if not (folder / "done").exists():
            shutil.rmtree(folder, ignore_errors=True)
            scratch.rename(folder)
    except OSError:
        if not (folder / "done").exists():
            raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return folder


def _hull_files(surface, key: str) -> list[Path]:
    """The convex decomposition (coacd) of a mesh as OBJ files, cached under its content hash."""
    import coacd  # noqa: PLC0415
    import trimesh  # noqa: PLC0415

    def fill(scratch: Path) -> None:
        coacd.set_log_level("error")
        pieces = coacd.run_coacd(coacd.Mesh(surface.vertices, surface.faces), threshold=0.05,
                                 max_convex_hull=MAX_HULLS, seed=0)  # fmt: skip
        for k, (v, f) in enumerate(pieces):
            trimesh.Trimesh(v, f).export(scratch / f"hull_{k:02d}.obj")

    return sorted(cached_folder(_cache_dir() / key, fill).glob("hull_*.obj"))


def load_mesh_objects(directory: str | Path, density: float = 400.0) -> list[ObjectSpec]:
    """One object per mesh file in `directory` (OBJ, STL, PLY, GLB; metres): its surface for appearance,
    its coacd convex decomposition (cached per mesh) for collision, its mass from `density` (kg/m^3). Each
    rests on z = 0, centred on its bounding box. A file that cannot be read or is degenerate is a
    BadInputError naming it, before anything else happens."""
    import hashlib  # noqa: PLC0415
    import os  # noqa: PLC0415

    root = Path(directory)
    if not root.is_dir():
        raise BadInputError(f"--objects {root}: not a directory of meshes")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not files:
        raise BadInputError(f"--objects {root}: no mesh files ({', '.join(MESH_SUFFIXES)})")
    if not np.isfinite(density) or density <= 0:
        raise BadInputError(f"the objects' density must be positive, got {density}")
    surfaces = [(path, _read_mesh(path)) for path in files]  # every file checked before any decomposition
    out = []
    for k, (path, surface) in enumerate(surfaces):
        low, high = surface.bounds
        surface.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
        key = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        hulls = _hull_files(surface, key)
        visual = _cache_dir() / key / "surface.obj"
        texture = mtl_texture(path) if path.suffix.lower() == ".obj" else None
        uv = getattr(surface.visual, "uv", None)
        textured = texture is not None and uv is not None and len(uv) == len(surface.vertices)
        if not visual.exists():  # with its texture coordinates when it has its own texture
            scratch = visual.with_name(f".surface-{os.getpid()}.obj")
            write_obj(scratch, surface, np.asarray(uv, float) if textured else None)
            scratch.replace(visual)
        parts = tuple(Part("convex", (), (0.0, 0.0, 0.0), mesh_file=str(h)) for h in hulls)
        meta = {"mesh": str(visual), "file": str(path), **({"texture": str(texture)} if textured else {})}
        out.append(ObjectSpec(k, "user", path.stem, parts, USER_COLOURS[k % len(USER_COLOURS)], "matte",
                              density, meta=meta))  # fmt: skip
    return out

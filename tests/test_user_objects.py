"""`--objects DIR`: a user's meshes become graspable objects (coacd collision, cached; one-line errors)."""

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.errors import BadInputError
from dlrobo.plugins import discover

pytest.importorskip("coacd")
from dlrobo_sapien.objects import load_mesh_objects


@pytest.fixture
def meshes(tmp_path, monkeypatch):
    """Three objects in three formats, and a private mesh cache."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.box(extents=[0.05, 0.03, 0.06]).export(folder / "block.stl")
    trimesh.creation.cylinder(radius=0.02, height=0.1).export(folder / "can.obj")
    trimesh.creation.annulus(r_min=0.02, r_max=0.035, height=0.03).export(folder / "ring.ply")
    (folder / "notes.txt").write_text("not a mesh, not looked at")
    return folder


def test_meshes_become_objects_resting_on_the_table(meshes, tmp_path):
    specs = load_mesh_objects(meshes, density=500.0)
    assert [s.name for s in specs] == ["block", "can", "ring"] and {s.category for s in specs} == {"user"}
    ring = specs[2]
    assert len(ring.parts) > 1 and all(p.shape == "convex" for p in ring.parts)  # a ring is not convex
    hull = trimesh.load(ring.parts[0].mesh_file, force="mesh")
    assert hull.is_convex
    surface = trimesh.load(specs[0].meta["mesh"], force="mesh")
    assert surface.bounds[0][2] == pytest.approx(0.0, abs=1e-6)  # resting on z = 0
    assert np.allclose(surface.bounds.mean(axis=0)[:2], 0.0, atol=1e-6)
    assert specs[0].density == 500.0
    cached = sorted((tmp_path / "cache" / "dlrobo" / "meshes").iterdir())
    assert len(cached) == 3 and all((c / "done").exists() for c in cached)
    again = load_mesh_objects(meshes)  # from the cache: the same decomposition
    assert [p.mesh_file for p in again[2].parts] == [p.mesh_file for p in ring.parts]


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("junk.obj", b"garbage, not a mesh", "junk.obj: holds no surface"),
        ("mm.stl", None, "mm.stl: is [50.0, 30.0, 60.0] m across"),
        ("broken.glb", b"glTF\x02\x00\x00\x00garbage", "broken.glb: cannot be read as a mesh"),
    ],
)
def test_a_bad_mesh_is_one_error_naming_the_file(meshes, name, content, message):
    if content is None:
        trimesh.creation.box(extents=[50, 30, 60]).export(meshes / name)  # millimetres, not metres
    else:
        (meshes / name).write_bytes(content)
    with pytest.raises(BadInputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_mesh_objects(meshes)


def test_no_meshes_is_an_error(tmp_path):
    with pytest.raises(BadInputError, match="not a directory"):
        load_mesh_objects(tmp_path / "absent")
    with pytest.raises(BadInputError, match="no mesh files"):
        load_mesh_objects(tmp_path)


@pytest.mark.sapien
def test_grasp_run_and_dataset_generate_take_a_directory_of_meshes(meshes, tmp_path):
    from dlrobo_grasp import dataset

    app = make_app(discover(env={}))
    out = tmp_path / "run.json"
    args = ["grasp", "run", "--robot", "pr2", "--objects", str(meshes), "--trials", "1", "--distinct", "1",
            "--json", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert {r["name"] for r in doc["rows"]} <= {"block", "can", "ring"} and len(doc["rows"]) == 1
    # the labelling rig of `grasp dataset generate --objects` renders and grasps them
    rig, person = dataset.lab(objects=str(meshes))
    assert [o["name"] for o in person.catalogue()] == ["block", "can", "ring"]
    person.clear()
    bare = rig.capture_rgbd()
    person.place(0, 0.0, 0.0, 0.3)
    frame = rig.capture_rgbd()
    nearer = np.nan_to_num(bare.depth) - np.nan_to_num(frame.depth) > 0.02  # the 6 cm block stands up
    assert nearer.mean() > 0.002
    (meshes / "junk.obj").write_bytes(b"garbage")
    for command in (["grasp", "run", "--robot", "baxter"], ["grasp", "dataset", "generate", str(tmp_path / "d")]):
        result = CliRunner().invoke(app, [*command, "--objects", str(meshes)])
        assert result.exit_code == 2 and "junk.obj" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "d").exists()  # nothing written before the error

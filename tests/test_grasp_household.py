"""The household object set: real meshes from installed packages, textured procedural objects, realised into
the cache, textures that reach the colour image, the Cornell-like framing and the dataset sheet."""

import importlib.metadata
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.plugins import discover
from dlrobo_grasp import dataset as gd
from dlrobo_sapien import household as hh
from dlrobo_sapien.grasping import Grasp, GraspWorld, Placement
from dlrobo_sapien.objects import CATEGORIES

pytestmark = pytest.mark.sapien


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _named(lib, name):
    return next(o for o in lib if o.name == name)


def test_the_set_holds_both_packages_meshes_and_procedural_objects_of_every_category():
    lib = hh.household(0)
    sources = [o.meta["source"] for o in lib if "source" in o.meta]
    assert {s.package for s in sources} == {"robosuite", "pybullet"}
    names = {o.name for o in lib}
    assert set(hh.ROBOSUITE_OBJECTS) <= names and {"duck", "teddy", "mug", "lego brick", "jenga block"} <= names
    assert sum(s.name.startswith("random shape") for s in sources) == hh.RANDOM_MESHES
    assert len(lib) >= 280 and {o.category for o in lib} == set(CATEGORIES)
    assert [o.object_id for o in lib] == list(range(len(lib)))
    again = hh.household(0)
    assert [(o.name, o.meta["seed"]) for o in again] == [(o.name, o.meta["seed"]) for o in lib]
    described = gd.describe(gd.Recipe())
    assert set(described["licences"]) == {"robosuite", "pybullet"} and described["notices"] == []
    assert described["sources"]["procedural"] == hh.PROCEDURAL


def test_a_missing_package_leaves_it_out_with_a_one_line_notice(monkeypatch):
    real = importlib.metadata.distribution

    def without_robosuite(name):
        if name == "robosuite":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(hh.importlib.metadata, "distribution", without_robosuite)
    notices = []
    lib = hh.household(0, notify=notices.append)
    assert len(notices) == 1 and "robosuite" in notices[0] and "\n" not in notices[0]
    assert not any(o.meta.get("source") and o.meta["source"].package == "robosuite" for o in lib)
    assert sum("template" in o.meta for o in lib) == hh.PROCEDURAL


def test_realised_objects_rest_centred_on_the_table_with_convex_pieces_cached_once(cache):
    import trimesh

    lib = hh.household(0)
    picks = [_named(lib, "can"), _named(lib, "duck"), next(o for o in lib if o.name.startswith("random shape")),
             next(o for o in lib if o.name == "mug" and "template" in o.meta), _named(lib, "spatula")]  # fmt: skip
    for spec in picks:
        done = hh.realise(spec)
        assert done.parts and all(p.shape == "convex" for p in done.parts)
        surface = trimesh.load(done.meta["mesh"], force="mesh")
        hulls = np.concatenate([trimesh.load(p.mesh_file, force="mesh").vertices for p in done.parts])
        low, high = hulls.min(axis=0), hulls.max(axis=0)
        assert abs(low[2]) < 1e-6 and np.allclose((low[:2] + high[:2]) / 2, 0, atol=1e-6), spec.name
        assert 0.01 < np.ptp(hulls, axis=0).max() <= hh.MAX_SIZE_M + 1e-6, spec.name
        assert np.abs(surface.bounds - np.array([low, high])).max() < 0.02, spec.name  # the look fits the body
        assert hh.realise(spec).meta["mesh"] == done.meta["mesh"]  # from the cache
    assert len(list((cache / "dlrobo" / "household").iterdir())) == len(picks)  # no scratch left behind


def test_the_texture_reaches_the_colour_image(cache, tmp_path):
    """A real mesh (robosuite's can, its own label) and a procedural box: painting their texture red, then
    blue, turns the object's pixels red, then blue."""
    import cv2

    lib = hh.household(0)
    world = GraspWorld(camera_eye=gd.CORNELL_CAMERA_EYE)
    bare, _ = world.render(None, Placement(0.0, 0.0, 0.0), np.random.default_rng(0))
    paints = {}
    for colour, bgr in (("red", (0, 0, 230)), ("blue", (230, 0, 0))):
        paints[colour] = tmp_path / f"{colour}.png"
        cv2.imwrite(str(paints[colour]), np.full((64, 64, 3), bgr, np.uint8))
    for spec in (hh.realise(_named(lib, "can")), hh.realise(next(o for o in lib if o.name == "box"))):
        seen = {}
        for colour, path in (("own", spec.meta["texture"]), *paints.items()):
            painted = replace(spec, surface="matte", meta={**spec.meta, "texture": str(path)})
            frame, _ = world.render(painted, Placement(0.0, 0.0, 0.3), np.random.default_rng(0))
            on = frame.depth < bare.depth - 0.005
            assert on.sum() > 500, spec.name
            seen[colour] = frame.rgb[on].astype(float).mean(axis=0)
        assert seen["red"][0] > seen["red"][2] + 60 and seen["blue"][2] > seen["blue"][0] + 60, spec.name
        assert np.abs(seen["own"] - seen["red"]).max() > 30 and np.abs(seen["own"] - seen["blue"]).max() > 30


def test_staging_changes_the_table_and_light_and_the_background_frame_matches_it():
    world = GraspWorld(camera_eye=gd.CORNELL_CAMERA_EYE)
    looks = []
    for seed in (1, 2, 1):
        world.stage(seed)
        frame, _ = world.render(None, Placement(0.0, 0.0, 0.0), np.random.default_rng(0))
        looks.append(frame.rgb.astype(float))
    assert np.abs(looks[0] - looks[1]).mean() > 2 and np.array_equal(looks[0], looks[2])
    world.stage(1, clutter=3)  # edge clutter shows, away from the centre where the object goes
    frame, _ = world.render(None, Placement(0.0, 0.0, 0.0), np.random.default_rng(0))
    changed = np.abs(frame.rgb.astype(float) - looks[0]).sum(axis=2) > 60
    assert changed.sum() > 200 and not changed[190:290, 270:370].any()


def test_a_procedural_box_is_held_across_its_short_side_and_not_along_its_long_side(cache):
    import trimesh

    for box in (o for o in hh.household(0) if o.name == "box"):  # one longer than the gripper opens
        spec = hh.realise(box)
        ext = trimesh.load(spec.meta["mesh"], force="mesh").extents
        if ext[0] > 0.09 and ext[1] < 0.06:
            break
    world = GraspWorld()
    place = Placement(0.0, 0.0, 0.4)
    assert world.trial(spec, place, Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2))  # jaws across its y, the short side
    assert not world.trial(spec, place, Grasp(0.0, 0.0, 0.01, 0.4))  # along its x: wider than the 8 cm opening


def test_the_object_set_is_recorded_and_checked(tmp_path):
    app = make_app(discover(env={}))
    result = CliRunner().invoke(app, ["grasp", "dataset", "generate", str(tmp_path / "a"), "--preset", "tiny",
                                      "--object-set", "primitives", "--clutter", "2"])  # fmt: skip
    assert result.exit_code == 2 and "household set only" in result.output
    assert gd.object_set_of(tmp_path) == "not generated by dlrobo"
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "manifest.json").write_text('{"format": "dlrobo-grasp-dataset", "version": 5, "seed": 2}')
    assert gd.object_set_of(legacy) == "primitives" and gd.Recipe.of({"version": 5}).staged is False
    assert gd.TrialJudge.for_data(legacy).recipe.object_set == "primitives"
    (legacy / "manifest.json").write_text('{"format": "dlrobo-grasp-dataset", "version": 6, "seed": 2}')
    assert gd.TrialJudge.for_data(legacy) is None  # household objects of an earlier recipe: not rebuilt
    (legacy / "manifest.json").write_text(f'{{"format": "dlrobo-grasp-dataset", "version": {gd.VERSION}}}')
    assert gd.TrialJudge.for_data(legacy).recipe.object_set == "household"


def test_the_sheet_draws_frames_with_their_positives_and_prints_the_framing(tmp_path):
    import cv2

    from dlrobo_grasp import cornell
    from dlrobo_grasp.rectangles import GraspRectangle

    root = tmp_path / "set"
    root.mkdir()
    for n in range(3):  # a table and a dark square object, one rectangle across it
        back = np.full((480, 640, 3), 230, np.uint8)
        img = back.copy()
        img[200:280, 280 + 10 * n : 360 + 10 * n] = 40
        cv2.imwrite(str(root / f"pcd{n:04d}r.png"), img)
        cv2.imwrite(str(root / f"pcdb_{n:04d}.png"), back)
        cornell.write_pcd(root / f"pcd{n:04d}.txt", np.ones((480, 640, 3)) * 0.5)
        across = GraspRectangle.from_center(320 + 10 * n, 240, 0.0, 60, 20)
        cornell.write_rectangles(root / f"pcd{n:04d}cpos.txt", [across])
        cornell.write_rectangles(root / f"pcd{n:04d}cneg.txt", [])
    (root / "backgroundMapping.txt").write_text("".join(f"pcd{n:04d}r.png pcdb_{n:04d}.png\n" for n in range(3)))
    png, js = tmp_path / "sheet.png", tmp_path / "sheet.json"
    result = CliRunner().invoke(make_app(discover(env={})), ["grasp", "dataset", "sheet", str(root), "--png", str(png),
                                                            "--json", str(js)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "object box 80 px" in result.output and "opening 60 px" in result.output
    sheet = cv2.imread(str(png))
    assert sheet.shape == (240, 6 * 320, 3)
    red = (sheet[..., 2] > 180) & (sheet[..., 1] < 60) & (sheet[..., 0] < 60)
    assert red[:, :320].sum() > 10 and red[:, 3 * 320 :].sum() == 0  # plates drawn on the frames only
    result = CliRunner().invoke(make_app(discover(env={})), ["grasp", "dataset", "sheet", str(tmp_path / "none")])
    assert result.exit_code != 0 and "Traceback" not in result.output

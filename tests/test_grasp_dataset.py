"""The SAPIEN grasp dataset: Cornell format on disk, labels from simulated trials, resumable."""

import json
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.plugins import discover
from dlrobo_grasp import cornell
from dlrobo_grasp import dataset as gd
from dlrobo_sapien.grasping import Grasp, GraspWorld, Placement
from dlrobo_sapien.objects import CATEGORIES, library

pytestmark = pytest.mark.sapien


SEED = 3  # the household set's tiny images of seed 3: a knife and two boxes (seed 0's are three balls)


class Killed(Exception):
    pass


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("grasp-tiny")
    result = CliRunner().invoke(
        make_app(discover(env={})), ["grasp", "dataset", "generate", str(out), "--preset", "tiny", "--seed", str(SEED)]
    )
    assert result.exit_code == 0, result.output
    return out


def test_library_covers_the_categories():
    lib = library(0)
    assert len(lib) >= 280 and {o.category for o in lib} == set(CATEGORIES)
    assert [o.object_id for o in lib] == list(range(len(lib)))


def test_trial_tells_a_grasp_across_the_short_side_from_one_along_the_long_side():
    world = GraspWorld()
    box = next(o for o in library(0) if o.name == "box" and o.parts[0].size[0] > 0.05 and o.parts[0].size[1] < 0.035)
    place = Placement(0.0, 0.0, 0.4)
    assert world.trial(box, place, Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2))
    assert not world.trial(box, place, Grasp(0.0, 0.0, 0.01, 0.4))


def test_trial_fails_when_the_plates_land_on_the_object():
    world = GraspWorld()
    box = next(o for o in library(0) if o.name == "box" and o.parts[0].size[0] > 0.05 and o.parts[0].size[1] < 0.035)
    place, width = Placement(0.0, 0.0, 0.4), 2 * box.parts[0].size[1]  # the short side (half sizes)
    assert world.trial(box, place, Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2, width + 0.01))
    assert not world.trial(box, place, Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2, 0.6 * width))


def test_a_failing_trial_ends_early_with_the_outcome_of_the_full_trial(monkeypatch):
    import sapien

    steps = []
    step = sapien.Scene.step
    monkeypatch.setattr(sapien.Scene, "step", lambda self: (steps.append(1), step(self))[1])
    world = GraspWorld()
    box = next(o for o in library(0) if o.name == "box" and o.parts[0].size[0] > 0.05 and o.parts[0].size[1] < 0.035)
    place, width = Placement(0.0, 0.0, 0.4), 2 * box.parts[0].size[1]
    grasps = [Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2), Grasp(0.0, 0.0, 0.01, 0.4),  # held; along the long side
              Grasp(0.0, 0.0, 0.01, 0.4 + np.pi / 2, 0.6 * width), Grasp(0.06, 0.06, 0.01, 0.4)]  # fmt: skip
    outcomes = {}
    for early in (False, True):
        world.early_exit = early
        for g in grasps:
            steps.clear()
            outcomes[early, g] = (world.trial(box, place, g), len(steps))
    full = 300 + 250 + 400 + 500
    assert (
        [outcomes[True, g][0] for g in grasps] == [outcomes[False, g][0] for g in grasps] == [True, False, False, False]
    )
    assert all(outcomes[False, g][1] == full for g in grasps) and outcomes[True, grasps[0]][1] == full
    assert all(outcomes[True, g][1] < full - 500 for g in grasps[1:])  # decided during the lift


def test_a_tilted_approach_through_a_ball_holds_where_a_top_down_one_at_its_surface_fails():
    world = GraspWorld()
    ball = next(o for o in library(0) if o.name == "ball")
    r, centre = ball.parts[0].size[0], np.array(ball.parts[0].position)
    approach = np.array([np.sin(np.pi / 4), 0.0, -np.cos(np.pi / 4)])  # seen from 45 deg, as a head camera might
    surface = centre - r * approach  # the point the camera sees at the ball's centre pixel
    end = surface + 0.04 * approach
    place = Placement(0.0, 0.0, 0.0)
    assert world.trial(ball, place, Grasp(*end, np.pi / 2, approach=tuple(approach), axis=(0.0, 1.0, 0.0)))
    aside = end + np.array([0.0, 0.025, 0.0])  # the same approach 2.5 cm to the side: a plate lands on the ball
    assert not world.trial(ball, place, Grasp(*aside, np.pi / 2, approach=tuple(approach), axis=(0.0, 1.0, 0.0)))
    top = centre[2] + r
    assert not world.trial(ball, place, Grasp(surface[0], surface[1], top - 0.04, np.pi / 2))  # down at that point


def test_the_palm_faces_along_the_approach_with_the_jaws_on_the_opening_axis():
    from transforms3d.euler import euler2mat

    approach = (0.3, -0.2, -0.9)
    grasp = Grasp(0.0, 0.0, 0.1, 0.0, approach=approach, axis=(0.0, 1.0, 0.1))
    palm = euler2mat(*grasp.palm_euler(), "rzyx")
    a = np.array(approach) / np.linalg.norm(approach)
    o = np.array([0.0, 1.0, 0.1]) - (np.array([0.0, 1.0, 0.1]) @ a) * a  # the axis made perpendicular
    assert np.allclose(palm[:, 2], -a) and np.allclose(palm[:, 1], o / np.linalg.norm(o))
    assert np.allclose(euler2mat(*Grasp(0, 0, 0.1, 0.7).palm_euler(), "rzyx")[:, 1], [np.cos(0.7), np.sin(0.7), 0])


def test_tiny_dataset_reads_back_as_cornell(tiny):
    index = cornell.scan(tiny)
    manifest = json.loads((tiny / "manifest.json").read_text())
    assert len(index.images) == len(manifest["images"]) >= 2
    for image, record in zip(index.images, manifest["images"], strict=True):
        assert image.object_id == record["object_id"] and image.background is not None
        assert len(cornell.read_rectangles(image.cpos).rectangles) == record["positives"] >= 1
        assert len(cornell.read_rectangles(image.cneg).rectangles) == record["negatives"]
        assert record["negatives"] <= max(gd.MIN_NEGATIVES, record["positives"])  # balanced, every success kept
        assert record["positives"] + record["negatives"] <= record["trials"] <= gd.MAX_TRIALS
        points = cornell.read_pcd(image.pcd)
        valid = np.isfinite(points[..., 2])
        assert valid.mean() > 0.9 and 0.3 < np.nanmedian(points[..., 2]) < 1.0  # camera-frame depth, metres


def test_a_killed_run_resumes_to_the_same_files(tiny, tmp_path):
    def kill_after_one(done, total):
        if done >= 1:
            raise Killed

    with pytest.raises(Killed):
        gd.generate(tmp_path, "tiny", SEED, progress=kill_after_one)
    gd.generate(tmp_path, "tiny", SEED)
    for path in sorted(tiny.glob("pcd*")):
        assert path.read_bytes() == (tmp_path / path.name).read_bytes(), path.name


def test_train_and_detect_through_the_cli(tiny, tmp_path):
    import cv2

    from dlrobo.frames import depth_to_mm

    app = make_app(discover(env={}))
    runner = CliRunner()
    model = tmp_path / "detector"
    result = runner.invoke(app, ["grasp", "train", str(tiny), str(model), "--iterations", "5"])
    assert result.exit_code == 0, result.output
    card = json.loads(model.with_suffix(".json").read_text())
    assert card["cases"] > 0 and card["small"]["hidden"] == [50, 50] and card["large"]["hidden"] == [200, 200]
    assert not model.with_suffix(".partial").exists()  # the phases kept for a resume go once the pair is written
    both = tmp_path / "both"
    result = runner.invoke(app, ["grasp", "train", str(tiny), str(both), "--iterations", "1", "--also", str(tiny)])
    assert result.exit_code == 0, result.output
    doubled = json.loads(both.with_suffix(".json").read_text())
    assert doubled["data"] == [str(tiny), str(tiny)] and doubled["cases"] == 2 * card["cases"]
    from dlrobo_grasp.search import object_mask

    def found(image) -> int:  # pixels the colour difference finds: a white object on the white table is hard
        return int(object_mask(cv2.imread(str(image.rgb)), cv2.imread(str(image.background))).mask.sum())

    image = max(cornell.scan(tiny).images, key=found)
    depth = tmp_path / "depth.png"
    cv2.imwrite(str(depth), depth_to_mm(cornell.read_pcd(image.pcd)[..., 2]))
    out, png = tmp_path / "grasp.json", tmp_path / "grasp.png"
    args = [
        "grasp",
        "detect",
        "--rgb",
        str(image.rgb),
        "--depth",
        str(depth),
        "--background",
        str(image.background),
        "--model",
        str(model.with_suffix(".safetensors")),
        "--json",
        str(out),
        "--png",
        str(png),
    ]
    score_map = tmp_path / "scores.png"
    result = runner.invoke(app, [*args, "--score-map", str(score_map)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert len(doc["rectangle"]) == 4 and 0.0 <= doc["probability"] <= 1.0 and doc["candidates"] > 100
    assert png.read_bytes()[:4] == b"\x89PNG"
    scores = cv2.imread(str(score_map))
    green = (scores[..., 1] == 200) & (scores[..., 0] == 0) & (scores[..., 2] == 0)  # the detected rectangle
    assert scores.shape == (480, 640, 3) and green.sum() > 20
    # the Cornell point cloud itself as the depth: the same detection as from its depth PNG (mm)
    from_pcd = tmp_path / "from-pcd.json"
    result = runner.invoke(app, [*args[:5], str(image.pcd), *args[6:10], "--json", str(from_pcd)])
    assert result.exit_code == 0, result.output
    pcd_doc = json.loads(from_pcd.read_text())
    assert np.allclose(pcd_doc["rectangle"], doc["rectangle"], atol=2.0) and pcd_doc["candidates"] == doc["candidates"]
    broken = tmp_path / "pcd9999.txt"
    broken.write_text("# .PCD v.7\nFIELDS x y z rgb index\nDATA ascii\n1 2 x 0 5\n")
    bad = runner.invoke(app, [*args[:5], str(broken), *args[6:]])
    assert bad.exit_code == 2 and "malformed point line" in bad.stderr
    # bad input: a NaN-only depth image, a corrupt model, a missing file
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.zeros((480, 640), np.uint16))
    bad = runner.invoke(app, [*args[:5], str(empty), *args[6:]])
    assert bad.exit_code == 2 and "no valid pixel" in bad.stderr
    model.with_suffix(".safetensors").write_bytes(b"junk")
    assert runner.invoke(app, args).exit_code == 2
    missing = runner.invoke(app, ["grasp", "detect", "--rgb", "nope.png", "--depth", "nope.png"])
    assert missing.exit_code == 2 and "not found" in missing.stderr


def test_shipped_detector_loads_and_names_its_command():
    from dlrobo_grasp.plugin import SHIPPED_DETECTOR
    from dlrobo_grasp.training import DetectorPair

    card = json.loads(SHIPPED_DETECTOR.with_suffix(".json").read_text())
    assert card["command"].startswith("dlrobo grasp train") and card["regulariser"] == "group_l0_max"
    pair = DetectorPair.load(SHIPPED_DETECTOR)
    assert pair.small.w1.shape[1] == 50 and pair.large.w1.shape[1] == 200


def test_object_meshes_are_built_with_trimesh_and_rest_on_the_table():
    from dlrobo_sapien.objects import mesh

    for spec in library(0)[::40]:
        m = mesh(spec)
        lo, hi = m.bounds
        assert abs(lo[2]) < 2e-3 and hi[2] > 0.003, spec.name  # resting on z = 0
        assert m.is_volume or len(spec.parts) > 1  # a closed surface (several parts may overlap)


def test_bench_times_the_paths_and_checks_the_fast_scores(tmp_path):
    app = make_app(discover(env={}))
    out = tmp_path / "bench.json"
    result = CliRunner().invoke(app, ["grasp", "bench", "--repeats", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    for key in ("two_stage_s", "exhaustive_large_s", "reference_s", "max_abs_score_diff", "rectangles"):
        assert key in doc
    assert doc["rectangles"] > 5000 and doc["max_abs_score_diff"] < 1e-4  # the full search of a 640x480 frame
    assert doc["reference_s"] > doc["two_stage_s"] > 0


def test_eval_writes_tables_2_1_to_2_3_with_the_thesis_beside(tiny, tmp_path):
    app = make_app(discover(env={}))
    results = tmp_path / "results"
    args = ["grasp", "eval", "--data", str(tiny), "--results", str(results), "--folds", "2", "--iterations", "2",
            "--max-images", "1", "--json", str(tmp_path / "all.json"), "--work", str(tmp_path / "work"),
            "--network-iterations", "2"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    first = (results / "grasp-detection.json").read_text()
    shutil.copytree(results, tmp_path / "before")  # an earlier run to show beside (--compare)
    bad = CliRunner().invoke(app, [*args, "--compare", str(tmp_path / "nothing")])
    assert bad.exit_code == 2 and "--compare" in bad.output and "Traceback" not in bad.output
    again = CliRunner().invoke(app, [*args, "--compare", str(tmp_path / "before")])  # every fold is read back
    assert again.exit_code == 0 and "read back" in again.output and "train," not in again.output, again.output
    doc = json.loads((results / "grasp-detection.json").read_text())
    assert [{k: v for k, v in r.items() if k != "earlier"} for r in doc["rows"]] == json.loads(first)["rows"]
    assert doc["earlier"]["object_set"] == doc["object_set"] and doc["rows"][1]["earlier"]["image_rect"] == (
        json.loads(first)["rows"][1]["image_rect"])  # fmt: skip
    assert f"| {doc['object_set']} |" in (results / "grasp-modalities.md").read_text()
    detection = json.loads((results / "grasp-detection.json").read_text())["rows"]
    names = [r["name"] for r in detection]
    assert names[0] == "Chance" and "SAE, struct. reg. two-stage" in names and names[-1] == "GR-ConvNet"
    assert len(names) == 9
    for row in detection:
        for key in ("image_point", "image_rect", "object_point", "object_rect"):
            assert 0.0 <= row[key] <= 1.0 and (row["thesis"] is None or 0.0 <= row["thesis"][key] <= 1.0)
    assert detection[-1]["thesis"] is None and detection[-1]["reported"]["image_rect"] == 0.977
    recognition = json.loads((results / "grasp-recognition.json").read_text())["rows"]
    assert {r["name"] for r in recognition} >= {"Chance", "Sparse AE, group reg.", "Sparse AE, L1 reg."}
    assert all(0.0 <= r["accuracy"] <= 1.0 for r in recognition)
    modalities = json.loads((results / "grasp-modalities.json").read_text())["rows"]
    assert [r["name"] for r in modalities][-1] == "RGB + Depth + Surf. Normals"
    for png in ("grasp-detections.png", "grasp-features.png"):
        assert (results / png).read_bytes()[:4] == b"\x89PNG"
    assert "| SAE, struct. reg. two-stage |" in (results / "grasp-detection.md").read_text()
    for row in detection:  # the synthetic data's scenes are known: detections are executed too
        assert 0.0 <= row["image_trial"] <= 1.0 and 0.0 <= row["object_trial"] <= 1.0
    assert "executed in simulation" in (results / "grasp-detection.md").read_text()
    comparisons = json.loads((results / "grasp-detection.json").read_text())["comparisons"]
    images = {r["name"]: r["images"]["image_rect"] for r in detection}
    assert comparisons[-1]["better"] == "GR-ConvNet" and comparisons[-1]["worse"] == "SAE, struct. reg. two-stage"
    assert len(comparisons) == 7 and all(c["image_rect"]["images"] == images[c["better"]] for c in comparisons)
    assert "paired bootstrap" in (results / "grasp-detection.md").read_text()


def test_eval_with_folds_side_by_side_gives_the_serial_tables(tiny, tmp_path):
    app = make_app(discover(env={}))
    rows = {}
    threads = torch.get_num_threads()
    for name, extra in (("serial", []), ("parallel", ["--workers", "2"])):
        args = ["grasp", "eval", "--data", str(tiny), "--results", str(tmp_path / name), "--folds", "2",
                "--iterations", "2", "--max-images", "1", "--work", str(tmp_path / f"work-{name}"), *extra,
                "--network-iterations", "2"]  # fmt: skip
        # one thread, as each of the two workers gets on two cores: other thread counts sum floats in
        # another order, which can flip a borderline rectangle of this tiny set
        torch.set_num_threads(1 if name == "serial" else 2)
        try:
            result = CliRunner().invoke(app, args)
        finally:
            torch.set_num_threads(threads)
        assert result.exit_code == 0, result.output
        assert "image-wise fold 2/2:" in result.output  # the workers' log lines reach the console
        if extra:
            assert "4 of 4 folds computed after" in result.output and "1 of 4 folds computed" in result.output
        rows[name] = {table: json.loads((tmp_path / name / f"grasp-{table}.json").read_text())["rows"]
                      for table in ("detection", "recognition")}  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "work-parallel").glob("*.json")) == sorted(
        p.name for p in (tmp_path / "work-serial").glob("*.json")
    )
    assert rows["parallel"] == rows["serial"]


def test_eval_on_too_few_images_for_any_fold_is_one_clear_error(tiny, tmp_path):
    few = tmp_path / "few"
    few.mkdir()
    for image in cornell.scan(tiny).images[:2]:
        for path in tiny.glob(f"pcd{image.number:04d}*"):
            shutil.copy(path, few / path.name)
    args = [
        "grasp",
        "eval",
        "--data",
        str(few),
        "--folds",
        "2",
        "--results",
        str(tmp_path / "r"),
        "--work",
        str(tmp_path / "w"),
    ]
    result = CliRunner().invoke(make_app(discover(env={})), args)
    assert result.exit_code == 2, result.output
    assert "skipped, 1 test and 1 training images" in result.output and "no fold of the 2-fold" in result.stderr
    assert not (tmp_path / "r").exists()


def test_the_trial_judge_replays_the_labelling_trials(tiny, tmp_path, monkeypatch):
    judge = gd.TrialJudge.for_data(tiny)
    index = cornell.scan(tiny)
    for image in index.images:
        for path, label in ((image.cpos, True), (image.cneg, False)):
            for rect in cornell.read_rectangles(path).rectangles:
                assert judge.executes(image.number, rect) == label

    def no_trial(*args):
        raise AssertionError("a rectangle of this image was executed before")

    monkeypatch.setattr(judge._image[1][0], "grasp", no_trial)  # the last image's rig
    last = index.images[-1]
    assert all(judge.executes(last.number, rect) for rect in cornell.read_rectangles(last.cpos).rectangles)
    (tmp_path / "manifest.json").write_text("{not json")
    assert gd.TrialJudge.for_data(tmp_path) is None and gd.TrialJudge.for_data(tmp_path / "absent") is None


def test_varied_viewpoints_span_the_robots_head_cameras():
    rng = np.random.default_rng(0)
    views = [gd.viewpoint(rng) for _ in range(400)]
    distance = np.array([np.linalg.norm(eye - target) for eye, target in views])
    elevation = np.degrees([np.arcsin((eye - target)[2] / np.linalg.norm(eye - target)) for eye, target in views])
    assert distance.min() >= 0.55 and distance.max() <= 1.05 and np.ptp(distance) > 0.4
    assert elevation.min() >= 40 and elevation.max() <= 70
    pr2, baxter = np.hypot(0.65, 0.6), np.hypot(0.6, 0.8)  # the backends' head cameras, from the workspace centre
    assert distance.min() < pr2 < baxter < distance.max()
    assert all(eye[0] < target[0] for eye, target in views)  # from the robot's side of the table


def test_a_dataset_resumes_only_with_its_own_seed_viewpoints_and_labelling(tmp_path):
    record = {"index": 0, "viewpoints": "fixed", "version": gd.VERSION, "skipped": "x", "settings": {"seed": 0}}
    (tmp_path / "records.jsonl").write_text(json.dumps(record) + "\n")
    with pytest.raises(Exception, match="written with seed 0, not 1"):
        gd.generate(tmp_path, preset="tiny", seed=1)
    (tmp_path / "records.jsonl").write_text(json.dumps({"index": 0, "viewpoints": "fixed", "skipped": "x"}) + "\n")
    with pytest.raises(Exception, match="fixed viewpoints"):
        gd.generate(tmp_path, preset="tiny", viewpoints="varied")
    with pytest.raises(Exception, match="viewpoints must be one of"):
        gd.generate(tmp_path, preset="tiny", viewpoints="sideways")
    (tmp_path / "records.jsonl").write_text(json.dumps({"index": 0, "viewpoints": "fixed", "skipped": "x"}) + "\n")
    with pytest.raises(Exception, match="labelled by dataset version 3"):  # records before v4 carry no version
        gd.generate(tmp_path, preset="tiny", viewpoints="fixed")
    (tmp_path / "manifest.json").write_text(json.dumps({"format": gd.FORMAT, "seed": 4, "viewpoints": "varied"}))
    judge = gd.TrialJudge.for_data(tmp_path)
    assert (judge.recipe.seed, judge.recipe.viewpoints, judge.recipe.object_set) == (4, "varied", "primitives")


def test_train_under_torchrun_writes_one_pair(tiny, tmp_path):
    import subprocess
    import sys

    model = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "dlrobo", "grasp", "train", str(tiny), str(model), "--iterations", "3"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "data-parallel training on 2 ranks" in result.stderr and result.stderr.count("wrote ") == 1
    card = json.loads(model.with_suffix(".json").read_text())
    assert card["ranks"] == 2 and card["large"]["hidden"] == [200, 200]
    assert not model.with_suffix(".partial").exists()


def test_an_eval_killed_while_training_resumes_at_the_network_it_was_training(tiny, tmp_path, monkeypatch):
    from dlrobo_grasp import evaluate as ev

    settings = {"iterations": 2, "folds": 2, "max_images": 1, "log": lambda _: None}
    pretrained, real_pretrain, real_finetune = [], ev.pretrain, ev.finetune
    monkeypatch.setattr(ev, "pretrain", lambda *a: pretrained.append(1) or real_pretrain(*a))
    whole = ev.run(tiny, work=tmp_path / "whole", **settings)
    networks = len(pretrained)
    per_network = len(ev.FINETUNE_DECAYS) * len(ev.FINETUNE_SEGMENTS)  # fine-tuning runs of one network
    calls = []

    def killed_in_the_fourth_network(*args):
        calls.append(1)
        if len(calls) > 3 * per_network:
            raise KeyboardInterrupt
        return real_finetune(*args)

    monkeypatch.setattr(ev, "finetune", killed_in_the_fourth_network)
    with pytest.raises(KeyboardInterrupt):
        ev.run(tiny, work=tmp_path / "killed", **settings)
    kept = list((tmp_path / "killed" / "networks").glob("*/*.safetensors"))
    assert len(kept) == 3  # in the first fold this tiny set has (its fold 0 is too small)
    monkeypatch.setattr(ev, "finetune", real_finetune)
    pretrained.clear()
    resumed = ev.run(tiny, work=tmp_path / "killed", **settings)
    assert len(pretrained) == networks - 3  # the three kept networks were not trained again
    assert resumed["detection"] == whole["detection"] and resumed["recognition"] == whole["recognition"]
    pretrained.clear()
    lines = []
    ev.run(tiny, work=tmp_path / "killed", **{**settings, "max_images": 2, "log": lines.append})
    assert any(" train, " in line for line in lines) and pretrained == []  # folds detected anew, nothing trained

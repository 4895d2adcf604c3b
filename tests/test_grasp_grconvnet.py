"""The generative grasp network (dlrobo_grasp.grconvnet), the detector plug-in point and the Jacquard format."""

import json

import numpy as np
import pytest
import torch

from dlrobo.errors import BadInputError
from dlrobo_grasp import cornell, jacquard
from dlrobo_grasp.grconvnet import (
    WIDTH_SCALE,
    GRConfig,
    GRConvNet,
    GRModel,
    LabelledFrame,
    grasp_maps,
    network_input,
    train,
    transform,
    view,
)
from dlrobo_grasp.rectangles import GraspRectangle, rectangle_metric

SMALL = GRConfig(channels=4, blocks=1, input_px=64, region_px=96)


def _scene(seed=0, h=120, w=160):
    """A box on a table: colour, depth (with a hole), the positive rectangle across the box."""
    rng = np.random.default_rng(seed)
    rgb = np.full((h, w, 3), 90, np.uint8)
    depth = np.full((h, w), 0.6, np.float32)
    rgb[50:70, 60:100] = (200, 40, 40)
    depth[50:70, 60:100] = 0.55
    depth[5:8, 5:9] = np.nan
    rgb = np.clip(rgb + rng.integers(0, 5, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, depth, [GraspRectangle.from_center(80.0, 60.0, np.pi / 2, 30.0, 12.0)]


def test_the_maps_mark_the_centre_third_of_a_positive_with_its_angle_and_opening():
    rect = GraspRectangle.from_center(32.0, 32.0, np.deg2rad(30), 36.0, 12.0)
    q, cos, sin, width = grasp_maps([rect], 64)
    assert q[32, 32] == 1.0 and q.sum() == pytest.approx(36 / 3 * 12, rel=0.25)  # a third of the opening
    axis = np.array([np.cos(np.deg2rad(30)), np.sin(np.deg2rad(30))])
    for along in (4.0, 14.0):  # inside the middle third (half-length 6), then outside it but inside the rectangle
        x, y = np.rint(np.array([32.0, 32.0]) + along * axis).astype(int)
        assert q[y, x] == (1.0 if along < 6 else 0.0)
    assert cos[32, 32] == pytest.approx(np.cos(np.deg2rad(60))) and sin[32, 32] == pytest.approx(np.sin(np.deg2rad(60)))
    assert width[32, 32] == pytest.approx(36.0 / WIDTH_SCALE)


def test_the_view_maps_frame_rectangles_as_it_maps_the_pixels():
    rgb, depth, (rect,) = _scene()
    affine = view((80.0, 60.0), 96.0, 64, np.deg2rad(40))
    inside = transform(rect, affine)
    assert np.allclose(inside.center, (32.0, 32.0)) and inside.opening == pytest.approx(30.0 * 64 / 96)
    assert np.rad2deg(inside.angle) == pytest.approx((90 - 40) % 180)
    x = network_input(rgb, depth, affine, 64)
    assert x.shape == (4, 64, 64) and np.isfinite(x).all()
    assert abs(float(x[0].mean())) < 1e-5 and np.abs(x[0]).max() <= 1.0  # depth minus its mean, clipped
    assert x[0, 32, 32] < 0  # the box is nearer than the table: below the mean
    with pytest.raises(BadInputError, match="no valid depth"):
        network_input(rgb, np.full_like(depth, np.nan), affine, 64)


def test_training_resumes_to_the_same_weights_and_the_model_round_trips(tmp_path):
    frames = [LabelledFrame(*_scene(k)) for k in range(3)]
    straight = train(frames, SMALL, 4, batch=2, log=lambda s: None)
    work = tmp_path / "work"
    import dlrobo_grasp.grconvnet as gr

    class Killed(Exception):
        pass

    original = gr.atomic_write_json

    def kill_after_checkpoint(path, obj):
        original(path, obj)
        raise Killed

    gr.CHECKPOINT_EVERY, saved = 2, gr.CHECKPOINT_EVERY
    try:
        gr.atomic_write_json = kill_after_checkpoint
        with pytest.raises(Killed):
            train(frames, SMALL, 4, batch=2, work=work, log=lambda s: None)
        gr.atomic_write_json = original
        lines = []
        resumed = train(frames, SMALL, 4, batch=2, work=work, log=lines.append)
    finally:
        gr.CHECKPOINT_EVERY, gr.atomic_write_json = saved, original
    assert any("resumed at iteration 2" in line for line in lines)
    for (name, a), b in zip(straight.net.state_dict().items(), resumed.net.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    path = straight.save(tmp_path / "gr", {"data": "scenes"})
    back = GRModel.load(path)
    assert back.config == straight.config and back.config.jaw_ratio == pytest.approx(0.4)
    rgb, depth, _ = _scene(7)
    mask = depth < 0.58
    first, again = straight.grasps(rgb, depth, mask), back.grasps(rgb, depth, mask)
    assert np.allclose(first[1], again[1]) and np.allclose(first[0][0].corners, again[0][0].corners)
    assert json.loads(path.with_suffix(".json").read_text())["data"] == "scenes"


def test_a_file_that_is_not_a_grasp_network_is_a_clear_error(junk_model, tmp_path):
    with pytest.raises(BadInputError, match="not a grasp network"):
        GRModel.load(junk_model)
    with pytest.raises(BadInputError, match="not found"):
        GRModel.load(tmp_path / "missing")


def test_the_network_learns_the_grasp_of_one_scene():
    """Trained on one scene for a moment, its quality peak lands on the grasp's centre with the grasp's angle
    (the opening map's small targets take far longer to learn)."""
    from dlrobo_grasp.rectangles import angle_difference

    rgb, depth, truths = _scene()
    model = train([LabelledFrame(rgb, depth, truths)], SMALL, 150, batch=4, log=lambda s: None, lr=1e-2)
    rects, scores = model.grasps(rgb, depth, depth < 0.58, top=3, opening_px=(10.0, 90.0))
    assert np.linalg.norm(rects[0].center - truths[0].center) < 4.0, rects[0].center
    assert angle_difference(rects[0].angle, truths[0].angle) < np.deg2rad(30), np.rad2deg(rects[0].angle)
    assert 10.0 - 1e-9 <= rects[0].opening <= 90.0 + 1e-9 and rects[0].jaw == pytest.approx(rects[0].opening * 0.4)
    assert list(scores) == sorted(scores, reverse=True) and 0.0 <= scores[-1] <= scores[0] <= 1.0


def test_the_shipped_network_detects_through_the_cli(tmp_path):
    from typer.testing import CliRunner

    from dlrobo.cli import make_app
    from dlrobo.plugins import discover
    from dlrobo_grasp.commands import SAMPLE

    out = tmp_path / "grasp.json"
    args = ["grasp", "detect", "--rgb", str(SAMPLE / "sample_rgb.png"), "--depth", str(SAMPLE / "sample_depth.png"),
            "--background", str(SAMPLE / "sample_background.png"), "--detector", "grconvnet", "--json", str(out),
            "--png", str(tmp_path / "grasp.png")]  # fmt: skip
    result = CliRunner().invoke(make_app(discover(env={})), args)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["detector"] == "grconvnet" and 0.0 <= doc["probability"] <= 1.0
    import cv2

    from dlrobo.frames import read_colour
    from dlrobo_grasp.search import object_mask

    colour, background = (read_colour(SAMPLE / f"sample_{n}.png", n) for n in ("rgb", "background"))
    on_object = cv2.dilate(object_mask(colour, background).mask.astype(np.uint8), np.ones((9, 9), np.uint8))
    x, y = (int(v) for v in doc["center_px"])
    assert on_object[y, x]  # a peak on the object the search found
    bad = CliRunner().invoke(make_app(discover(env={})), [*args[:-4], "--score-map", str(tmp_path / "m.png")])
    assert bad.exit_code == 2 and "lenz2016" in bad.output
    bench = tmp_path / "bench.json"
    result = CliRunner().invoke(make_app(discover(env={})), ["grasp", "bench", "--detector", "grconvnet",
                                                             "--repeats", "1", "--json", str(bench)])  # fmt: skip
    assert result.exit_code == 0, result.output
    figures = json.loads(bench.read_text())
    assert figures["seconds_per_frame"] > 0.0 and figures["cascade_seconds_per_frame"] > 0.0  # both, one run


def test_jacquard_grasps_round_trip_with_the_angle_convention(tmp_path):
    rects = [GraspRectangle.from_center(100.0, 80.0, np.deg2rad(a), 40.0, 15.0) for a in (0, 30, 90, 135, 179)]
    path = jacquard.write_grasps(tmp_path / "0_abc_grasps.txt", rects)
    text = path.read_text().splitlines()
    assert text[1].split(";")[2] == "-30.0000"  # counter-clockwise in the image: image angle 30 deg is theta -30
    back, skipped = jacquard.read_grasps(path)
    assert skipped == 0
    for a, b in zip(rects, back, strict=True):
        assert rectangle_metric(b, [a], min_iou=0.999, max_angle_deg=1e-3)
    path.write_text("100;80;0;40;15\nnot a line\n1;2;3;nan;5\n1;2;3;-4;5\n\n50.5;60;45;30;10\n")
    back, skipped = jacquard.read_grasps(path)
    assert len(back) == 2 and skipped == 3
    assert np.rad2deg(back[1].angle) == pytest.approx(135.0)  # theta 45 ccw = -45 in image axes


def test_a_jacquard_tree_reads_as_a_dataset_and_trains_the_network(tmp_path):
    from dlrobo_grasp.grconvnet import labelled_frames

    root = tmp_path / "Jacquard" / "Samples"
    for k, obj in enumerate(("1a2b", "1a2b", "ffee")):
        rgb, depth, truths = _scene(k)
        jacquard.write_scene(root / obj, f"{k}_{obj}", rgb, depth, depth < 0.58, truths)
    (root / "ffee" / "9_ffee_grasps.txt").write_text("1;1;0;10;5\n")  # no colour or depth: left out, counted
    index = cornell.scan(tmp_path / "Jacquard")
    assert len(index.images) == 3 and index.missing == ["9_ffee_grasps.txt"]
    assert [im.object_id for im in index.images] == [0, 0, 1]  # objects by folder: the object-wise split
    assert cornell.object_wise_folds(index, 2, 0)[0] == cornell.object_wise_folds(index, 2, 0)[1]
    frames, skipped = labelled_frames(index)
    assert skipped == 0 and len(frames) == 3
    rgb, depth, truths = _scene(1)
    assert np.array_equal(frames[1].rgb, rgb) and np.allclose(frames[1].depth, depth, equal_nan=True)
    assert rectangle_metric(frames[1].positives[0], truths, min_iou=0.999)
    model = train(frames, SMALL, 2, batch=2, log=lambda s: None)
    assert model.card["frames"] == 3


def test_the_cli_writes_a_cornell_set_as_jacquard(tmp_path):
    from typer.testing import CliRunner

    from dlrobo.cli import make_app
    from dlrobo.plugins import discover

    source = tmp_path / "cornell"
    source.mkdir()
    rgb, depth, truths = _scene()
    points = cornell.camera_points(depth, type("K", (), {"fx": 100.0, "fy": 100.0, "cx": 80.0, "cy": 60.0})())
    big = np.zeros((480, 640, 3), np.uint8)
    big[:120, :160] = rgb
    far = np.full((480, 640, 3), np.nan, np.float32)
    far[:120, :160] = points
    import cv2

    cv2.imwrite(str(source / "pcd0007r.png"), big[..., ::-1])
    cornell.write_pcd(source / "pcd0007.txt", far)
    cornell.write_rectangles(source / "pcd0007cpos.txt", truths)
    cornell.write_rectangles(source / "pcd0007cneg.txt", [])
    result = CliRunner().invoke(
        make_app(discover(env={})), ["grasp", "dataset", "jacquard", str(source), str(tmp_path / "j")]
    )
    assert result.exit_code == 0, result.output
    index = jacquard.scan(tmp_path / "j")
    assert len(index.images) == 1 and index.images[0].rgb.name == "7_7_RGB.png"  # <number>_<object> in its folder
    back = cornell.read_rectangles(index.images[0].cpos).rectangles
    assert rectangle_metric(back[0], truths, min_iou=0.999)
    assert (index.images[0].rgb.parent / "7_7_mask.png").is_file()


def test_the_fast_forward_gives_the_networks_maps_and_the_query_sizes_the_gripper_without_candidates():
    from dlrobo_grasp.detectors import GraspQuery

    torch.manual_seed(0)
    model = GRModel(GRConvNet(SMALL), {})
    for module in model.net.modules():  # batch-norm statistics of a trained network, not the identity
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    x = torch.randn(2, 4, 64, 64)
    with torch.no_grad():
        assert torch.allclose(model.forward(x), model.net(x), atol=1e-5)
    rgb, depth, _ = _scene()
    mask = depth < 0.58
    query = GraspQuery(rgb, depth, 500.0, None, mask, (0.0, 0.08))
    assert query.opening_range() == pytest.approx((1.0, 0.08 * 500.0 / 0.55))  # at the object's depth
    rows = np.array([[80.0, 60.0, 0.0, 20.0, 10.0], [80.0, 60.0, 0.0, 50.0, 10.0]])
    assert GraspQuery(rgb, depth, 500.0, rows, mask).opening_range() == (20.0, 50.0)
    with pytest.raises(BadInputError, match="candidates or the gripper"):
        GraspQuery(rgb, depth, 500.0, None, mask).opening_range()


def test_a_camera_farther_away_sees_a_narrower_region_so_the_object_keeps_its_trained_size():
    from dataclasses import replace

    from dlrobo_grasp.grconvnet import metric_region

    rgb, depth, truths = _scene()
    region_m = metric_region([LabelledFrame(rgb, depth, truths, focal_px=500.0)], 96)
    assert region_m == pytest.approx(96 * 0.55 / 500.0)
    model = GRModel(GRConvNet(replace(SMALL, region_m=region_m)), {})
    mask = depth < 0.58
    centre, near = model.region(mask, depth, 500.0)
    _, far = model.region(mask, depth * 1.5, 500.0)
    _, farther = model.region(mask, depth * 3, 500.0)
    assert np.allclose(centre, (80.0, 60.0)) and near == pytest.approx(96.0) and far == pytest.approx(64.0)
    assert farther == 39 * 1.25  # never narrower than the object's box (outer pixels 39 apart) with a margin
    assert model.region(mask, depth * 2)[1] == 96.0  # no focal length: the pixel region

"""Rectangle features (sec. 2.4) on hand-checkable frames: alignment, padding mask, normals, scaling."""

import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo_grasp.features import PATCH, RectangleFeatures, rectangle_features
from dlrobo_grasp.rectangles import GraspRectangle

H, W, F = 240, 320, 300.0


def frame(depth_value=1.0):
    rgb = np.full((H, W, 3), 100, np.uint8)
    depth = np.full((H, W), depth_value, np.float32)
    return rgb, depth


def test_alignment_puts_the_opening_axis_along_x():
    rgb, depth = frame()
    # a bright bar perpendicular to the opening axis at the p1 end of a 45-degree rectangle
    rect = GraspRectangle.from_center(160, 120, np.deg2rad(45), opening=60, jaw=60)
    end = rect.center + 25 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    yy, xx = np.mgrid[0:H, 0:W]
    along = (xx - end[0]) * np.cos(np.pi / 4) + (yy - end[1]) * np.sin(np.pi / 4)
    rgb[np.abs(along) < 3] = 255
    f = rectangle_features(rgb, depth, rect, F)
    y = f.values[1]
    assert y[:, -4:].mean() > y[:, :4].mean() + 0.3  # the bar lands at the right edge (a gripper plate)
    assert y[:, PATCH // 2].mean() < 0.5


def test_aspect_ratio_is_kept_and_padding_masked():
    rgb, depth = frame()
    f = rectangle_features(rgb, depth, GraspRectangle.from_center(160, 120, 0.0, opening=80, jaw=20), F)
    rows = f.mask[1].any(axis=1)
    assert rows.sum() == 6 and rows[9:15].all()  # 80 x 20 -> 24 x 6, centred vertically
    assert f.mask[1].any(axis=0).all()  # the full width is used
    assert np.all(f.values[:, ~f.mask[1]] == 0)


def test_flat_surface_has_vertical_normals_and_a_tilted_one_leans():
    rgb, depth = frame()
    rect = GraspRectangle.from_center(160, 120, 0.0, opening=40, jaw=40)
    flat = rectangle_features(rgb, depth, rect, F)
    assert np.allclose(flat.values[6][flat.mask[6]], 1.0, atol=1e-5)
    xx = np.arange(W, dtype=np.float32)[None, :].repeat(H, 0)
    tilted = 1.0 + (xx - 160) * (1.0 / F)  # depth grows by one pixel's footprint per pixel: 45 degrees
    t = rectangle_features(rgb, tilted, rect, F)
    nx = t.values[4][t.mask[4]]
    assert np.median(nx) == pytest.approx(-np.sqrt(0.5), abs=0.05)
    # normals are relative to the gripper: through a rectangle turned by 90 degrees the lean is along y
    turned = rectangle_features(rgb, tilted, GraspRectangle.from_center(160, 120, np.pi / 2, 40, 40), F)
    assert np.median(turned.values[4][turned.mask[4]]) == pytest.approx(0.0, abs=0.05)
    assert abs(np.median(turned.values[5][turned.mask[5]])) == pytest.approx(np.sqrt(0.5), abs=0.05)


def test_missing_depth_is_masked_and_depth_whitened():
    rgb, depth = frame()
    depth[110:130, 150:170] = np.nan
    depth[100:110, 140:180] = 1.05
    f = rectangle_features(rgb, depth, GraspRectangle.from_center(160, 120, 0.0, 40, 40), F)
    assert f.mask[1].all() and not f.mask[0].all() and not (f.mask[4] & ~f.mask[0]).any()  # normals need depth
    d = f.values[0][f.mask[0]]
    assert abs(d.mean()) < 1e-4 and np.all(np.isfinite(f.values))


def test_mask_scaling_is_capped():
    mask = np.zeros((7, PATCH, PATCH), bool)
    mask[:, :, :12] = True  # half visible in every modality
    mask[0] = False
    mask[0, :, :20] = True  # depth 20/24 visible
    psi = RectangleFeatures(np.ones((7, PATCH, PATCH), np.float32), mask).scaling()
    assert psi[1, 0, 0] == pytest.approx(1 / 0.6)  # colour: 1/0.5 capped at 1/0.6
    assert psi[0, 0, 0] == pytest.approx(24 / 20)


def test_degenerate_rectangles_are_refused():
    rgb, depth = frame()
    with pytest.raises(BadInputError):
        rectangle_features(rgb, depth, GraspRectangle.from_center(10, 10, 0.0, 0.2, 5), F)

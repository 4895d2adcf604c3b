"""The detection search space: background subtraction, gripper limits and object coverage."""

import numpy as np
import pytest
from shapely.geometry import box as shapely_box

from dlrobo.errors import BadInputError
from dlrobo_grasp.rectangles import GraspRectangle
from dlrobo_grasp.search import ANGLES_DEG, candidates, object_mask

F = 580.0


def scene():
    rgb = np.full((480, 640, 3), 200, np.uint8)
    background = rgb.copy()
    rgb[200:260, 250:400] = (40, 40, 200)  # the object, 150 x 60 px
    rgb[50:54, 50:54] = (0, 0, 0)  # a speck: smaller, so not the object
    return rgb, background, np.full((480, 640), 0.8, np.float32)


def test_background_subtraction_keeps_the_largest_blob_padded():
    rgb, background, _ = scene()
    obj = object_mask(rgb, background)
    assert obj.mask.sum() == 150 * 60 and not obj.mask[50, 50]
    assert obj.box == (230, 180, 420, 280)
    with pytest.raises(BadInputError, match="no object"):
        object_mask(background, background)
    with pytest.raises(BadInputError, match="does not match"):
        object_mask(rgb, background[:10])


def tilted_table(h: int = 480, w: int = 640) -> np.ndarray:
    """Depth of a table plane n . X = 0.6 m seen by a pinhole camera looking down at it at an angle."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    n = np.array([0.1, 0.6, 0.8]) / np.linalg.norm([0.1, 0.6, 0.8])
    return (0.6 / (n[0] * (u - w / 2) / F + n[1] * (v - h / 2) / F + n[2])).astype(np.float32)


def test_without_a_background_the_object_is_what_stands_on_the_table_plane():
    depth = tilted_table()
    assert depth.max() - depth.min() > 0.2  # the table's near edge is 20 cm nearer than its far edge
    depth[200:260, 250:400] -= 0.03  # a 3 cm tall object, 150 x 60 px
    depth[50:54, 50:54] -= 0.03  # a speck
    depth[300:340, 100:140] = np.nan  # missing returns are neither table nor object
    depth[400:420, 500:560] = 0.0
    rng = np.random.default_rng(0)
    depth += rng.normal(0, 0.001, depth.shape).astype(np.float32)  # 1 mm noise
    obj = object_mask(np.zeros((480, 640, 3), np.uint8), None, depth)
    assert obj.mask.sum() == 150 * 60 and obj.box == (230, 180, 420, 280)
    with pytest.raises(BadInputError, match="no object"):
        object_mask(np.zeros((480, 640, 3), np.uint8), None, tilted_table())
    with pytest.raises(BadInputError, match="too few valid depth"):
        object_mask(np.zeros((480, 640, 3), np.uint8), None, np.full((480, 640), np.nan, np.float32))


@pytest.mark.parametrize("span", [(0.0, 0.08), (0.04, 0.08), (0.0, 0.04)])  # PR2; Baxter wide, thin
def test_candidates_respect_the_gripper_and_cover_the_object(span):
    rgb, background, depth = scene()
    obj = object_mask(rgb, background)
    c = candidates(obj, depth, F, span)
    lo, hi = span
    opening_m = c[:, 3] * 0.8 / F
    assert np.all((opening_m >= lo - 1e-9) & (opening_m <= hi + 1e-9))
    assert np.all(c[:, 3] >= c[:, 4])
    assert set(np.round(np.rad2deg(c[:, 2])).astype(int) % 180) <= {a % 180 for a in ANGLES_DEG}
    target = shapely_box(250, 200, 400, 260)
    rng = np.random.default_rng(0)
    for row in c[rng.choice(len(c), 50, replace=False)]:
        poly = GraspRectangle.from_center(*row).polygon()
        assert poly.intersection(target).area / poly.area >= 0.4  # >= 0.5 on the pixel grid, up to rounding


def test_candidates_are_every_admissible_rectangle_in_order():
    """The search's loop against a plain numpy statement of the rule, rectangle by rectangle."""
    import cv2

    from dlrobo_grasp.search import MIN_OBJECT_FRACTION, SIZES_PX, STRIDE_PX, _rotation

    rgb, background, depth = scene()
    obj = object_mask(rgb, background)
    x0, y0, x1, y1 = obj.box
    cx, cy = (a.ravel() for a in np.meshgrid(np.arange(x0, x1, STRIDE_PX) + 0.5, np.arange(y0, y1, STRIDE_PX) + 0.5))
    z = depth[cy.astype(int), cx.astype(int)]
    h, w = obj.mask.shape
    expected = []
    for angle in np.deg2rad(ANGLES_DEG) % np.pi:
        m = _rotation(angle, (w / 2.0, h / 2.0))
        integral = cv2.integral(cv2.warpAffine(obj.mask.astype(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST))
        for o, j in [(o, j) for o in SIZES_PX for j in SIZES_PX if o >= j]:
            for x, y, d in zip(cx, cy, z, strict=True):
                rx, ry = m[0, 0] * x + m[0, 1] * y + m[0, 2], m[1, 0] * x + m[1, 1] * y + m[1, 2]
                a0, a1 = (int(np.clip(np.round(rx + sign * o / 2), 0, w)) for sign in (-1, 1))
                b0, b1 = (int(np.clip(np.round(ry + sign * j / 2), 0, h)) for sign in (-1, 1))
                inside = integral[b1, a1] - integral[b0, a1] - integral[b1, a0] + integral[b0, a0]
                if 0.0 <= o * np.float64(d) / F <= 0.08 and inside >= MIN_OBJECT_FRACTION * o * j:
                    expected.append((x, y, angle, o, j))
    assert 0 < len(expected) < len(ANGLES_DEG) * 45 * len(cx) / 2  # some admitted, most not
    assert np.array_equal(candidates(obj, depth, F), np.array(expected, np.float32))


def test_far_object_admits_no_wide_pr2_grasp_in_pixels():
    rgb, background, depth = scene()
    near = candidates(object_mask(rgb, background), depth, F)
    far = candidates(object_mask(rgb, background), depth * 3, F)
    assert far[:, 3].max() < near[:, 3].max()
    with pytest.raises(BadInputError, match="gripper span"):
        candidates(object_mask(rgb, background), depth, F, (0.08, 0.0))


def test_the_table_plane_finds_the_shipped_frames_object_without_its_background():
    from dlrobo.frames import read_colour
    from dlrobo_grasp.commands import SAMPLE, _read_depth

    rgb, depth = read_colour(SAMPLE / "sample_rgb.png"), _read_depth(SAMPLE / "sample_depth.png")
    by_plane = object_mask(rgb, None, depth).mask
    by_background = object_mask(rgb, read_colour(SAMPLE / "sample_background.png"), depth).mask
    overlap = (by_plane & by_background).sum() / (by_plane | by_background).sum()
    assert overlap > 0.85  # what the 1 cm margin leaves out: the object's lowest centimetre


def test_depth_files_are_read_in_their_units_and_implausible_ones_refused(tmp_path):
    import cv2

    from dlrobo_grasp.commands import _read_depth

    mm = np.full((48, 64), 812, np.uint16)
    mm[0, 0] = 0  # a missing return
    cv2.imwrite(str(tmp_path / "mm.png"), mm)
    cv2.imwrite(str(tmp_path / "m.tiff"), mm.astype(np.float32) / 1000.0)
    for name in ("mm.png", "m.tiff"):
        depth = _read_depth(tmp_path / name)
        assert np.isnan(depth[0, 0]) and np.allclose(depth[1:], 0.812)
    cv2.imwrite(str(tmp_path / "mm.tiff"), mm.astype(np.float32))  # millimetres where metres belong
    with pytest.raises(BadInputError, match="millimetres in a float TIFF"):
        _read_depth(tmp_path / "mm.tiff")
    cv2.imwrite(str(tmp_path / "8bit.png"), (mm // 4).astype(np.uint8))
    with pytest.raises(BadInputError, match="uint8"):
        _read_depth(tmp_path / "8bit.png")
    cv2.imwrite(str(tmp_path / "colour.png"), np.zeros((48, 64, 3), np.uint16))
    with pytest.raises(BadInputError, match="single-channel"):
        _read_depth(tmp_path / "colour.png")


def test_an_object_of_the_tables_colour_is_found_by_the_backgrounds_depth():
    rgb = np.full((480, 640, 3), 200, np.uint8)  # a white object on a white table
    background_depth = np.full((480, 640), 0.8, np.float32)
    depth = background_depth.copy()
    depth[200:260, 250:400] = 0.77  # 3 cm nearer
    depth[10:14, 10:14] = np.nan  # a missing return is not an object
    with pytest.raises(BadInputError, match="no object found"):
        object_mask(rgb, rgb.copy(), depth)
    found = object_mask(rgb, rgb.copy(), depth, background_depth)
    assert found.mask.sum() == 60 * 150 and found.mask[230, 300]
    depth[200:260, 250:400] = 0.795  # 5 mm is sensor noise, not an object
    with pytest.raises(BadInputError, match="no object found"):
        object_mask(rgb, rgb.copy(), depth, background_depth)

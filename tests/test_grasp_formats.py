"""Grasp rectangles, the detection metrics and the Cornell file formats, on fixtures written here."""

import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo_grasp import cornell
from dlrobo_grasp.rectangles import GraspRectangle, angle_difference, iou, point_metric, rectangle_metric


def test_rectangle_geometry_follows_the_corner_convention():
    r = GraspRectangle.from_center(100, 50, np.deg2rad(30), opening=40, jaw=10)
    assert np.allclose(r.center, [100, 50])
    assert r.angle == pytest.approx(np.deg2rad(30)) and r.opening == pytest.approx(40) and r.jaw == pytest.approx(10)
    # p0 -> p1 is the opening axis: a file listing the same corners from p1 reads the jaw as the opening
    rotated = GraspRectangle(np.roll(r.corners, -1, axis=0))
    assert rotated.opening == pytest.approx(10) and rotated.jaw == pytest.approx(40)


def test_angle_difference_wraps_at_180_degrees():
    deg = np.deg2rad
    assert np.rad2deg(angle_difference(deg(89), deg(-89))) == pytest.approx(2)
    assert np.rad2deg(angle_difference(deg(0), deg(179))) == pytest.approx(1)
    assert np.rad2deg(angle_difference(deg(10), deg(100))) == pytest.approx(90)


def test_iou_of_known_overlaps():
    a = GraspRectangle.from_center(0, 0, 0.0, 2, 1)
    assert iou(a, a) == pytest.approx(1.0)
    assert iou(a, GraspRectangle.from_center(0, 0, np.pi / 2, 2, 1)) == pytest.approx(1 / 3)  # a cross
    assert iou(a, GraspRectangle.from_center(1, 0, 0.0, 2, 1)) == pytest.approx(1 / 3)  # shifted half
    assert iou(a, GraspRectangle.from_center(10, 0, 0.0, 2, 1)) == 0.0


def test_rectangle_metric_accepts_the_plus_minus_90_pair_and_rejects_over_30_degrees():
    truth = GraspRectangle.from_center(50, 50, np.deg2rad(-89), 40, 20)
    assert rectangle_metric(GraspRectangle.from_center(50, 50, np.deg2rad(89), 40, 20), [truth])
    turned = GraspRectangle.from_center(50, 50, np.deg2rad(-89 + 35), 40, 20)
    assert iou(turned, truth) > 0.25 and not rectangle_metric(turned, [truth])
    far = GraspRectangle.from_center(90, 50, np.deg2rad(-89), 40, 20)
    assert not rectangle_metric(far, [truth]) and rectangle_metric(far, [truth, far])


def test_point_metric_uses_centres_only():
    truth = GraspRectangle.from_center(50, 50, 0.0, 40, 20)
    assert point_metric(GraspRectangle.from_center(55, 50, 1.0, 10, 10), [truth], max_distance_px=10)
    assert not point_metric(GraspRectangle.from_center(65, 50, 0.0, 40, 20), [truth], max_distance_px=10)


def write_fixture(root, number, points, positives, negatives, object_id, nan_rectangles=0):
    import cv2

    folder = root / "01"
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"pcd{number:04d}r.png"), np.full((cornell.HEIGHT, cornell.WIDTH, 3), 90, np.uint8))
    cornell.write_pcd(folder / f"pcd{number:04d}.txt", points)
    cornell.write_rectangles(folder / f"pcd{number:04d}cpos.txt", positives)
    path = cornell.write_rectangles(folder / f"pcd{number:04d}cneg.txt", negatives)
    with path.open("a") as fh:
        fh.write("NaN NaN\n10 10\n20 10\n20 20\n" * nan_rectangles)
    with (folder / "z.txt").open("a") as fh:
        fh.write(f"{number} {object_id} toy duck\n")
    cv2.imwrite(str(folder / "pcdb_0001.png"), np.zeros((4, 4, 3), np.uint8))
    with (folder / "backgroundMapping.txt").open("a") as fh:
        fh.write(f"pcd{number:04d}r.png pcdb_0001.png\n")


def test_cornell_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    points = np.full((cornell.HEIGHT, cornell.WIDTH, 3), np.nan, np.float32)
    points[100:300, 200:400] = rng.uniform(-1, 2, (200, 200, 3))
    positives = [GraspRectangle.from_center(320, 240, 0.4, 60, 20), GraspRectangle.from_center(300, 200, 2.0, 30, 15)]
    negatives = [GraspRectangle.from_center(100, 100, 1.0, 80, 20)]
    write_fixture(tmp_path, 100, points, positives, negatives, object_id=7, nan_rectangles=2)
    write_fixture(tmp_path, 101, points, positives[:1], [], object_id=7)
    index = cornell.scan(tmp_path)
    assert [im.number for im in index.images] == [100, 101] and index.missing == []
    image = index.images[0]
    assert image.object_id == 7 and image.background is not None and image.background.name == "pcdb_0001.png"
    back = cornell.read_pcd(image.pcd)
    assert np.array_equal(np.isnan(back), np.isnan(points))
    assert np.nanmax(np.abs(back - points)) < 1e-6  # written as millimetres with 4 decimals
    read_pos = cornell.read_rectangles(image.cpos)
    assert read_pos.skipped_nan == 0 and len(read_pos.rectangles) == 2
    assert np.allclose(read_pos.rectangles[0].corners, positives[0].corners, atol=0.01)
    read_neg = cornell.read_rectangles(image.cneg)
    assert len(read_neg.rectangles) == 1 and read_neg.skipped_nan == 2
    rng_img = cornell.range_image(back)
    assert rng_img[150, 250] == pytest.approx(float(np.linalg.norm(points[150, 250])), rel=1e-5)


def test_object_wise_folds_keep_an_object_together(tmp_path):
    items = [cornell.CornellImage(n, *(tmp_path / f"{n}.{k}" for k in "abcd"), object_id=n // 3) for n in range(30)]
    folds = cornell.object_wise_folds(cornell.CornellIndex(items), folds=5)
    for obj in range(10):
        assert len({folds[n] for n in range(30) if n // 3 == obj}) == 1
    assert sorted(set(folds)) == [0, 1, 2, 3, 4]
    image_folds = cornell.image_wise_folds(cornell.CornellIndex(items), folds=5)
    assert [image_folds.count(f) for f in range(5)] == [6] * 5


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 2\n3 4\n5 6\n7 8\n9 10\n", "whole number"),
        ("1 2\n3 four\n5 6\n7 8\n", "expected 'x y'"),
    ],
)
def test_malformed_rectangle_files_are_clear_errors(tmp_path, text, message):
    path = tmp_path / "pcd0001cpos.txt"
    path.write_text(text)
    with pytest.raises(BadInputError, match=message):
        cornell.read_rectangles(path)


def test_malformed_point_clouds_are_clear_errors(tmp_path):
    binary = tmp_path / "b.txt"
    binary.write_text("FIELDS x y z rgb index\nDATA binary\n")
    with pytest.raises(BadInputError, match="only ASCII"):
        cornell.read_pcd(binary)
    no_index = tmp_path / "n.txt"
    no_index.write_text("FIELDS x y z\nDATA ascii\n1 2 3\n")
    with pytest.raises(BadInputError, match="lack"):
        cornell.read_pcd(no_index)
    garbage = tmp_path / "g.txt"
    garbage.write_text("FIELDS x y z rgb index\nDATA ascii\n1 2 3 0 x\n")
    with pytest.raises(BadInputError, match="malformed"):
        cornell.read_pcd(garbage)
    with pytest.raises(BadInputError, match="no Cornell images"):
        cornell.scan(tmp_path)


def test_depth_image_is_z_for_camera_frame_files_and_range_for_cornell_files(tmp_path):
    points = np.full((cornell.HEIGHT, cornell.WIDTH, 3), np.nan, np.float32)
    points[10, 20] = (0.3, 0.4, 1.2)
    ours = cornell.write_pcd(tmp_path / "pcd0001.txt", points)
    assert cornell.depth_image(ours)[10, 20] == pytest.approx(1.2)
    theirs = tmp_path / "pcd0002.txt"  # a real Cornell header: no dlrobo line, robot-base millimetres
    theirs.write_text(
        "# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\n"
        "COUNT 1 1 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n"
        f"1924.064 -647.111 -119.4176 0 {10 * 640 + 20}\n"
    )
    assert cornell.depth_image(theirs)[10, 20] == pytest.approx(
        np.linalg.norm([1.924064, -0.647111, -0.1194176]), rel=1e-5
    )


def test_a_directory_without_usable_cases_says_what_it_read(tmp_path):
    from dlrobo_grasp.training import load_cases

    points = np.full((cornell.HEIGHT, cornell.WIDTH, 3), np.nan, np.float32)
    points[100:300, 200:400] = (0.0, 0.0, 0.7)
    write_fixture(tmp_path, 100, points, [GraspRectangle.from_center(300, 200, 0.4, 60, 20)], [], object_id=1)
    write_fixture(tmp_path, 101, points, [], [], object_id=2, nan_rectangles=1)
    (tmp_path / "01" / "pcd0101.txt").write_text("not a point cloud")  # one image unreadable
    with pytest.raises(BadInputError, match=r"read 1 positive and 0 negative from 1 of 2 images \(1 unreadable"):
        load_cases(cornell.scan(tmp_path))


def test_every_skip_of_reading_a_directory_is_counted_in_one_note(tmp_path):
    import cv2

    from dlrobo_grasp.training import load_cases, skipped_note

    points = np.full((cornell.HEIGHT, cornell.WIDTH, 3), np.nan, np.float32)
    points[100:300, 200:400] = (0.0, 0.0, 0.7)
    on, off = GraspRectangle.from_center(300, 200, 0.4, 60, 20), GraspRectangle.from_center(300, 200, 1.0, 60, 20)
    write_fixture(tmp_path, 100, points, [on], [off], object_id=1, nan_rectangles=2)
    cv2.imwrite(str(tmp_path / "01" / "pcd0102r.png"), np.zeros((4, 4, 3), np.uint8))  # no cloud, no cpos
    with (tmp_path / "01" / "z.txt").open("a") as fh:
        fh.write("one two\n")
    with (tmp_path / "01" / "backgroundMapping.txt").open("a") as fh:
        fh.write("pcd0100r.png\n")
    index = cornell.scan(tmp_path)
    note = skipped_note(index, load_cases(index))
    assert note == (
        "skipped 2 NaN rectangles, 0 unreadable images, 1 images lacking their point cloud or cpos file, "
        "2 malformed lines of z.txt or backgroundMapping.txt"
    )


def test_orderings_are_measured_as_paired_differences_with_an_interval():
    from dlrobo_grasp.report import ORDERINGS, comparisons

    rng = np.random.default_rng(0)
    same = rng.random(200) < 0.8
    det = {name: {"image_rect": same.astype(float).tolist()} for pair in ORDERINGS for name in pair}
    better, worse = ORDERINGS[-1]
    det[worse] = {"image_rect": (same & (rng.random(200) < 0.7)).astype(float).tolist()}  # loses ~24% of hits
    det[better]["object_rect"] = [1.0, 0.0]  # no partner on the other row: not compared
    rows = {(c["better"], c["worse"]): c for c in comparisons(det)}
    clear = rows[(better, worse)]["image_rect"]
    assert clear["difference"] > 0.15 and clear["ci95"][0] > 0.1 and clear["images"] == 200
    tie = rows[ORDERINGS[0]]["image_rect"]  # identical per-image outcomes: no difference, no spread
    assert tie["difference"] == 0.0 and tie["ci95"] == [0.0, 0.0]
    assert "object_rect" not in rows[(better, worse)]


def test_the_missing_depth_probe_removes_depth_in_seeded_blobs_from_the_cases(tmp_path):
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "studies"
    sys.path.insert(0, str(script))
    try:
        from grasp_missing_depth import holes, load_holed, projector_shadow, visible_depth
    finally:
        sys.path.pop(0)
    mask = holes((480, 640), 0.3, 6.0, seed=3)
    assert abs(mask.mean() - 0.3) < 0.01 and np.array_equal(mask, holes((480, 640), 0.3, 6.0, seed=3))
    assert not np.array_equal(mask, holes((480, 640), 0.3, 6.0, seed=4)) and not holes((480, 640), 0.0, 6.0, 3).any()
    import cv2

    assert cv2.connectedComponents(mask.astype(np.uint8))[0] < 0.01 * mask.sum()  # blobs, not scattered pixels
    points = np.full((cornell.HEIGHT, cornell.WIDTH, 3), np.nan, np.float32)
    yy, xx = np.mgrid[0 : cornell.HEIGHT, 0 : cornell.WIDTH]
    points[..., 0], points[..., 1], points[..., 2] = (xx - 320) * 1e-3, (yy - 240) * 1e-3, 0.7
    rects = [GraspRectangle.from_center(x, 240, 0.4, 60, 20) for x in (200, 320, 440)]
    write_fixture(tmp_path, 100, points, rects[:2], rects[2:], object_id=1)
    index = cornell.scan(tmp_path)
    whole, holed = load_holed(index, [0], 0.0, 6.0), load_holed(index, [0], 0.4, 6.0)
    assert visible_depth(whole) == 1.0 and 0.2 < visible_depth(holed) < 0.9
    assert np.array_equal(whole.masks[:, 1:4], holed.masks[:, 1:4])  # colour untouched
    depth = np.full((4, 200), 0.7)
    depth[:, 100:140] = 0.6  # a 10 cm tall box on a table 0.7 m away
    depth[2, 120:140] = np.nan  # no depth on part of one row: it casts no shadow there
    shadow = projector_shadow(depth, focal_px=580.0, baseline_m=0.075)
    width = 580.0 * 0.075 * (1 / 0.6 - 1 / 0.7)  # 10.4 px, left of the box (the projector is to the right)
    assert np.array_equal(np.flatnonzero(shadow[0]), np.arange(100 - int(width - 0.5), 100))
    assert not shadow[:, 100:].any() and np.array_equal(shadow[2], shadow[0])  # the box's left part still casts
    assert not projector_shadow(np.full((3, 50), 0.7)).any()  # a flat table: lit everywhere

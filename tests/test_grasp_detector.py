"""The two-stage detector end to end on a synthetic frame: learn a grasp rule, then find a grasp."""

import os
import subprocess
import sys

import numpy as np
import torch

from dlrobo_grasp.detector import UNIT_MODALITY, InputScaler, detect_two_stage, featurize
from dlrobo_grasp.network import GraspNetwork, NetworkConfig, finetune, pretrain
from dlrobo_grasp.rectangles import GraspRectangle, rectangle_metric
from dlrobo_grasp.search import candidates, object_mask

F = 580.0


def bar_frame(angle_deg: float):
    """A raised bar 140 x 30 px at 45 cm from the camera, on a table at 50 cm."""
    rgb = np.full((240, 320, 3), 210, np.uint8)
    depth = np.full((240, 320), 0.50, np.float32)
    bar = GraspRectangle.from_center(160, 120, np.deg2rad(angle_deg), 140, 30).polygon()
    from shapely import contains_xy

    yy, xx = np.mgrid[0:240, 0:320]
    inside = contains_xy(bar, xx + 0.5, yy + 0.5)
    rgb[inside] = (60, 60, 180)
    depth[inside] = 0.45
    return rgb, np.full_like(rgb, 210), depth


def label(row, bar_angle_deg):
    """Graspable: opening across the bar (within 20 deg of its short axis) and centred on it."""
    across = np.deg2rad(bar_angle_deg + 90) % np.pi
    d = abs(row[2] - across) % np.pi
    return float(min(d, np.pi - d) < np.deg2rad(20) and np.hypot(row[0] - 160, row[1] - 120) < 40 and row[3] >= 40)


def test_two_stage_detector_learns_to_grasp_across_a_bar():
    rng = np.random.default_rng(0)
    values, masks, psi, y = [], [], [], []
    for angle in (0, 30, 60, 90, 120, 150):
        rgb, bg, depth = bar_frame(angle)
        rows = candidates(object_mask(rgb, bg), depth, F)
        labels = np.array([label(r, angle) for r in rows])
        pick = np.concatenate([rng.choice(np.flatnonzero(labels == k), 60) for k in (0, 1)])
        v, m, p = featurize(rgb, depth, rows[pick], F)
        values.append(v), masks.append(m), psi.append(p), y.append(labels[pick])
    values, masks, psi, y = map(np.concatenate, (values, masks, psi, y))
    scaler = InputScaler.fit(values, masks)
    x = torch.from_numpy(scaler(values, masks))
    ps = torch.from_numpy(psi.reshape(len(psi), -1))
    nets = []
    for hidden in ((8, 8), (24, 24)):
        net = GraspNetwork(
            x.shape[1],
            UNIT_MODALITY,
            NetworkConfig(hidden=hidden, sparsity=0.01, pretrain_iterations=40, finetune_iterations=150),
        )
        pretrain(net, x, ps)
        finetune(net, x, ps, torch.from_numpy(y).float())
        nets.append(net)
    rgb, bg, depth = bar_frame(45)  # an orientation never seen in training
    rows = candidates(object_mask(rgb, bg), depth, F)
    det = detect_two_stage(nets[0], nets[1], scaler, rgb, depth, rows, F)
    along = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    truths = [
        GraspRectangle.from_center(*(np.array([160, 120]) + t * along), np.deg2rad(135), 60, 20)
        for t in range(-30, 31, 10)
    ]  # like Cornell's labels: grasps across the bar along its length
    assert len(det.reranked) == 100 and det.first_pass.shape == (len(rows),)
    assert rectangle_metric(det.rectangle, truths), (det.rectangle.center, np.rad2deg(det.rectangle.angle))
    wrong_way = [GraspRectangle.from_center(*r.center, np.deg2rad(45), 60, 20) for r in truths]
    assert not rectangle_metric(det.rectangle, wrong_way)


def test_fast_path_scores_equal_the_per_rectangle_reference():
    from dlrobo_grasp.fast import score_fast, score_reference
    from dlrobo_grasp.features import prepare_frame

    rng = np.random.default_rng(1)
    rgb, bg, depth = bar_frame(30)
    rgb = np.clip(rgb.astype(int) + rng.integers(-40, 40, rgb.shape), 0, 255).astype(np.uint8)  # texture
    depth = depth + rng.normal(0, 0.002, depth.shape).astype(np.float32)
    depth[100:110, 150:175] = np.nan  # a hole: masks, psi and normals change near it
    rows = candidates(object_mask(rgb, bg), depth, F)
    x = torch.randn(50, 7 * 24 * 24)
    values = rng.normal(size=(50, 7, 24, 24)).astype(np.float32)
    scaler = InputScaler.fit(values, rng.uniform(size=values.shape) > 0.2)
    net = GraspNetwork(x.shape[1], UNIT_MODALITY, NetworkConfig(hidden=(16, 8), seed=3))
    with torch.no_grad():  # weights large enough that every input matters
        net.w1.normal_(0, 0.1)
        net.w3.normal_(0, 1.0)
    frame = prepare_frame(rgb, depth, F)
    # windows reaching past the image's edges: the colour and depth masks have gaps there
    edges = np.array([[6, 8, 0.3, 90, 40], [315, 236, 1.2, 80, 80], [3, 200, 2.6, 60, 10]], np.float32)
    rows = np.concatenate([edges, rows])
    pick = np.concatenate([[0, 1, 2], 3 + rng.choice(len(rows) - 3, 397, replace=False)])
    fast = score_fast(net, scaler, frame, rows)
    reference = score_reference(net, scaler, frame, rows[pick])
    assert fast.shape == (len(rows),) and fast.std() > 1e-3
    assert np.abs(fast[pick] - reference).max() < 1e-4
    from dlrobo_grasp.fast import DIRECT_MAX

    few = score_fast(net, scaler, frame, rows[pick[:DIRECT_MAX]])  # a few candidates: the one-product path
    assert len(rows) > DIRECT_MAX and np.abs(few - reference[:DIRECT_MAX]).max() < 1e-4
    from dlrobo_grasp.features import features_at

    with torch.no_grad():  # Table 2.3's ablation: no mask-based scaling (psi = 1)
        plain = [features_at(frame, *(float(v) for v in row)) for row in rows[pick[:60]]]
        plain = np.array(
            [torch.sigmoid(net(torch.from_numpy(scaler(f.values[None], f.mask[None])))).item() for f in plain]
        )
    unscaled = score_fast(net, scaler, frame, rows, mask_scaling=False)[pick[:60]]
    assert np.abs(unscaled - plain).max() < 1e-4 and np.abs(unscaled - reference[:60]).max() > 1e-3
    few = score_fast(net, scaler, frame, rows[pick[:60]], mask_scaling=False)
    assert np.abs(few - plain).max() < 1e-4
    from dlrobo_grasp.fast import patches

    values, masks = patches(frame, rows[pick[:40]])
    from dlrobo_grasp.fast import windows

    shared = patches(frame, rows[pick[:40]], windows(frame, rows).subset(pick[:40]))  # as eval does it
    assert np.array_equal(shared[0], values) and np.array_equal(shared[1], masks)
    for k, row in enumerate(rows[pick[:40]]):
        one = features_at(frame, *(float(v) for v in row))
        assert np.array_equal(masks[k], one.mask)
        assert np.allclose(values[k], one.values, atol=1e-4)


def test_every_jaw_band_is_a_prefix_of_the_centre_out_rows():
    """The fast path sums a band of h rows as the first h rows of CENTRE_OUT: true of every band size."""
    from dlrobo_grasp.fast import CENTRE_OUT
    from dlrobo_grasp.features import PATCH, bands
    from dlrobo_grasp.search import SIZES_PX

    assert sorted(CENTRE_OUT) == list(range(PATCH))
    sizes = np.array([(o, j) for o in SIZES_PX for j in SIZES_PX if o >= j], np.float64)
    for _, _, y0, h in bands(sizes[:, 0], sizes[:, 1]):
        assert set(CENTRE_OUT[:h]) == set(range(y0, y0 + h)), (y0, h)


def test_first_layer_kernels_are_kept_until_the_weights_or_the_scaler_change():
    from dlrobo_grasp.fast import _kernels

    rng = np.random.default_rng(0)
    values = rng.normal(size=(20, 7, 24, 24)).astype(np.float32)
    scaler = InputScaler.fit(values, rng.uniform(size=values.shape) > 0.2)
    other = InputScaler.fit(values + 1, rng.uniform(size=values.shape) > 0.2)
    net = GraspNetwork(7 * 24 * 24, UNIT_MODALITY, NetworkConfig(hidden=(8, 4), seed=1))
    first = _kernels(net, scaler)
    assert _kernels(net, scaler) is first
    with torch.no_grad():
        net.w1.add_(0.5)  # as an optimiser's step does
    stepped = _kernels(net, scaler)
    assert stepped is not first
    assert not torch.equal(stepped.products["colour"], first.products["colour"])
    net.load_state_dict({**net.state_dict(), "w1": torch.zeros_like(net.w1)})
    loaded = _kernels(net, scaler)
    assert loaded is not stepped and not loaded.products["depth"].any()
    assert _kernels(net, other) is not loaded


def test_hand_features_equal_a_patch_by_patch_reference():
    """The SVM baseline's 77 features (evaluate's docstring), computed plainly for each patch."""
    from dlrobo_grasp.evaluate import hand_features
    from dlrobo_grasp.features import MODALITY_OF_CHANNEL

    rng = np.random.default_rng(2)
    values = rng.normal(0, 1.5, (30, 7, 24, 24)).astype(np.float32)
    values[:, 1] = rng.uniform(0, 1, (30, 24, 24))  # Y in 0..1
    masks = rng.uniform(size=values.shape) > 0.3
    masks[3, :, :10] = False  # 10 rows seen nowhere: the jaw band's share
    masks[4] = False  # nothing seen
    values[5, 0, 2, 2], masks[5, 0, 2, 2] = np.nan, True  # a NaN counts in the last depth bin

    def reference(v, m):
        out, depth_means = [], []
        for cols in (slice(0, 8), slice(8, 16), slice(16, 24)):
            means, stds = [], []
            for c in range(7):
                seen = v[c, :, cols][m[c, :, cols]].astype(np.float64)
                means.append(seen.mean() if seen.size else 0.0)
                stds.append(seen.std() if seen.size else 0.0)
            out += means + stds
            depth_means.append(means[0])
            for c, edges in ((0, [-1.2, -0.4, 0.4, 1.2]), (1, [0.2, 0.4, 0.6, 0.8])):
                seen = v[c, :, cols][m[c, :, cols]]
                bins = [sum(x >= e for e in edges) if x == x else 4 for x in seen]
                out += [bins.count(b) / max(len(seen), 1) for b in range(5)]
        out.append(depth_means[1] - 0.5 * (depth_means[0] + depth_means[2]))
        out.append(m[1].any(axis=1).mean())
        out += [m[r == MODALITY_OF_CHANNEL].mean() for r in range(3)]
        return np.array(out)

    got = hand_features(values, masks)
    assert got.shape == (30, 77)
    want = np.stack([reference(v, m) for v, m in zip(values, masks, strict=True)])
    finite = np.isfinite(want)
    assert np.array_equal(finite, np.isfinite(got)) and np.allclose(got[finite], want[finite], atol=1e-5)
    assert want[3, 73] == 14 / 24 and not want[4].any() and np.isnan(want[5, 0])  # the cases are exercised


def test_the_numba_kernels_leave_torchs_thread_count_alone():
    """numba's OpenMP layer reset the thread count torch shares (1 became 2 after a kernel); in a fresh
    process, since the layer is chosen once per process."""
    code = (
        "import numba, numpy as np, torch\n"
        "from dlrobo_grasp.evaluate import hand_features\n"
        "torch.set_num_threads(1)\n"
        "print(torch.get_num_threads())\n"  # as the eval does: with the omp layer this read made it 2 after
        "hand_features(np.zeros((64, 7, 24, 24), np.float32), np.ones((64, 7, 24, 24), bool))\n"
        "print(torch.get_num_threads(), numba.threading_layer())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "1", "workqueue"]


def test_plate_score_maps_keep_the_best_score_at_each_plate_centre():
    from dlrobo_grasp.detector import plate_score_maps

    rows = np.array(
        [
            [50, 40, 0.0, 20, 10],  # plates at (40, 40) and (60, 40)
            [50, 40, np.pi, 20, 10],  # the same grasp turned round: left is still the smaller x
            [60, 60, np.pi / 2, 30, 10],  # vertical: plates at (60, 45) and (60, 75), left the smaller y
            [5, 5, 0.0, 40, 10],  # its left plate lies off the image
        ]
    )
    left, right = plate_score_maps(rows, np.array([0.3, 0.8, 0.5, 0.9]), (100, 120), radius_px=2)
    assert left[40, 40] == np.float32(0.8) and right[40, 60] == np.float32(0.8)  # the higher of the pair
    assert left[45, 60] == np.float32(0.5) and right[75, 60] == np.float32(0.5)
    assert right[5, 25] == np.float32(0.9) and left[5, 0] == 0.0
    assert left[42, 40] == np.float32(0.8) and left[40, 43] == 0.0  # within the radius only
    assert left[40, 60] == 0.0 and right[40, 40] == 0.0


def test_a_frame_of_another_width_is_searched_at_640_px_and_answered_in_its_own_pixels(tmp_path):
    import cv2

    from dlrobo_grasp.commands import SAMPLE, detect

    rgb, depth = SAMPLE / "sample_rgb.png", SAMPLE / "sample_depth.png"
    big_rgb, big_depth = tmp_path / "rgb.png", tmp_path / "depth.png"
    for src, dst, flags in ((rgb, big_rgb, cv2.IMREAD_COLOR), (depth, big_depth, cv2.IMREAD_UNCHANGED)):
        cv2.imwrite(
            str(dst), cv2.resize(cv2.imread(str(src), flags), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        )
    shown = tmp_path / "grasp.png"
    pr2 = ("pr2 standard", (0.0, 0.08))
    native = detect(rgb, depth, None, pr2, ("lenz2016", None), None, None)
    doubled = detect(big_rgb, big_depth, None, pr2, ("lenz2016", None), None, shown)
    # area averaging and nearest-neighbour sampling undo the enlargement exactly: the same search, twice the pixels
    assert doubled["searched_size"] == [640, 480] and doubled["focal_px"] == 2 * native["focal_px"] == 1160.0
    assert doubled["candidates"] == native["candidates"]
    assert np.allclose(doubled["rectangle"], 2 * np.array(native["rectangle"]), atol=0.02)
    assert cv2.imread(str(shown)).shape == (960, 1280, 3)

"""The avoid task's pieces on small hand-checkable cases: features, L1 sweep, BP (float and spiking)."""

import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo_avoid.bp import (
    BPSettings,
    build_bp_network,
    chip_reference_bp,
    float_bp,
    log_sigmoid_ramp,
    psi_rates,
    psi_rates_ramp,
    spiking_bp,
)
from dlrobo_avoid.features import CELL, N_FEATURES, feature_names, region_features, region_labels
from dlrobo_avoid.model import FeatureScaler, ObstacleModel, fit_band, fit_model
from dlrobo_neurochip.backend import NeurochipBackend


def stripes(vertical: bool, period: int = 6, size=(80, 96)) -> np.ndarray:
    h, w = size
    coord = np.arange(w if vertical else h)
    wave = (127 + 100 * np.sin(2 * np.pi * coord / period)).astype(np.uint8)
    grey = np.tile(wave, (h, 1)) if vertical else np.tile(wave[:, None], (1, w))
    return np.repeat(grey[..., None], 3, axis=2)


def test_feature_layout_and_names():
    f = region_features(stripes(True))
    assert f.shape == (80 // CELL, 96 // CELL, N_FEATURES) and N_FEATURES == 110 == len(feature_names())
    assert f.dtype == np.float32 and np.all(np.isfinite(f))


def test_features_on_the_thread_pool_are_those_of_one_thread():
    from dlrobo_avoid import features

    rgb = np.random.default_rng(0).integers(0, 256, (80, 96, 3), dtype=np.uint8)
    grid = features.RegionGrid.of(80, 96)
    grey = features._grey(rgb)
    serial = [s for job in features._filter_jobs(grey) for s in features._filter_statistics(grey, job, grid)]
    serial = np.stack(serial + features._colour_features(rgb, grey, grid), axis=-1).astype(np.float32)
    assert np.array_equal(region_features(rgb), serial)  # bit for bit, whatever the jobs' order
    every = np.arange(256, dtype=np.uint8)
    assert np.array_equal(features._unit(every), every.astype(np.float32) / 255.0)  # the one-pass scaling


def _features_and_chip_in_a_child(rgb, out):
    from dlrobo_neurochip.emulator import ChipSpec, run_network

    net = _two_halves()
    run = run_network(net, np.full(net.n_axons, 0.5), 20, spec=ChipSpec(cardinality=8))
    out.put((region_features(rgb).sum(), int(run.neuron_spikes)))


def _two_halves():
    import scipy.sparse as sp

    from dlrobo.spiking import SpikingNetwork
    from dlrobo_neurochip import emulator

    n = emulator.PARALLEL_MIN_NEURONS  # two independent halves: the chip runs them on its two threads
    weights = sp.hstack([sp.eye(n, format="csc") * 40, sp.csc_matrix((n, n))]).tocsc()
    return SpikingNetwork(n, np.full(n, 50), np.zeros(n, int), weights.astype(np.int64), floor=np.zeros(n))


def test_a_forked_child_computes_with_fresh_pools():
    import multiprocessing as mp

    from dlrobo_neurochip.emulator import ChipSpec, run_network

    rgb = np.random.default_rng(1).integers(0, 256, (80, 96, 3), dtype=np.uint8)
    net = _two_halves()
    here = (region_features(rgb).sum(), int(run_network(net, np.full(net.n_axons, 0.5), 20,
                                                        spec=ChipSpec(cardinality=8)).neuron_spikes))  # fmt: skip
    ctx = mp.get_context("fork")  # after the pools' threads exist in this process
    out = ctx.Queue()
    child = ctx.Process(target=_features_and_chip_in_a_child, args=(rgb, out))
    child.start()
    child.join(timeout=120)
    assert child.exitcode == 0, "the child hung or failed"
    assert out.get(timeout=5) == here


def test_gabor_orientation_responds_to_the_matching_edges():
    names = feature_names()
    at = {n: i for i, n in enumerate(names)}
    v, h = region_features(stripes(True)), region_features(stripes(False))
    # vertical stripes vary along x: the 0-degree Gabor (its wave along x) responds, the 90-degree one less
    assert v[..., at["gabor0_o0_abs"]].mean() > 3 * v[..., at["gabor0_o90_abs"]].mean()
    assert h[..., at["gabor0_o90_abs"]].mean() > 3 * h[..., at["gabor0_o0_abs"]].mean()


def test_flat_image_has_no_filter_response_and_its_colour():
    flat = np.zeros((48, 48, 3), np.uint8)
    flat[...] = (255, 0, 0)
    f = region_features(flat)
    names = feature_names()
    filt = [i for i, n in enumerate(names) if n.startswith(("gabor", "dog"))]
    assert np.abs(f[..., filt]).max() < 1e-4
    assert f[..., names.index("r")].mean() == pytest.approx(1.0) and f[..., names.index("g")].max() == 0


def test_bad_images_are_clear_errors():
    with pytest.raises(BadInputError):
        region_features(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(BadInputError):
        region_features(np.zeros((64, 64), np.uint8))


def test_region_label_needs_half_the_pixels():
    mask = np.zeros((40, 40), bool)
    mask[:8, :4] = True  # half of region (0, 0)
    mask[8:16, :3] = True  # less than half of region (1, 0)
    labels = region_labels(mask)
    assert labels[0, 0] and not labels[1, 0] and labels.sum() == 1


@pytest.mark.parametrize("k", [8, 5, 3])
def test_l1_sweep_fits_each_cardinality(k):
    rng = np.random.default_rng(0)
    x = rng.random((3000, N_FEATURES)).astype(np.float32)
    true = np.zeros(N_FEATURES)
    true[:12] = np.linspace(4, 1, 12)
    y = (x @ true + rng.normal(0, 0.5, 3000) > true.sum() / 2).astype(int)
    w, _, beta = fit_band(x, y, k)
    assert 1 <= np.count_nonzero(w) <= k
    assert set(np.flatnonzero(w)) <= set(range(12)), "the weights kept are informative ones"
    assert beta >= 1.0


def test_the_l1_sweep_does_not_depend_on_the_global_random_state():
    rng = np.random.default_rng(6)
    base = rng.random((3000, 5))  # near-copies of 5 features: the L1 solution's support is not unique
    x = np.concatenate([base[:, [i % 5]] + 0.05 * rng.random((3000, 1)) for i in range(N_FEATURES)], axis=1)
    y = (base.sum(axis=1) + rng.normal(0, 0.3, 3000) > 2.5).astype(int)
    fits = []
    for state in (1, 2):
        np.random.seed(state)  # liblinear's shuffling draws its seed from here unless given one
        fits.append(fit_band(x, y, 5))
    assert np.array_equal(fits[0][0], fits[1][0]) and fits[0][1:] == fits[1][1:]


def test_the_refit_on_the_support_undoes_the_shrinkage():
    """At cardinality 3 the L1 penalty is strong; refit on its support, the model is calibrated again
    (mean predicted probability = the positive rate) and finds more of the rare class."""
    from dlrobo_avoid.model import _l1_sweep

    rng = np.random.default_rng(3)
    x = rng.random((4000, N_FEATURES)).astype(np.float32)
    true = np.zeros(N_FEATURES)
    true[:6] = 3.0
    y = (x @ true + rng.normal(0, 0.7, 4000) > 12.0).astype(int)  # about a fifth positive
    w, b, _ = fit_band(x, y, 3)
    w_l1, b_l1, _ = _l1_sweep(x, y, 3, 9)
    assert set(np.flatnonzero(w)) == set(np.flatnonzero(w_l1))

    def prob(w, b):
        return 1 / (1 + np.exp(-(x @ w + b)))

    assert abs(prob(w, b).mean() - y.mean()) < 0.01 < abs(prob(w_l1, b_l1).mean() - y.mean())
    assert ((prob(w, b) > 0.5) & (y == 1)).sum() > ((prob(w_l1, b_l1) > 0.5) & (y == 1)).sum()


@pytest.mark.parametrize("k", [8, 5, 3])
def test_weight_sharing_meets_the_distinct_value_limit_with_every_feature(k):
    """When many features carry the signal, k shared values over all of them beat k features (the chip's
    limit is on distinct values), and the model runs on a chip of cardinality k."""
    from dlrobo_avoid.model import fit_band_shared

    rng = np.random.default_rng(4)
    x = rng.random((4000, N_FEATURES)).astype(np.float32)
    true = np.zeros(N_FEATURES)
    true[:40] = 1.0
    true[40:60] = -0.5
    y = (x @ true + rng.normal(0, 0.5, 4000) > true.sum() / 2).astype(int)
    w, b = fit_band_shared(x, y, k)
    assert np.unique(w[w != 0]).size <= k < np.count_nonzero(w)
    assert np.all(w[40:60] <= 0) and np.all(w[:40] > 0), "the shared levels keep each feature's sign"
    w_l1, b_l1, _ = fit_band(x, y, k)
    accuracy = ((x @ w + b > 0) == y).mean()
    assert accuracy > 0.9 and accuracy > ((x @ w_l1 + b_l1 > 0) == y).mean() + 0.05

    model = ObstacleModel("trees", k, np.tile(w, (3, 1)).astype(np.float32), np.full(3, b, np.float32), np.zeros(3))
    with NeurochipBackend(cardinality=k) as chip:
        _, run, bp = spiking_bp(chip, [model], x[:48].reshape(6, 8, N_FEATURES), BPSettings())
    assert bp.network.distinct_weights_per_neuron().max() <= k and run.neuron_spikes > 0


def test_weight_sharing_of_a_constant_band_is_its_prior():
    from dlrobo_avoid.model import fit_band_shared

    x = np.random.default_rng(5).random((100, N_FEATURES))
    w, b = fit_band_shared(x, np.zeros(100, int), 3)
    assert not w.any() and b < -3


def test_spatially_varying_model_has_three_bands():
    rng = np.random.default_rng(1)
    feats = [rng.random((6, 8, N_FEATURES)).astype(np.float32) for _ in range(4)]
    labels = [f[..., 0] > 0.5 for f in feats]
    model = fit_model("trees", feats, labels, 8, bands=3)
    assert model.weights.shape == (3, N_FEATURES) and np.all(model.nonzero() <= 8)
    assert ((model.logits(feats[0]) > 0) == labels[0]).mean() > 0.9


def test_scaler_maps_onto_unit_rates():
    rng = np.random.default_rng(2)
    data = rng.normal(5, 2, (1000, N_FEATURES)).astype(np.float32)
    scaled = FeatureScaler.fit(data)(data)
    assert scaled.min() == 0.0 and scaled.max() == 1.0


def test_psi_is_the_smoothed_log_sigmoid_and_its_ramp_fits():
    x = np.array([-20.0, -3.0, -1.0, 0.0, 20.0])
    r = psi_rates(x, 0.1)  # log 0.1 = -2.3: both -20 and -3 sit on the smoothing floor
    assert r[0] == r[1] == 0.0 and r[-1] == pytest.approx(1.0, abs=1e-6) and np.all(np.diff(r[1:]) > 0)
    x0, x1 = log_sigmoid_ramp(0.1)
    grid = np.linspace(-6, 3, 200)
    assert x0 < np.log(0.1) + 1 and np.abs(psi_rates_ramp(grid, 0.1) - psi_rates(grid, 0.1)).mean() < 0.06 and x1 > x0


def test_float_bp_fills_an_obstacle_inwards_and_keeps_clear_areas_clear():
    psi = np.zeros((9, 9))
    psi[2:7, 2:7] = 1.0
    psi[4, 4] = 0.2  # a weak local estimate inside the obstacle
    psi[0, 8] = 0.45  # a lone weak response in a clear area
    mu = float_bp(psi, BPSettings())
    assert mu[4, 4] > 0.5 > mu[0, 8]
    assert mu[4, 4] > BPSettings().self_weight * psi[4, 4]


def _model(rng, k=3, bands=3):
    weights = np.zeros((bands, N_FEATURES), np.float32)
    for b in range(bands):
        weights[b, rng.choice(N_FEATURES, k, replace=False)] = rng.normal(0, 6, k)
    return ObstacleModel("trees", k, weights, rng.normal(0, 1, bands).astype(np.float32), np.ones(bands))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spiking_bp_agrees_with_the_float_bp_it_approximates(seed):
    rng = np.random.default_rng(seed)
    scaled = np.clip(rng.random((6, 8, N_FEATURES)) + (np.arange(8) > 3)[None, :, None] * 0.3, 0, 1).astype(np.float32)
    model = _model(rng)
    settings = BPSettings(epsilon=0.1, threshold=0.6)
    with NeurochipBackend() as chip:  # cardinality 3: fits the cited chip as it is
        values, run, bp = spiking_bp(chip, [model], scaled, settings)
    reference = chip_reference_bp(model.logits(scaled), settings)
    agree = (values[0] > 0.6) == (reference > 0.6)
    decided = np.abs(reference - 0.6) > 0.1  # rate quantisation may flip regions right at the threshold
    assert agree[decided].mean() >= 0.95 and agree.mean() >= 0.85
    assert np.abs(values[0] - reference).mean() < 0.1
    assert run.neuron_spikes > 0 and bp.network.distinct_weights_per_neuron().max() <= 3


def test_a_model_beyond_the_chip_cardinality_is_refused():
    rng = np.random.default_rng(3)
    model = _model(rng, k=8)
    scaled = rng.random((6, 8, N_FEATURES)).astype(np.float32)
    with NeurochipBackend() as chip, pytest.raises(BadInputError, match="distinct non-zero weights"):
        spiking_bp(chip, [model], scaled, BPSettings())


def test_bp_network_exports_to_nir_and_runs_the_same(tmp_path):
    from dlrobo_neurochip.emulator import run_network
    from dlrobo_neurochip.nir_io import read_nir, write_nir

    rng = np.random.default_rng(4)
    bp = build_bp_network([_model(rng)], rng.random((5, 5, N_FEATURES)).astype(np.float32), BPSettings(ticks=30))
    back = read_nir(write_nir(bp.network, tmp_path / "bp.nir"))
    a = run_network(bp.network, bp.axon_rates, 30)
    b = run_network(back, bp.axon_rates, 30)
    assert a.spike_counts.tolist() == b.spike_counts.tolist() and a.neuron_spikes > 0


def test_the_mrf_read_out_threshold_is_calibrated_on_the_chip():
    from types import SimpleNamespace

    from dlrobo_avoid.experiment import THRESHOLDS, _fscore, _spiking_scores

    rng = np.random.default_rng(4)
    model = _model(rng)
    ramp = np.linspace(0, 1, 8)[None, :, None]
    scaled = [np.clip(rng.random((6, 8, N_FEATURES)) * 0.5 + ramp * 0.6, 0, 1).astype(np.float32) for _ in range(2)]
    truth = [model.logits(s) > 0.5 for s in scaled]
    frames = SimpleNamespace(labels=truth)
    val = {"trees": [0, 1], "buildings": [], "poles": [], "fences": []}
    settings = BPSettings(epsilon=0.1)
    with NeurochipBackend() as chip:
        score, threshold, spikes = _spiking_scores(frames, scaled, {("trees", 3, 110): model}, val, settings, chip)
        chip_values = np.concatenate([spiking_bp(chip, [model], s, settings)[0][0].ravel() for s in scaled])
    gt = np.concatenate([t.ravel() for t in truth])
    f2 = {t: _fscore(chip_values > t, gt) for t in THRESHOLDS}
    assert threshold in f2 and score == pytest.approx(f2[threshold]) and score >= max(f2.values()) - 1e-12
    assert spikes > 0
    # why the chip needs its own threshold: mid-range beliefs read lower there than in the float BP
    reference = np.concatenate([chip_reference_bp(model.logits(s), settings).ravel() for s in scaled])
    mid = (reference > 0.2) & (reference < 0.9)
    assert mid.sum() >= 5 and chip_values[mid].mean() < reference[mid].mean()


def test_paired_bootstrap_of_the_mrf_gain():
    from dlrobo_avoid.experiment import bootstrap_gain

    same = {"trees": [(5, 10, 10)] * 4, "poles": [(1, 2, 4)] * 3}  # every resample gives the same figures
    better = {"trees": [(8, 10, 10)] * 4, "poles": [(2, 2, 4)] * 3}
    b = bootstrap_gain(same, better, resamples=200)
    assert b["local"]["precision_ci95"] == pytest.approx([0.5, 0.5]) and b["local"]["recall_ci95"] == pytest.approx(
        [0.375] * 2
    )
    assert b["mrf - local"]["precision_ci95"] == pytest.approx([0.4, 0.4])  # (0.8 - 0.5 + 1.0 - 0.5) / 2
    assert b["mrf - local"]["recall_ci95"] == pytest.approx([0.275, 0.275])  # (0.3 + 0.25) / 2
    varied = {"trees": [(0, 5, 5), (5, 5, 5)]}
    low, high = bootstrap_gain(varied, varied, resamples=500)["local"]["recall_ci95"]
    assert low < 0.5 < high and bootstrap_gain(varied, varied)["mrf - local"]["recall_ci95"] == [0.0, 0.0]


def test_region_precision_recall_curves_and_matched_points():
    from dlrobo_avoid.experiment import matched_operating_points, recall_at_precision, region_pr

    truth = {"trees": np.array([1, 1, 0, 0], bool), "poles": np.array([1, 0], bool)}
    scores = {"trees": np.array([0.9, 0.4, 0.6, 0.1]), "poles": np.array([0.7, 0.2])}
    curve = region_pr(scores, truth)
    at = dict(zip(curve["thresholds"], zip(curve["precision"], curve["recall"], strict=True), strict=True))
    assert at[0.5] == pytest.approx((0.75, 0.75))  # trees: 1 of 2 predicted right, 1 of 2 found; poles: 1/1
    assert at[0.3] == pytest.approx(((2 / 3 + 1) / 2, 1.0))
    assert at[0.95] == pytest.approx((0.0, 0.0))  # nothing predicted: precision counts as 0
    assert recall_at_precision(curve, 0.75) == pytest.approx(1.0)  # threshold 0.3 gives 0.83 / 1.0
    assert recall_at_precision(curve, 0.84) == pytest.approx(0.75)  # 0.65: trees 1/1 of 1/2, poles 1/1
    assert np.isnan(recall_at_precision(curve, 1.01))
    rows = [
        {"model": m, "spatially_varying": True, "cardinality": 110, "precision": p, "recall": r}
        for m, p, r in (("local", 0.75, 0.75), ("mrf", (2 / 3 + 1) / 2, 1.0))
    ] + [{"model": "local", "spatially_varying": False, "cardinality": 110, "precision": 0.0, "recall": 0.0}]
    m = matched_operating_points({"local": curve, "mrf": curve}, rows)
    assert m["mrf_recall_at_local_precision"] == pytest.approx(1.0)
    assert m["local_recall_at_mrf_precision"] == pytest.approx(1.0)
    assert m["operating_points"]["local"] == {"precision": 0.75, "recall": 0.75}


def test_error_anatomy_counts_boundary_misses_holes_and_specks():
    from dlrobo_avoid.experiment import error_anatomy

    gt = np.zeros((5, 6), bool)
    gt[1:4, 1:4] = True  # a 3x3 obstacle
    pred = gt.copy()
    pred[2, 2] = False  # a hole in the middle: 4 predicted neighbours, not on the boundary
    pred[1, 3] = False  # a miss at the obstacle's corner: boundary, 2 predicted neighbours
    pred[4, 5] = True  # a speck far away: isolated, not on the boundary
    pred[2, 4] = True  # a false alarm beside the obstacle: on the boundary, 1 predicted neighbour
    a = error_anatomy({"trees": [(pred, gt)], "poles": [(gt, gt)]})
    t = a["per_class"]["trees"]
    assert t["positives"] == 9 and t["misses"] == 2 and t["misses_on_boundary"] == 1 and t["fillable_misses"] == 1
    assert t["false_alarms"] == 2 and t["false_alarms_on_boundary"] == 1 and t["isolated_false_alarms"] == 2
    assert t["fillable_recall"] == pytest.approx(1 / 9) and a["per_class"]["poles"]["misses"] == 0
    assert a["all"]["positives"] == 18 and a["all"]["fillable_recall"] == pytest.approx((1 / 9 + 0) / 2)

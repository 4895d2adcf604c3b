"""`dlrobo avoid detect` with the shipped models, on the shipped frame, through the CLI."""

import json

import pytest
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.plugins import discover
from dlrobo_avoid.commands import BENCH_FRAME
from dlrobo_avoid.plugin import SHIPPED_MODELS

runner = CliRunner()


@pytest.fixture(scope="module")
def app():
    return make_app(discover(env={}))


@pytest.mark.parametrize("compute", ["neurochip", "cpu"])
def test_detect_on_the_shipped_frame(app, tmp_path, compute):
    png, out = tmp_path / "map.png", tmp_path / "map.json"
    args = ["avoid", "detect", str(BENCH_FRAME), "--compute", compute, "--png", str(png), "--json", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["grid"] == [30, 40] and 0.0 < doc["obstacle_fraction"] < 1.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if compute == "neurochip":
        assert doc["spikes"] > 0 and doc["energy_uj"] > 0
    else:
        assert doc["spikes"] is None


def test_detect_refuses_bad_input(app, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"garbage")
    result = runner.invoke(app, ["avoid", "detect", str(bad)])
    assert result.exit_code == 2 and "not a readable colour image" in result.stderr
    result = runner.invoke(app, ["avoid", "detect", str(tmp_path / "none.png")])
    assert result.exit_code == 2 and "not found" in result.stderr
    result = runner.invoke(app, ["avoid", "detect", str(BENCH_FRAME), "--cardinality", "7"])
    assert result.exit_code == 2 and "cardinality" in result.stderr
    result = runner.invoke(app, ["avoid", "detect", str(BENCH_FRAME), "--compute", "pr2"])
    assert result.exit_code == 2 and "neurochip" in result.stderr


def test_detect_opens_the_chip_with_the_models_cardinality(app):
    result = runner.invoke(app, ["avoid", "detect", str(BENCH_FRAME), "--cardinality", "110", "--compute", "neurochip"])
    assert result.exit_code == 0  # the chip is opened with the model's cardinality


def test_detect_with_the_weight_sharing_models(app, tmp_path):
    out = tmp_path / "map.json"
    args = ["avoid", "detect", str(BENCH_FRAME), "--cardinality", "3", "--shared-weights", "--json", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["weights"] == "shared" and doc["spikes"] > 0 and 0.0 < doc["obstacle_fraction"] < 1.0
    result = runner.invoke(app, ["avoid", "detect", str(BENCH_FRAME), "--cardinality", "110", "--shared-weights"])
    assert result.exit_code == 2 and "no weight-sharing models at cardinality 110" in result.stderr


def test_shipped_model_card_names_its_command():
    card = json.loads(SHIPPED_MODELS.with_suffix(".json").read_text())
    assert card["command"].startswith("dlrobo avoid train") and card["format"] == "dlrobo-avoid-models"


@pytest.mark.sapien
def test_train_eval_and_bench_end_to_end_on_tiny_data(app, avoid_tiny, tmp_path):
    bundle = tmp_path / "models" / "avoid"
    result = runner.invoke(app, ["avoid", "train", str(avoid_tiny), str(bundle)])
    assert result.exit_code == 0, result.output
    card = json.loads(bundle.with_suffix(".json").read_text())
    assert len(card["models"]) == 32 and len(card["shared_models"]) == 24 and card["dataset"]["preset"] == "tiny"
    assert card["image_size"] == [320, 240]  # what `avoid detect` rescales other images to

    out, doc_path = tmp_path / "results", tmp_path / "eval.json"
    args = [
        "avoid",
        "eval",
        "--data",
        str(avoid_tiny),
        "--models",
        str(bundle.with_suffix(".safetensors")),
        "--results",
        str(out),
        "--json",
        str(doc_path),
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(doc_path.read_text())
    assert len(doc["rows"]) == 17 and doc["rows"][0]["model"] == "chance"
    for row in doc["rows"]:
        assert set(row) == {"name", "model", "spatially_varying", "cardinality", "per_class", "precision", "recall"}
        assert set(row["per_class"]) == {"trees", "buildings", "poles", "fences"}
        assert all(0.0 <= v["precision"] <= 1.0 and 0.0 <= v["recall"] <= 1.0 for v in row["per_class"].values())
    assert {(r["model"], r["spatially_varying"], r["cardinality"]) for r in doc["rows"][1:]} == {
        (m, sv, k) for m in ("local", "mrf") for sv in (False, True) for k in (110, 8, 5, 3)
    }
    shared = doc["shared_weights"]  # the weight-sharing rows, beside the thesis's, not among them
    assert {(r["model"], r["spatially_varying"], r["cardinality"]) for r in shared["rows"]} == {
        (m, sv, k) for m in ("local", "mrf") for sv in (False, True) for k in (8, 5, 3)
    }
    for weights, rows in (("support", doc["rows"][1:]), ("shared", shared["rows"])):
        for s in shared["cardinality_spread"][weights]:
            series = [r for r in rows if (r["model"], r["spatially_varying"]) == (s["model"], s["spatially_varying"])]
            if weights == "support":
                assert s["cardinalities"] == [110, 8, 5, 3]
                assert s["precision_spread"] == pytest.approx(
                    max(r["precision"] for r in series) - min(r["precision"] for r in series)
                )
            else:
                assert s["cardinalities"] == [110, 8, 5, 3] and len(series) == 3
    for setting in ("tuned", "untuned"):  # the spike tuning's accuracy is measured, not assumed
        assert all(0.0 <= doc["energy"][setting][k] <= 1.0 for k in ("precision", "recall"))
    md = (out / "avoid-classification.md").read_text()
    assert "0.819" in md and "Full MRF, spatially varying model, cardinality 110" in md  # the thesis beside ours
    mrf_110 = next(r for r in doc["rows"] if r["model"] == "mrf" and r["spatially_varying"] and r["cardinality"] == 110)
    region = doc["region_pr"]  # each curve passes through its method's operating point (same test regions)
    assert region["operating_points"]["mrf"] == {"precision": mrf_110["precision"], "recall": mrf_110["recall"]}
    for kind, threshold in (("local", 0.5), ("mrf", doc["energy"]["tuned"]["settings"]["threshold"])):
        at = region[kind]["thresholds"].index(threshold)
        point = (region[kind]["precision"][at], region[kind]["recall"][at])
        assert point == pytest.approx(tuple(region["operating_points"][kind].values()))
    for png in ("avoid-classification.png", "avoid-bp-time.png", "avoid-region-pr.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"

    bench = tmp_path / "bench.json"
    result = runner.invoke(
        app, ["avoid", "bench", "--models", str(bundle.with_suffix(".safetensors")), "--json", str(bench)]
    )
    assert result.exit_code == 0, result.output
    figures = json.loads(bench.read_text())
    assert {
        "neuron_steps_per_s",
        "pipeline_fps",
        "spikes_per_frame",
        "spikes_per_frame_untuned",
        "uj_per_frame",
    } <= set(figures)
    assert figures["neuron_steps_per_s"] > 0 and figures["spikes_per_frame"] > 0


def test_eval_refuses_a_directory_that_is_not_a_dataset(app, tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")
    result = runner.invoke(app, ["avoid", "eval", "--data", str(tmp_path)])
    assert result.exit_code == 2 and "malformed" in result.stderr


def test_bp_family_example_compares_bp_settings_with_the_local_curve(avoid_tiny, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np

    script = Path(__file__).resolve().parents[1] / "studies" / "avoid_bp_family.py"
    out = tmp_path / "family.json"
    done = subprocess.run([sys.executable, str(script), str(avoid_tiny), "--json", str(out)],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    assert doc["rows"][0]["name"].startswith("none") and len(doc["rows"]) > 10
    for split in ("validation", "test"):  # the local curve passes through its own operating point
        assert doc["rows"][0][split]["lift"] >= 0.0
    assert "| BP setting |" in done.stdout
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "none")], capture_output=True, text=True)
    assert bad.returncode == 2 and "error:" in bad.stderr

    sys.path.insert(0, str(script.parent))
    try:
        from avoid_bp_family import bp, flip
    finally:
        sys.path.pop(0)
    z = np.linspace(-3.0, 3.0, 4000).reshape(40, 100)
    flipped = flip(z, 0.1, seed=7)
    mirrored = flipped != z
    assert np.array_equal(flipped[mirrored], -z[mirrored]) and 0.08 < mirrored.mean() < 0.12
    assert np.array_equal(flip(z, 0.1, seed=7), flipped) and not np.array_equal(flip(z, 0.1, seed=8), flipped)
    assert np.array_equal(flip(z, 0.0, seed=7), z)
    refused = subprocess.run(
        [sys.executable, str(script), str(avoid_tiny), "--flip", "0.5"], capture_output=True, text=True
    )
    assert refused.returncode == 2 and "--flip" in refused.stderr
    logits = np.array([[-10.0, 10.0, -10.0]])  # psi rates 0, 1, 0 at eps = 0.1 (sigma(10) rounds to 1)
    lone = bp(logits, (0.1, 0.95, 0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(lone, [[0.0, 0.95, 0.0]], atol=1e-4)  # no neighbours: w_ii psi
    spread = bp(logits, (0.1, 0.95, 0.0, 0.2, 0.0, 0.1))  # left-right weight 0.2, decay 0.1
    # fixed point: centre c = 0.95 + 0.2 * 2 s - 0.1 and side s = 0.2 c - 0.1, so c = 0.81 / 0.92
    np.testing.assert_allclose(spread, [[0.2 * 0.81 / 0.92 - 0.1, 0.81 / 0.92, 0.2 * 0.81 / 0.92 - 0.1]], atol=1e-4)
    assert np.all(bp(logits, (0.1, 0.95, 0.2, 0.0, 0.0, 0.1)) == bp(logits, (0.1, 0.95, 0.0, 0.0, 0.0, 0.1)))


def test_cell_feature_probe_sees_only_its_region_and_runs_the_pipeline(avoid_tiny, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np

    from dlrobo_avoid.features import region_features

    script = Path(__file__).resolve().parents[1] / "studies" / "avoid_cell_features.py"
    sys.path.insert(0, str(script.parent))
    try:
        from avoid_cell_features import cell_features
    finally:
        sys.path.pop(0)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (80, 96, 3), dtype=np.uint8)
    far = img.copy()
    far[:, 56:] = 255 - far[:, 56:]  # changed from 4 cells right of column 2's cell on
    ours, theirs = cell_features(img), cell_features(far)
    assert ours.shape == (10, 12, 110) and np.isfinite(ours).all()
    np.testing.assert_array_equal(ours[:, :3], theirs[:, :3])  # 32+ px from the change: filters don't reach
    assert not np.allclose(region_features(img)[:, 2], region_features(far)[:, 2])  # 5x5 pooling does reach

    out = tmp_path / "cells.json"
    done = subprocess.run([sys.executable, str(script), str(avoid_tiny), "--features", "cell", "--json", str(out)],
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [r["features"] for r in rows] == ["cell only"] and "| cell only |" in done.stdout
    for r in rows:
        assert 0.0 <= r["fillable_recall"] <= 1.0 and r["gain"][1] == pytest.approx(r["mrf"][1] - r["local"][1])
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "none")], capture_output=True, text=True)
    assert bad.returncode == 2 and "error:" in bad.stderr


def test_detect_rescales_another_size_to_the_training_images_width(app, tmp_path):
    import cv2

    frame = cv2.imread(str(BENCH_FRAME))
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), cv2.resize(frame, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
    maps = {}
    for name, path in (("as trained", BENCH_FRAME), ("twice the size", big)):
        out = tmp_path / f"{name}.json"
        result = runner.invoke(app, ["avoid", "detect", str(path), "--compute", "cpu", "--json", str(out)])
        assert result.exit_code == 0, result.output
        maps[name] = json.loads(out.read_text())
    assert maps["twice the size"]["resized_from"] == [640, 480] and maps["as trained"]["resized_from"] is None
    assert "rescaled from 640x480 to 320x240" in result.output
    # area averaging undoes the 2x nearest-neighbour enlargement exactly, so the map is the same
    assert maps["twice the size"]["obstacle_map"] == maps["as trained"]["obstacle_map"]
    thumbnail = tmp_path / "thumbnail.png"
    cv2.imwrite(str(thumbnail), cv2.resize(frame, (32, 24)))
    result = runner.invoke(app, ["avoid", "detect", str(thumbnail)])
    assert result.exit_code == 2 and "too small" in result.stderr

"""`dlrobo cut collect / train / eval / predict` end to end on tiny data."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo_cut.plugin import SAMPLE_CUT, SHIPPED_MODEL

runner = CliRunner()


@pytest.fixture(scope="module")
def app():
    return make_app()


def test_collect_records_resumes_and_keeps_what_was_written(app, tmp_path):
    out = tmp_path / "cuts"
    result = runner.invoke(app, ["cut", "collect", str(out), "--preset", "tiny", "--cuts", "4", "--seed", "2"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "dlrobo-cuts" and manifest["version"] == 1 and manifest["cuts"] == 4
    files = sorted((out / "cuts").glob("cut_*.npz"))
    assert len(files) == 4
    with np.load(files[1]) as first:
        position, force = first["position"], first["force"]
    assert position.shape[1] == 3 and force.shape == position.shape and np.abs(force).max() <= 30.0
    files[1].unlink()  # as if killed before this cut was written
    result = runner.invoke(app, ["cut", "collect", str(out), "--preset", "tiny", "--cuts", "4", "--seed", "2"])
    assert result.exit_code == 0, result.output
    with np.load(files[1]) as again:
        assert np.array_equal(again["position"], position) and np.array_equal(again["force"], force)
    assert len((out / "records.jsonl").read_text().splitlines()) == 4  # nothing duplicated
    other = runner.invoke(app, ["cut", "collect", str(out), "--preset", "tiny", "--cuts", "5", "--seed", "3"])
    assert other.exit_code == 2 and "written with seed 2, not 3" in other.stderr
    assert len((out / "records.jsonl").read_text().splitlines()) == 4 and len(list(out.glob("cuts/*.npz"))) == 4


def test_collect_needs_force_control_and_a_known_knife(app, tmp_path):
    result = runner.invoke(app, ["cut", "collect", str(tmp_path), "--robot", "baxter"])
    assert result.exit_code == 2 and "force_control" in result.stderr
    result = runner.invoke(app, ["cut", "collect", str(tmp_path), "--preset", "tiny", "--knife", "spoon"])
    assert result.exit_code == 2 and "unknown knife" in result.stderr


def test_eval_writes_every_row_of_table_3_1(app, cuts_tiny, tmp_path):
    results = tmp_path / "results"
    args = ["cut", "eval", "--data", str(cuts_tiny), "--work", str(tmp_path / "work"), "--results", str(results),
            "--iterations", "3", "--json", str(tmp_path / "t.json"),
            "--compare", str(Path(__file__).parents[1] / "docs" / "results" / "cut-prediction.json")]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    table = json.loads((results / "cut-prediction.json").read_text())
    assert table["robot"].startswith("pr2") and "DeepMPC" in table["earlier"]["mean_mm"]
    assert "- Before, on `" in (results / "cut-prediction.md").read_text()
    names = [r["name"] for r in table["rows"]]
    assert "DeepMPC" in names and "Recurrent deep" in names and len(names) == 10
    for row in table["rows"]:
        assert {"name", "mean_mm", "ci95_low_mm", "ci95_high_mm", "predict_ms"} <= set(row)
        assert 0 <= row["ci95_low_mm"] <= row["mean_mm"] <= row["ci95_high_mm"] or not np.isfinite(row["mean_mm"])
        assert len(row["curve_mm"]) == 50
        by, counts = row["by_setting_mm"], table["test_windows_by_setting"]
        assert set(by) == set(counts) <= {"fixed", "tuned", "random"}
        pooled = sum(by[s] * counts[s] for s in by) / sum(counts.values())  # the split must add up to the mean
        assert pooled == pytest.approx(row["mean_mm"], rel=1e-6) or not np.isfinite(row["mean_mm"])
    assert (results / "cut-prediction.png").stat().st_size > 1000
    assert "| DeepMPC |" in (results / "cut-prediction.md").read_text()
    assert json.loads((tmp_path / "t.json").read_text())["rows"][0]["name"] == "Linear state-space"
    gp = next(r for r in table["rows"] if r["name"] == "Gaussian process")
    assert gp["kernel"]["rbf_length_scale"] in (1.5, 2.0, 3.0) and gp["kernel"]["noise"] in (0.01, 0.03, 0.1)
    assert f"RBF length scale {gp['kernel']['rbf_length_scale']}" in (results / "cut-prediction.md").read_text()


def test_eval_with_the_deep_models_side_by_side_gives_the_serial_table(app, cuts_tiny, tmp_path):
    rows = {}
    threads = torch.get_num_threads()
    for name, extra in (("serial", []), ("parallel", ["--workers", "2"])):
        args = ["cut", "eval", "--data", str(cuts_tiny), "--work", str(tmp_path / f"work-{name}"),
                "--results", str(tmp_path / name), "--iterations", "3", *extra]  # fmt: skip
        # one thread per model in both runs (the workers get the main process's threads // workers), and one
        # for the main process's own baselines too: the GP's torch Cholesky sums in an order set by the threads
        torch.set_num_threads(1)
        try:
            result = runner.invoke(app, args)
        finally:
            torch.set_num_threads(threads)
        assert result.exit_code == 0, result.output
        rows[name] = [{k: v for k, v in r.items() if k != "predict_ms"}
                      for r in json.loads((tmp_path / name / "cut-prediction.json").read_text())["rows"]]  # fmt: skip
    assert "recurrent_deep: training" in result.output and "resumed from" in result.output  # trained, then read back
    assert rows["parallel"] == rows["serial"]


def test_eval_on_missing_data_is_one_clear_line(app, tmp_path):
    result = runner.invoke(app, ["cut", "eval", "--data", str(tmp_path / "none")])
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1 and "not found" in result.stderr


def test_train_writes_a_model_that_predict_reads(app, cuts_tiny, tmp_path):
    model = tmp_path / "m.safetensors"
    result = runner.invoke(app, ["cut", "train", str(cuts_tiny), str(model), "--iterations", "3"])
    assert result.exit_code == 0, result.output
    card = json.loads(model.with_suffix(".json").read_text())
    assert card["format"] == "dlrobo-deepmpc" and card["sizes"] == {"n_oh": 100, "n_l": 50, "n_lh": 50}
    cut = max((cuts_tiny / "cuts").glob("*.npz"), key=lambda p: p.stat().st_size)  # the longest cut
    result = runner.invoke(app, ["cut", "predict", "--model", str(model), "--cut", str(cut), "--at", "0.8",
                                 "--json", str(tmp_path / "p.json")])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "p.json").read_text())["error_mm_at_0.5s"] >= 0
    result = runner.invoke(app, ["cut", "predict", "--model", str(model), "--cut", str(cut), "--at", "99"])
    assert result.exit_code == 2 and "outside" in result.stderr


def test_shipped_model_predicts_the_shipped_held_out_cut(app, tmp_path):
    png = tmp_path / "p.png"
    result = runner.invoke(app, ["cut", "predict", "--png", str(png), "--json", str(tmp_path / "p.json")])
    assert result.exit_code == 0, result.output
    assert SHIPPED_MODEL.is_file() and SAMPLE_CUT.is_file() and png.stat().st_size > 1000
    assert json.loads((tmp_path / "p.json").read_text())["error_mm_at_0.5s"] < 20.0


def test_corrupt_model_is_a_clear_error(app, junk_model):
    result = runner.invoke(app, ["cut", "predict", "--model", str(junk_model)])
    assert result.exit_code == 2 and "corrupt" in result.stderr


@pytest.mark.parametrize(
    "args", [["predict", "--at", "nan"], ["run", "--seconds", "inf"], ["run", "--temperature", "nan"]]
)
def test_a_float_option_that_is_not_finite_is_a_usage_error(app, args):
    result = runner.invoke(app, ["cut", *args])
    assert result.exit_code == 2 and "is not a finite number" in result.output


def test_replay_example_drives_the_station_with_the_recorded_forces(cuts_tiny, tmp_path):
    script = Path(__file__).resolve().parents[1] / "studies" / "cut_replay.py"
    out = tmp_path / "replay.json"
    done = subprocess.run([sys.executable, str(script), str(cuts_tiny), "--cuts", "3", "--json", str(out)],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    settings = json.loads(out.read_text())["settings"]
    assert settings and sum(s["cuts"] for s in settings.values()) >= 1
    for s in settings.values():  # the same forces from the same state give the recorded trajectory back
        assert s["matched_windows_fraction"] > 0 and s["oracle_error_at_0.5s_mm"] < 0.5
    missing = subprocess.run([sys.executable, str(script), str(tmp_path / "none")], capture_output=True, text=True)
    assert missing.returncode == 2 and "no cuts" in missing.stderr


def test_optimiser_probe_example_trains_on_the_eval_split(cuts_tiny, tmp_path):
    script = Path(__file__).resolve().parents[1] / "studies" / "cut_optimiser_probe.py"
    out = tmp_path / "probe.json"
    done = subprocess.run([sys.executable, str(script), str(cuts_tiny), "--epochs", "10", "--hidden", "16",
                           "--json", str(out)], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    probe = json.loads(out.read_text())
    assert [p["epoch"] for p in probe["curve"]] == [0, 5, 10]
    first, last = probe["curve"][0]["train"], probe["curve"][-1]["train"]
    assert last["mean_mm"] < first["mean_mm"]  # training lowers the training windows' error
    assert set(last) - {"mean_mm"} <= {"fixed", "random", "tuned"}
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "none")], capture_output=True, text=True)
    assert bad.returncode == 2 and "not found" in bad.stderr


def test_optimiser_probe_example_with_the_material_oracle(cuts_tiny, tmp_path):
    script = Path(__file__).resolve().parents[1] / "studies" / "cut_optimiser_probe.py"
    curves = {}
    for material in ("blank", "true"):
        out = tmp_path / f"{material}.json"
        done = subprocess.run([sys.executable, str(script), str(cuts_tiny), "--epochs", "5", "--hidden", "16",
                               "--material", material, "--json", str(out)], capture_output=True, text=True,
                              timeout=600)  # fmt: skip
        assert done.returncode == 0, done.stderr
        probe = json.loads(out.read_text())
        assert probe["material"] == material
        curves[material] = [p["train"]["mean_mm"] for p in probe["curve"]]
        assert curves[material][-1] < curves[material][0]
    assert curves["blank"] != curves["true"]  # the one-hot inputs reach the predictions
    bad = subprocess.run([sys.executable, str(script), str(cuts_tiny), "--model", "deepmpc", "--material", "true"],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "recurrent" in bad.stderr

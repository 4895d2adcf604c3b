"""The out-of-tree example plugin, installed for real into a throw-away target directory."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dlrobo.frames import load_rgbd
from dlrobo.testing import FAKE_BOX_DEPTH_M, FAKE_TABLE_DEPTH_M

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {
    "snapshot": ROOT / "examples" / "dlrobo-plugin-snapshot",
    "fake": ROOT / "tests" / "fixtures" / "dlrobo-fake-backend",
    "broken": ROOT / "tests" / "fixtures" / "dlrobo-broken-plugin",
    "centre": ROOT / "tests" / "fixtures" / "dlrobo-centre-detector",
}

pytestmark = pytest.mark.slow


def pip_install_target(sources: list[Path], target: Path, workdir: Path) -> None:
    copies = []
    for src in sources:  # build from copies, so that no build/ or egg-info lands in the repo
        copies.append(shutil.copytree(src, workdir / src.name))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--target",
            str(target),
            *map(str, copies),
        ],
        check=True,
        capture_output=True,
        text=True,
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A target with the example plugin, the fake-backend registration and a broken plugin."""
    target = tmp_path_factory.mktemp("target")
    pip_install_target(list(PACKAGES.values()), target, tmp_path_factory.mktemp("src"))
    return target


def dlrobo(target: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "PYTHONPATH": str(target), **env}
    for var in ("DLROBO_STRICT_PLUGINS", "DLROBO_LOAD_PLUGINS"):
        if var not in env:
            full_env.pop(var, None)
    return subprocess.run(
        [sys.executable, "-m", "dlrobo", *args], capture_output=True, text=True, env=full_env, timeout=120
    )


def test_installed_example_plugin_is_listed(installed):
    result = dlrobo(installed, "plugins", "--json")
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    tasks = {t["name"]: t for t in doc["tasks"]}
    assert tasks["snapshot"]["distribution"] == "dlrobo-plugin-snapshot"
    assert tasks["snapshot"]["needs"] == ["rgbd_camera"]
    assert {"grasp", "cut", "avoid"} <= set(tasks)
    assert "fake" in {b["name"] for b in doc["backends"]}


def test_an_installed_third_party_grasp_detector_is_listed_and_detects(installed, tmp_path):
    doc = json.loads(dlrobo(installed, "plugins", "--json").stdout)
    detectors = {d["name"]: d for d in doc["detectors"]}
    assert detectors["centre"]["distribution"] == "dlrobo-centre-detector" and detectors["centre"]["version"] == "0.0.2"
    assert {"lenz2016", "grconvnet"} <= set(detectors) and detectors["lenz2016"]["task"] == "grasp"
    sample = ROOT / "plugins" / "grasp" / "models"
    out = tmp_path / "grasp.json"
    frame = ["--rgb", str(sample / "sample_rgb.png"), "--depth", str(sample / "sample_depth.png"),
             "--background", str(sample / "sample_background.png"), "--json", str(out)]  # fmt: skip
    result = dlrobo(installed, "grasp", "detect", *frame, "--detector", "centre")
    assert result.returncode == 0, result.stderr
    centre = json.loads(out.read_text())
    assert centre["detector"] == "centre" and centre["probability"] == 0.5
    unknown = dlrobo(installed, "grasp", "detect", *frame, "--detector", "nope")
    assert unknown.returncode == 2 and "centre" in unknown.stderr and "Traceback" not in unknown.stderr


def test_installed_example_plugin_saves_a_frame_from_the_fake_backend(installed, tmp_path):
    out = tmp_path / "shot"
    result = dlrobo(installed, "snapshot", "--robot", "fake", str(out))
    assert result.returncode == 0, result.stderr
    frame = load_rgbd(out / "snapshot_rgb.png", out / "snapshot_depth.png")
    h, w = frame.depth.shape
    assert frame.depth[h // 2, w // 2] == pytest.approx(FAKE_BOX_DEPTH_M, abs=1e-3)
    assert frame.depth[h - 1, w - 1] == pytest.approx(FAKE_TABLE_DEPTH_M, abs=1e-3)
    assert np.isnan(frame.depth[0, 0])


def test_snapshot_refuses_a_backend_without_a_camera(installed, tmp_path):
    result = dlrobo(installed, "snapshot", "--robot", "neurochip", str(tmp_path / "x"))
    assert result.returncode == 2
    assert "rgbd_camera" in result.stderr and "pr2" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x").exists()


def test_broken_installed_plugin_warns_but_help_works(installed):
    result = dlrobo(installed, "--help")
    assert result.returncode == 0
    assert "snapshot" in result.stdout and "grasp" in result.stdout
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "'broken'" in warnings[0] and "'dlrobo-broken-plugin'" in warnings[0]


def test_broken_installed_plugin_is_an_error_in_strict_mode(installed):
    result = dlrobo(installed, "--help", DLROBO_STRICT_PLUGINS="1")
    assert result.returncode == 1
    assert "dlrobo-broken-plugin" in result.stderr and "Traceback" not in result.stderr


def test_load_filter_skips_the_broken_plugin(installed):
    result = dlrobo(installed, "plugins", "--json", DLROBO_LOAD_PLUGINS="snapshot,fake")
    assert result.returncode == 0 and result.stderr == ""
    doc = json.loads(result.stdout)
    assert [t["name"] for t in doc["tasks"]] == ["snapshot"] and [b["name"] for b in doc["backends"]] == ["fake"]

import os

# Stable, colourless help output for the snapshot tests (typer reads these at import).
os.environ["TERMINAL_WIDTH"] = "100"
os.environ["COLUMNS"] = "100"
os.environ["NO_COLOR"] = "1"
os.environ["_TYPER_FORCE_DISABLE_TERMINAL"] = "1"

import pytest


@pytest.fixture(autouse=True)
def _no_plugin_env(monkeypatch):
    """Each test starts without the plugin switches a developer may have set."""
    for var in ("DLROBO_STRICT_PLUGINS", "DLROBO_LOAD_PLUGINS", "DLROBO_DEBUG"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture(scope="session")
def avoid_tiny(tmp_path_factory):
    """A tiny avoid dataset rendered in SAPIEN once per test session (20 images)."""
    from dlrobo_avoid import dataset

    out = tmp_path_factory.mktemp("avoid-tiny")
    dataset.generate(out, preset="tiny", seed=3)
    return out


@pytest.fixture(scope="session")
def cuts_tiny(tmp_path_factory):
    """Tiny cut data recorded on the simulated PR2 once per test session (32 cuts of up to 4 s)."""
    from dlrobo_cut.collect import collect

    out = tmp_path_factory.mktemp("cuts-tiny")
    collect(out, preset="tiny", seed=1)
    return out


@pytest.fixture
def junk_model(tmp_path):
    """A model file of junk with an empty card beside it."""
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"junk")
    bad.with_suffix(".json").write_text("{}")
    return bad

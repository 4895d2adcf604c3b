"""The avoid dataset on disk (SAPIEN rendering, resumption, bad input) and the model bundle."""

import json

import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo_avoid import dataset as ds
from dlrobo_avoid.bp import BPSettings
from dlrobo_avoid.experiment import Bundle, load_frames
from dlrobo_avoid.features import N_FEATURES
from dlrobo_avoid.model import FeatureScaler, ObstacleModel

pytestmark = pytest.mark.sapien


class Killed(Exception):
    pass


@pytest.fixture
def tiny(avoid_tiny):
    return avoid_tiny


def test_plan_and_split_follow_the_class_mix():
    classes = ds.plan("thesis")
    assert {c: classes.count(c) for c in ds.CLASSES} == {"trees": 126, "buildings": 90, "poles": 20, "fences": 20}
    split = ds.split_of(classes, 0)
    for c in ds.CLASSES:
        idx = [i for i, k in enumerate(classes) if k == c]
        assert sum(split[i] == "test" for i in idx) == round(0.2 * len(idx))
    assert split == ds.split_of(classes, 0) and split != ds.split_of(classes, 1)
    with pytest.raises(BadInputError, match="preset"):
        ds.plan("huge")


def test_generated_images_have_labels_of_their_class(tiny):
    samples = ds.load(tiny)
    assert len(samples) == 20 and {s.obstacle_class for s in samples} == set(ds.CLASSES)
    fractions = []
    for s in samples:
        rgb, obstacle = ds.read_sample(s)
        assert rgb.shape == (240, 320, 3) and obstacle.shape == (240, 320)
        fractions.append(obstacle.mean())
    assert min(fractions) > 0.0, "every image shows its foreground obstacle"
    assert np.mean(fractions) < 0.9


def test_a_killed_run_resumes_to_the_same_bytes(tiny, tmp_path):
    seen = []

    def kill_after_seven(done, total):
        seen.append(done)
        if done >= 7:
            raise Killed

    with pytest.raises(Killed):
        ds.generate(tmp_path, preset="tiny", seed=3, progress=kill_after_seven)
    with pytest.raises(BadInputError, match="written with seed 3, not 4"):  # no manifest yet: the records tell
        ds.generate(tmp_path, preset="tiny", seed=4)
    with (tmp_path / "records.jsonl").open("a") as fh:
        fh.write('{"index": 19, "cla')  # a line cut short by the kill
    assert not (tmp_path / "manifest.json").exists()
    manifest = ds.generate(tmp_path, preset="tiny", seed=3)
    assert [r["index"] for r in manifest["images"]] == list(range(20))
    for name in ("images", "labels"):
        for a in sorted((tiny / name).iterdir()):
            assert a.read_bytes() == (tmp_path / name / a.name).read_bytes(), a.name
    assert json.loads((tiny / "manifest.json").read_text())["images"] == manifest["images"]


def test_other_seed_in_the_same_directory_is_refused(tiny):
    with pytest.raises(BadInputError, match="seed"):
        ds.generate(tiny, preset="tiny", seed=4)


def test_malformed_manifest_and_corrupt_images(tmp_path, tiny):
    with pytest.raises(BadInputError, match="no manifest"):
        ds.load(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "something-else"}')
    with pytest.raises(BadInputError, match="malformed"):
        ds.load(tmp_path)
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(tiny, copy)
    (copy / "images" / "0002.png").write_bytes(b"not a png")
    frames = load_frames(copy)
    assert frames.skipped == 1 and len(frames.samples) == 19
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["images"][3]["split"] = "validation"
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BadInputError, match="image 3 has class '[a-z]+' and split 'validation'"):
        ds.load(copy)


def test_bundle_round_trip_and_corruption(tmp_path):
    rng = np.random.default_rng(0)
    models = {
        ("trees", 3, 8): ObstacleModel(
            "trees",
            8,
            rng.normal(size=(3, N_FEATURES)).astype(np.float32),
            np.zeros(3, np.float32),
            np.ones(3, np.float32),
        )
    }
    scaler = FeatureScaler(np.zeros(N_FEATURES, np.float32), np.ones(N_FEATURES, np.float32))
    bundle = Bundle(scaler, models, BPSettings(), BPSettings(ticks=90))
    path = bundle.save(tmp_path / "m", {"command": "test"})
    back = Bundle.load(path)
    assert np.array_equal(back.model("trees", 3, 8).weights, models[("trees", 3, 8)].weights)
    assert back.tuned.ticks == 90 and back.card["command"] == "test"
    path.write_bytes(b"\x00" * 16)
    with pytest.raises(BadInputError, match="corrupt"):
        Bundle.load(path)
    with pytest.raises(BadInputError, match="not found"):
        Bundle.load(tmp_path / "missing.safetensors")

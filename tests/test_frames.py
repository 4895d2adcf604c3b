import numpy as np
import pytest

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes
from dlrobo.frames import depth_from_mm, depth_to_mm, load_rgbd, save_rgbd
from dlrobo.testing import FakeBackend


def test_depth_mm_round_trip_keeps_missing_returns():
    depth = np.array([[0.5004, np.nan], [70.0, 1.2345]], np.float32)
    mm = depth_to_mm(depth)
    assert mm.dtype == np.uint16 and mm.tolist() == [[500, 0], [65535, 1234]]
    back = depth_from_mm(mm)
    assert np.isnan(back[0, 1]) and back[0, 0] == pytest.approx(0.5)


def test_save_and_load_a_frame(tmp_path):
    with FakeBackend() as robot:
        frame = robot.capture_rgbd()
    rgb_path, depth_path = save_rgbd(frame, tmp_path, stem="x")
    assert rgb_path.name == "x_rgb.png" and depth_path.name == "x_depth.png"
    loaded = load_rgbd(rgb_path, depth_path, intrinsics=frame.intrinsics)
    assert np.array_equal(loaded.rgb, frame.rgb)
    assert np.array_equal(np.isnan(loaded.depth), np.isnan(frame.depth))
    assert np.nanmax(np.abs(loaded.depth - frame.depth)) <= 0.0005
    assert not list(tmp_path.glob(".*tmp")), "no temporary files are left behind"


def test_missing_and_corrupt_files_are_clear_errors(tmp_path):
    with pytest.raises(BadInputError, match="not found"):
        load_rgbd(tmp_path / "none.png", tmp_path / "none_depth.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(BadInputError, match="corrupt"):
        load_rgbd(bad, bad)


def test_colour_png_as_depth_is_refused(tmp_path):
    with FakeBackend() as robot:
        rgb_path, _ = save_rgbd(robot.capture_rgbd(), tmp_path)
    with pytest.raises(BadInputError, match="16-bit"):
        load_rgbd(rgb_path, rgb_path)


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    target = tmp_path / "model.json"
    atomic_write_bytes(target, b"old")

    def fail(*_a):
        raise OSError("disk full")

    monkeypatch.setattr("os.fsync", fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.json"]


def test_a_jobs_output_directory_refuses_files_foreign_folders_and_other_jobs(tmp_path):
    from dlrobo.files import JOB_MARKER, output_directory

    fresh = output_directory(tmp_path / "new" / "data", "job-a")  # created, parents too, and marked
    assert (fresh / JOB_MARKER).read_text() == "job-a\n"
    assert output_directory(fresh, "job-a") == fresh  # the same job resumes
    with pytest.raises(BadInputError, match="holds job-a, not job-b"):
        output_directory(fresh, "job-b")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BadInputError, match="is a file"):
        output_directory(tmp_path / "file", "job-a")
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(BadInputError, match="not empty"):
        output_directory(foreign, "job-a")
    assert not (foreign / JOB_MARKER).exists()
    # a directory written before the marker existed: its record log or its manifest vouches for it
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "records.jsonl").write_text("")
    output_directory(legacy, "job-a")
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text('{"format": "job-b"}')
    with pytest.raises(BadInputError, match="holds job-b"):
        output_directory(other, "job-a")


def test_a_record_log_resumes_only_under_the_settings_it_was_written_with(tmp_path):
    from dlrobo.records import RecordLog

    path = tmp_path / "records.jsonl"
    with RecordLog(path, {"seed": 2, "preset": "tiny"}) as log:
        log.load()
        log.append({"index": 0, "file": "a"})
    path.write_text(path.read_text() + '{"index": 1, "file": "b"}\n')  # a line from before settings were kept
    with RecordLog(path, {"seed": 2, "preset": "tiny"}) as log:
        assert log.load() == {0: {"index": 0, "file": "a"}, 1: {"index": 1, "file": "b"}}  # settings not in records
    written = path.read_text()
    assert written.count('"settings": {"seed": 2, "preset": "tiny"}') == 2
    with pytest.raises(BadInputError, match="written with seed 2, not 3"):
        RecordLog(path, {"seed": 3, "preset": "tiny"}).load()
    assert path.read_text() == written  # a refused resume loses nothing

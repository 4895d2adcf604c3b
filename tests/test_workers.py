"""Where data-generation jobs run: serially, on a local process pool, or on a Ray cluster."""

import socket
import sys

import pytest
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.errors import BadInputError
from dlrobo.plugins import discover
from dlrobo.workers import Pool, map_jobs


def _square(x):
    return x * x


def test_serial_and_pool_give_every_result_once():
    jobs = list(range(12))
    assert list(map_jobs(_square, jobs, 1)) == [x * x for x in jobs]
    assert sorted(map_jobs(_square, jobs, Pool(2))) == [x * x for x in jobs]


def test_a_local_ray_cluster_runs_every_job_and_passes_a_jobs_error_through():
    def cube(x):  # nested: Ray ships it by value, so its workers need not import the tests
        return x**3

    jobs = list(range(10))
    assert sorted(map_jobs(cube, jobs, Pool(2, "local"))) == [x**3 for x in jobs]

    def fails_on_three(x):
        if x == 3:
            raise ValueError("job 3 is malformed")
        return x

    with pytest.raises(ValueError, match="job 3 is malformed") as caught:
        list(map_jobs(fails_on_three, jobs, Pool(2, "local")))
    assert type(caught.value) is ValueError  # the job's own error, not Ray's wrapper
    import ray

    assert not ray.is_initialized(), "the local cluster map_jobs started is shut down"


def _refused_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("form", ["127.0.0.1:{port}", "ray://127.0.0.1:{port}"])
def test_an_unreachable_cluster_is_one_clear_error(form):
    address = form.format(port=_refused_port())
    with pytest.raises(BadInputError, match="cannot reach the Ray cluster"):
        list(map_jobs(_square, [1, 2], Pool(1, address)))


def test_a_malformed_address_and_a_missing_ray_are_clear_errors(monkeypatch):
    with pytest.raises(BadInputError, match="HOST:PORT"):
        list(map_jobs(_square, [1], Pool(1, "somewhere")))
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(BadInputError, match=r"dlrobo\[ray\]"):
        list(map_jobs(_square, [1], Pool(1, "local")))


@pytest.mark.sapien
def test_a_dataset_rendered_on_ray_is_the_same_bytes(avoid_tiny, tmp_path):
    args = ["avoid", "dataset", "generate", str(tmp_path), "--preset", "tiny", "--seed", "3", "--workers", "2"]
    result = CliRunner().invoke(make_app(discover(env={})), [*args, "--ray", "local"])
    assert result.exit_code == 0, result.output
    for name in ("images", "labels"):
        for a in sorted((avoid_tiny / name).iterdir()):
            assert a.read_bytes() == (tmp_path / name / a.name).read_bytes(), a.name
    assert (avoid_tiny / "manifest.json").read_bytes() == (tmp_path / "manifest.json").read_bytes()


def test_sigterm_terminates_a_pools_workers_instead_of_leaving_them_computing():
    """`kill` or a batch system's time limit sends SIGTERM to the command alone; its handler unwinds the
    pool (which terminates the workers) where Python's default would leave them running their jobs."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    script = (
        "import signal, time\n"
        "from dlrobo import cli\n"
        "from dlrobo.workers import map_jobs\n"
        "signal.signal(signal.SIGTERM, cli._terminated)\n"
        "list(map_jobs(time.sleep, [120, 120], 2))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    deadline = time.monotonic() + 60
    while len(children.read_text().split()) < 3 and time.monotonic() < deadline:  # two workers, one tracker
        time.sleep(0.05)
    workers = children.read_text().split()
    time.sleep(1.0)  # the workers are asleep in their jobs
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    assert proc.returncode == 143
    time.sleep(0.5)
    alive = [
        pid
        for pid in workers
        if Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text()
    ]
    assert alive == []


def test_the_cli_installs_its_sigterm_handler():
    import signal

    from dlrobo import cli

    previous = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(SystemExit):
            cli.main(["--version"])
        assert signal.getsignal(signal.SIGTERM) is cli._terminated
    finally:
        signal.signal(signal.SIGTERM, previous)

"""Where data-generation jobs run: a local process pool (the embedded default) or a Ray cluster (scale-out)."""

from __future__ import annotations

import multiprocessing as mp
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from dlrobo.errors import BadInputError


@dataclass(frozen=True)
class Pool:
    """`processes` local processes, or, with `ray`, the Ray cluster at that address: "auto" (the cluster
    this machine belongs to), "ray://HOST:10001" (a remote head), or "local" (a new one-machine cluster
    of `processes` CPUs, shut down afterwards). Ray's workers must be able to import dlrobo."""

    processes: int = 1
    ray: str | None = None


def map_jobs(fn: Callable[[Any], Any], jobs: list, workers: int | Pool) -> Iterator[Any]:
    """Results of fn over jobs, in completion order; in-process for one worker or one job.

    Local workers are spawned, not forked: SAPIEN (and its Vulkan device) does not survive a fork (Ray
    starts its workers as fresh processes too).
    """
    pool = workers if isinstance(workers, Pool) else Pool(workers)
    if pool.ray:
        yield from _on_ray(fn, jobs, pool)
        return
    if pool.processes <= 1 or len(jobs) <= 1:
        yield from map(fn, jobs)
        return
    with mp.get_context("spawn").Pool(pool.processes) as processes:
        yield from processes.imap_unordered(fn, jobs)


def _on_ray(fn: Callable[[Any], Any], jobs: list, pool: Pool) -> Iterator[Any]:
    """map_jobs on Ray: one task (one CPU) per job, results as they finish; jobs left over when the
    caller stops (an error, a kill) are cancelled."""
    try:
        import ray  # noqa: PLC0415 (optional, heavy)
    except ImportError:
        raise BadInputError("--ray needs Ray: pip install 'dlrobo[ray]'") from None
    if not jobs:
        return
    started = not ray.is_initialized()
    if started:
        _check_reachable(pool.ray)
        local = pool.ray == "local"
        options = {"num_cpus": max(pool.processes, 1), "include_dashboard": False} if local else {}
        try:
            ray.init(address=pool.ray, log_to_driver=False, configure_logging=False, **options)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise BadInputError(f"cannot reach the Ray cluster at {pool.ray!r}: {exc}") from None
    try:
        task = ray.remote(num_cpus=1)(fn)
        pending = [task.remote(job) for job in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                try:
                    result = ray.get(done[0])
                except ray.exceptions.RayTaskError as exc:  # the job's own exception, not Ray's wrapper
                    raise (exc.cause if isinstance(exc.cause, Exception) else exc) from None
                yield result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A clear error at once for a HOST:PORT or ray://HOST:PORT nobody listens on (Ray itself retries for
    minutes); "auto" and "local" are Ray's to resolve."""
    if address in ("auto", "local"):
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise BadInputError(f"--ray wants auto, local, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise BadInputError(f"cannot reach the Ray cluster at {address!r}: {exc.strerror or exc}") from None


RAY_HELP = "Run the jobs on a Ray cluster: auto, ray://HOST:10001, or local (a new one with --workers CPUs)."

"""Run many piles at once: a local pool of LIGGGHTS subprocesses, or Dask workers sharing the cache."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from calib.errors import UserError
from calib.sim.runner import RunResult, kill_live_runs, liggghts_binary, run_pile
from calib.sim.spec import RunSpec

Progress = Callable[[int, int, RunResult], None]


def default_jobs(np_per_run: int = 1) -> int:
    """As many runs at once as there are cores for them."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // max(1, np_per_run))


def run_batch(
    specs: Sequence[RunSpec],
    runs_dir,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    progress: Progress | None = None,
    retry_failed: bool = False,
) -> list[RunResult]:
    """Run every spec (finished runs are reused from the cache); results in the order of `specs`."""
    runs_dir = Path(runs_dir)
    if not specs:
        return []
    if executor == "local":
        return _local(specs, runs_dir, jobs or default_jobs(max(s.np for s in specs)), progress, retry_failed)
    if executor == "dask":
        return _dask(specs, runs_dir, scheduler, progress, retry_failed)
    raise UserError(f"--executor {executor}: unknown executor (use local or dask)")


def _local(specs, runs_dir, jobs, progress, retry_failed):
    binary = liggghts_binary()
    results: list[RunResult | None] = [None] * len(specs)
    pool = ThreadPoolExecutor(max_workers=jobs)
    try:
        futures = {pool.submit(run_pile, s, runs_dir, binary, retry_failed): i for i, s in enumerate(specs)}
        for done, fut in enumerate(as_completed(futures), 1):
            i = futures[fut]
            results[i] = fut.result()
            if progress:
                progress(done, len(specs), results[i])
    except BaseException:
        for f in futures:
            f.cancel()
        kill_live_runs()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return results  # type: ignore[return-value]


def _dask(specs, runs_dir, scheduler, progress, retry_failed):
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise UserError("--executor dask needs dask.distributed: pip install 'snowcal[dask]'") from None
    if not scheduler:
        raise UserError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    client = Client(scheduler, timeout="30s")
    try:
        futures = [client.submit(run_pile, s, str(runs_dir), None, retry_failed, pure=False) for s in specs]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[RunResult | None] = [None] * len(specs)
        for done, fut in enumerate(dask_completed(futures), 1):
            i = index[fut.key]
            results[i] = fut.result()
            if progress:
                progress(done, len(specs), results[i])
        return results  # type: ignore[return-value]
    finally:
        client.close()

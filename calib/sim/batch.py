"""Run many piles at once: a local pool of LIGGGHTS subprocesses, or Dask workers sharing the cache.

`run_batch` is the one entry point for piles; `batch_runner` wraps it as the run function
`run(specs, label)` that the route's stages and the measurement loop's Predictor take.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from calib.errors import UserError
from calib.sim.faults import DiskFull, MachineError
from calib.sim.runner import RunResult, allow_runs, kill_live_runs, liggghts_binary, run_pile
from calib.sim.spec import RunSpec

Progress = Callable[[int, int, RunResult], None]
RunFn = Callable[[Sequence[RunSpec], str], list[RunResult]]  # run(specs, label) -> results in spec order
ON_FAILURE = ("raise", "record")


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
    on_failure: str = "raise",
) -> list[RunResult]:
    """Run every spec (finished runs are reused from the cache); results in the order of `specs`.

    on_failure "record": a pile whose run or measurement raises becomes a 'crashed' result with the error
    as its reason (not cached), instead of stopping the batch ("raise", the default). Never for a failure
    of the machine: a pile killed from outside or a missing program is not recorded, the other piles
    finish and the batch then raises one MachineError; a full disk (DiskFull) stops the batch at once,
    finished runs kept."""
    if on_failure not in ON_FAILURE:
        raise ValueError(f"on_failure {on_failure!r}: expected one of {', '.join(ON_FAILURE)}")
    runs_dir = Path(runs_dir)
    if not specs:
        return []
    record = on_failure == "record"
    if executor == "local":
        jobs = jobs or default_jobs(max(s.np for s in specs))
        return _local(specs, runs_dir, jobs, progress, retry_failed, record)
    if executor == "dask":
        return _dask(specs, runs_dir, scheduler, progress, retry_failed, record)
    raise UserError(f"--executor {executor}: unknown executor (use local or dask)")


def batch_runner(
    runs_dir,
    progress_factory=None,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    retry_failed: bool = False,
    on_failure: str = "raise",
) -> RunFn:
    """The run function `run(specs, label)`: run_batch on `runs_dir` with these options.
    `progress_factory(label)` is a context manager yielding a progress callback (e.g.
    `calib.cli.common.progress_bar`), opened once per batch so that each batch shows its own bar."""

    def run(specs: Sequence[RunSpec], label: str) -> list[RunResult]:
        cm = progress_factory(label) if progress_factory else contextlib.nullcontext(None)
        with cm as cb:
            return run_batch(
                list(specs),
                runs_dir,
                jobs=jobs,
                executor=executor,
                scheduler=scheduler,
                progress=cb,
                retry_failed=retry_failed,
                on_failure=on_failure,
            )

    return run


class _Outcomes:
    """Results in spec order, the machine failures beside them, and the progress callback."""

    def __init__(self, specs, progress: Progress | None, record: bool):
        self.specs, self.progress, self.record = specs, progress, record
        self.results: list[RunResult | None] = [None] * len(specs)
        self.lost: list[MachineError] = []
        self.done = 0

    def take(self, i: int, fut) -> None:
        """The outcome of pile i's future: its result, a recorded error, a lost pile; DiskFull raises."""
        try:
            self.results[i] = fut.result()
        except DiskFull:
            raise
        except MachineError as err:
            self.lost.append(err)
            return
        except Exception as err:
            if not self.record:
                raise
            self.results[i] = _error_result(self.specs[i], err)
        self.done += 1
        if self.progress:
            self.progress(self.done, len(self.specs), self.results[i])

    def finish(self) -> list[RunResult]:
        if self.lost:
            n, more = len(self.lost), f" (and {len(self.lost) - 1} more)" if len(self.lost) > 1 else ""
            raise MachineError(
                f"{n} of {len(self.specs)} piles did not finish: {self.lost[0]}{more}; "
                f"{self.done} finished {'pile is' if self.done == 1 else 'piles are'} kept; "
                "run the same command again to retry"
            )
        return self.results  # type: ignore[return-value]


def _error_result(spec: RunSpec, err: Exception) -> RunResult:
    """A pile whose run or measurement raised, as a 'crashed' result (on_failure "record")."""
    return RunResult(
        key="measure-failed",
        status="crashed",
        reason=f"measuring the pile failed: {type(err).__name__}: {err}",
        run_dir="",
        seed=spec.seed,
        np=spec.np,
        build="",
        values=dict(spec.values),
    )


def _local(specs, runs_dir, jobs, progress, retry_failed, record):
    binary = liggghts_binary()
    out = _Outcomes(specs, progress, record)
    pool = ThreadPoolExecutor(max_workers=jobs)
    futures = {}
    try:
        futures = {pool.submit(run_pile, s, runs_dir, binary, retry_failed): i for i, s in enumerate(specs)}
        for fut in as_completed(futures):
            out.take(futures[fut], fut)
    except BaseException:
        for f in futures:
            f.cancel()
        kill_live_runs()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        allow_runs()
    return out.finish()


def _dask(specs, runs_dir, scheduler, progress, retry_failed, record):
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise UserError("--executor dask needs dask.distributed: pip install 'snowcal[dask]'") from None
    if not scheduler:
        raise UserError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    client = Client(scheduler, timeout="30s")
    out = _Outcomes(specs, progress, record)
    try:
        futures = [client.submit(run_pile, s, str(runs_dir), None, retry_failed, pure=False) for s in specs]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            out.take(index[fut.key], fut)
        return out.finish()
    finally:
        client.close()

"""The Dask executor on a real dask.distributed scheduler with two worker processes on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from calib.errors import UserError
from calib.sim.batch import run_batch
from calib.sim.spec import make_spec

pytestmark = pytest.mark.liggghts

COMPARE = (
    "left_deg",
    "right_deg",
    "mean_deg",
    "sector_deg",
    "n_kept",
    "n_inserted",
    "height_mm",
    "bulk_density_kg_m3",
    "discharge_s",
)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as c:
        yield c


def test_dask_batch_equals_local(cluster, session_tiny, tmp_path):
    specs = [make_spec(session_tiny, replicate=r) for r in range(2)]
    seen = []
    dask_res = run_batch(
        specs,
        tmp_path / "dask-runs",
        executor="dask",
        scheduler=cluster.scheduler_address,
        progress=lambda done, total, r: seen.append((done, total)),
    )
    assert [r.status for r in dask_res] == ["ok", "ok"], [r.reason for r in dask_res]
    assert not any(r.cached for r in dask_res)
    assert sorted(seen) == [(1, 2), (2, 2)]
    assert [r.seed for r in dask_res] == [s.seed for s in specs]  # results in the order of the specs
    # the same specs run by the local executor in another cache give the same numbers
    local = run_batch(specs, session_tiny.root / "runs", jobs=1)
    for d, loc in zip(dask_res, local):
        assert d.key == loc.key
        for k in COMPARE:
            a, b = np.asarray(d.observables[k], float), np.asarray(loc.observables[k], float)
            assert np.array_equal(a, b, equal_nan=True), (k, a, b)
    # and in the Dask run's own cache everything is now cached
    again = run_batch(specs, tmp_path / "dask-runs", executor="dask", scheduler=cluster.scheduler_address)
    assert all(r.cached for r in again)
    for r, d in zip(again, dask_res):
        assert np.array_equal(r.observables["sector_deg"], d.observables["sector_deg"], equal_nan=True)
        assert r.observables["mean_deg"] == d.observables["mean_deg"]


def test_dask_needs_a_scheduler(session_tiny, tmp_path):
    with pytest.raises(UserError, match="--scheduler"):
        run_batch([make_spec(session_tiny)], tmp_path, executor="dask", scheduler=None)


def test_unknown_executor(session_tiny, tmp_path):
    with pytest.raises(UserError, match="unknown executor"):
        run_batch([make_spec(session_tiny)], tmp_path, executor="slurm")

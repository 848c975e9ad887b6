"""Studies: the reduced Table I keeps the paper's ordering; pool, in-process and Dask runs agree."""

import numpy as np
import pytest

from eval.study import RunSpec, oracle, run_one, run_study, summarize


def _specs(runs=3):
    return [RunSpec(sim=dict(disturbance=d, seed=k), methods=("none", "filter", "oracle"), tags={"field": f})
            for f, d in (("homogeneous", None), ("disturbed", "recorded")) for k in range(runs)]


@pytest.fixture(scope="module")
def rows():
    return run_study(_specs(), workers=2, progress=False)


def test_reduced_table1_ordering(rows):
    s = {(r["field"], r["method"]): r["mean"] for r in summarize(rows, ("field", "method"))}
    # homogeneous: about 1 deg with and without correction
    assert 0.5 < s["homogeneous", "none"] < 2.0 and 0.5 < s["homogeneous", "filter"] < 2.0
    # strong disturbance: large uncorrected error, corrected far lower, oracle lowest
    assert s["disturbed", "none"] > 15.0
    assert s["disturbed", "filter"] < 3.5
    assert s["disturbed", "oracle"] < s["disturbed", "filter"] < s["disturbed", "none"] / 5


def test_pool_equals_in_process(rows):
    serial = run_study(_specs(), workers=1, progress=False)
    assert [r["rmse"] for r in serial] == [r["rmse"] for r in rows]


def test_dask_local_cluster_equals_pool(rows):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
            distributed.Client(c) as client:
        got = run_study(_specs(), client=client, progress=False)
    assert [(r["method"], r["rmse"]) for r in got] == [(r["method"], r["rmse"]) for r in rows]


def test_oracle_is_exact_without_noise_in_delta():
    import sim

    rec = sim.simulate(disturbance="recorded", seed=0)
    est = oracle(rec)
    np.testing.assert_array_equal(est.delta, rec.truth.delta)
    row = {r["method"]: r for r in run_one(RunSpec(sim=dict(disturbance="recorded", seed=0)))}
    assert row["oracle"]["delta_rmse"] == 0.0
    assert row["oracle"]["rmse"] < row["filter"]["rmse"]


def test_invalid_workers():
    with pytest.raises(ValueError, match=r"invalid workers=0 \(valid: an integer >= 1"):
        run_study([], workers=0, progress=False)


@pytest.mark.parametrize("kw, msg", [
    ({"methods": "filter"}, "expected a sequence of method names, got 'filter'"),
    ({"methods": ()}, "expected at least one method"),
    ({"methods": ("filter", "kalman")}, 'invalid method "kalman"'),
    ({"methods": ("filter",), "params": {"fitler": {"tau": 1.0}}}, r"got parameters for \['fitler'\]"),
])
def test_runspec_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        RunSpec(sim={"seed": 0}, **kw)


@pytest.mark.parametrize("workers", [2.7, True, "2"])
def test_workers_must_be_an_integer(workers):
    with pytest.raises(ValueError, match="invalid workers"):
        run_study([], workers=workers, progress=False)


def test_worker_initialiser_limits_blas_threads():
    """The pool initialiser caps the BLAS pools already loaded (numpy's) at one thread."""
    from threadpoolctl import threadpool_info

    from eval import study

    before = [p["num_threads"] for p in threadpool_info()]
    try:
        study._init_worker()
        assert all(p["num_threads"] == 1 for p in threadpool_info())
    finally:
        study._BLAS_LIMIT.restore_original_limits()
    assert [p["num_threads"] for p in threadpool_info()] == before

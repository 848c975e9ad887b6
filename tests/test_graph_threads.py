"""The second evaluation thread: bitwise the same results, errors raised, a forked child works."""

from __future__ import annotations

import multiprocessing
import sys

import numpy as np
import pytest

from estimators import JointGraphSmoother
from estimators.graph.threads import pair
from estimators.joint_graph import THREAD_MIN_SAMPLES
from tests.test_joint_graph import synthetic


@pytest.fixture(scope="module")
def long_clean():
    return synthetic(n=THREAD_MIN_SAMPLES + 500, seed=3)


def test_two_threads_give_bitwise_the_results_of_one(long_clean) -> None:
    one = JointGraphSmoother(threads=1).run(long_clean)
    two = JointGraphSmoother(threads=2).run(long_clean)
    np.testing.assert_array_equal(one.angle, two.angle)
    np.testing.assert_array_equal(one.quat1, two.quat1)
    np.testing.assert_array_equal(one.quat2, two.quat2)
    assert one.info["cost"] == two.info["cost"] and one.info["iterations"] == two.info["iterations"]


def test_pair_runs_both_and_raises_their_errors() -> None:
    assert pair(lambda: 1, lambda: 2, True) == (1, 2)
    assert pair(lambda: 1, lambda: 2, False) == (1, 2)

    def boom() -> int:
        raise ValueError("worker failed")

    with pytest.raises(ValueError, match="worker failed"):
        pair(boom, lambda: 2, True)
    with pytest.raises(ValueError, match="worker failed"):
        pair(lambda: 1, boom, True)


def _child_run(rec) -> float:
    return float(JointGraphSmoother(threads=2).run(rec).info["cost"])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork start method")
def test_a_forked_child_gets_its_own_worker_thread(long_clean) -> None:
    parent = JointGraphSmoother(threads=2).run(long_clean).info["cost"]  # the parent's worker thread exists now
    with multiprocessing.get_context("fork").Pool(1) as pool:
        child = pool.apply_async(_child_run, (long_clean,)).get(timeout=120)  # a hang would time out
    assert child == parent


def test_merge_adds_and_checks_shapes() -> None:
    from estimators.graph import NormalEquations

    a, b = NormalEquations(4, 3, 2), NormalEquations(4, 3, 2)
    b.H_diag += 1.0
    b.g_p += 2.0
    b.quadratic_cost = 3.0
    a.merge(b)
    assert np.all(a.H_diag == 1.0) and np.all(a.g_p == 2.0) and a.quadratic_cost == 3.0
    with pytest.raises(ValueError, match="n=4, d=3, m=2, got n=5"):
        a.merge(NormalEquations(5, 3, 2))


def test_the_environment_keeps_pairs_in_the_calling_thread(monkeypatch) -> None:
    import threading

    from estimators.graph.threads import ENV, enabled

    here = threading.get_ident()
    monkeypatch.setenv(ENV, "1")
    assert not enabled()
    a, b = pair(threading.get_ident, threading.get_ident, True)
    assert a == b == here
    monkeypatch.delenv(ENV)
    assert enabled()
    a, b = pair(threading.get_ident, threading.get_ident, True)
    assert a != here and b == here


def test_a_study_worker_runs_the_kernels_in_one_thread(monkeypatch) -> None:
    import eval.study as study
    from estimators.graph.threads import ENV, enabled

    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # restored after the test, as ENV (monkeypatch)
    study._init_worker()
    try:
        assert not enabled()
    finally:
        study._BLAS_LIMIT.restore_original_limits()  # type: ignore[union-attr]
        monkeypatch.delenv(ENV, raising=False)

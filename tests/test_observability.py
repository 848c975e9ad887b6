"""Unobservable motion: every registered estimator says so (a warning and info["observability"])."""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest
from fuzzing import vertical_axis as _vertical_axis

import sim
from estimators.registry import METHODS, make
from imujoint import Recording
from imujoint import quat as Q
from imujoint.plausibility import ImplausibleInputWarning, UnobservableWarning, observability


def _still(n: int = 300) -> Recording:
    """Both sensors at rest (a horizontal hinge): no motion; accelerometers measure gravity only."""
    t = np.arange(n) * 0.01
    q1 = np.tile(Q.from_axis_angle([1.0, 0, 0], 0.2), (n, 1))
    q2 = np.tile(Q.from_axis_angle([1.0, 0, 0], 0.2), (n, 1))
    acc = Q.rotate(Q.conj(q1), [0.0, 0.0, 9.81])
    return Recording(t=t, quat1=q1, quat2=Q.mul(Q.rot_z(np.full(n, 0.1)), q2), gyr1=np.zeros((n, 3)),
                     gyr2=np.zeros((n, 3)), acc1=acc, acc2=acc, axis1=[0, 1, 0], axis2=[0, 1, 0])


@functools.cache
def _moving() -> Recording:
    return sim.simulate(seed=2, duration=5.0, warmup=2.0)


def _run(name: str, rec: Recording):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = make(name).run(rec)
    return est, [w for w in caught if issubclass(w.category, UnobservableWarning)]


@pytest.mark.parametrize("name", list(METHODS))
def test_vertical_axis_is_reported_by_every_estimator(name):
    est, caught = _run(name, _vertical_axis())
    obs = est.info["observability"]
    assert obs["heading_observable"] is False and obs["rating"] == 0.0 and obs["heading_rating_max"] < 1e-9
    assert len(caught) == 1 and "heading offset unobservable" in str(caught[0].message)
    if est.delta_std is not None:  # the smoothers' own uncertainty shows it too: nothing constrains delta
        assert np.all(est.delta_std > 3.0)  # rad; measured pi (the wrapped prior spread)


@pytest.mark.parametrize("name", list(METHODS))
def test_no_motion_is_reported_by_every_estimator(name):
    est, caught = _run(name, _still())
    obs = est.info["observability"]
    assert obs["moving"] is False and obs["motion_deg"] < 1e-6 and obs["heading_observable"] is True
    assert [str(w.message).split(": ", 1)[1][:9] for w in caught] == ["no motion"]


@pytest.mark.parametrize("name", ["filter", "smoother_rel"])
def test_ordinary_motion_has_no_warning(name):
    est, caught = _run(name, _moving())
    obs = est.info["observability"]
    assert caught == [] and obs["moving"] and obs["heading_observable"]
    assert 0.5 < obs["rating"] <= 1.0  # measured 0.93: the finger's axis is near vertical a part of the time


def test_stages_are_checked_once():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make("smoother_rel").run(_vertical_axis())  # runs the heading smoother inside, twice
    assert [w.category for w in caught] == [UnobservableWarning]


def test_axis_identification_without_joint_motion():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = make("smoother_rel").run(_still())
    msgs = [str(w.message) for w in caught if issubclass(w.category, ImplausibleInputWarning)]
    assert len(msgs) == 1 and "too little joint motion to identify the axes" in msgs[0]
    assert est.info["axis_samples"] == 0


def test_every_registered_run_is_checked():
    for name in METHODS:
        est = make(name).inner  # the registry's AxesFirst wraps the estimator itself
        assert getattr(type(est).run, "checked", False), f"{name}: run() not decorated with checked_run"


def test_raw_signals_only():
    rec = _vertical_axis().replace(quat1=None, quat2=None)
    obs = observability(rec)
    assert obs["heading_observable"] is False and obs["moving"] is True
    still = _still().replace(quat1=None, quat2=None)
    assert observability(still)["moving"] is False


def test_unchecked_skips_the_checks():
    from estimators.base import unchecked
    from imujoint.plausibility import ImplausibleInputError

    rec = _moving()
    bad = rec.replace(t=rec.t * 1000)  # time in ms: refused
    with pytest.raises(ImplausibleInputError):
        make("smoother").run(bad)
    with unchecked(), warnings.catch_warnings():
        warnings.simplefilter("error")
        est = make("smoother").run(bad)  # its filter initialisation inside is not checked either
    assert "observability" not in est.info and np.isfinite(est.angle).all()
    assert "observability" in make("smoother").run(rec).info  # checked again after the block

"""Validation of the measurement interface: every error and its message."""

import numpy as np
import pytest

from imujoint import Estimate, InputError, Recording, Truth


def _q(n):
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    return q


def test_valid_recording_normalises_axes_and_small_quaternion_deviation():
    q = _q(3) * (1 + 1e-4)
    r = Recording(t=[0, 0.01, 0.02], quat1=q, quat2=_q(3), axis1=[0, 2, 0], axis2=[0, 0, 3])
    np.testing.assert_allclose(np.linalg.norm(r.quat1, axis=1), 1.0, atol=1e-15)
    np.testing.assert_array_equal(r.axis1, [0, 1, 0])
    assert r.n == 3 and abs(r.rate - 100.0) < 1e-9
    assert not r.t.flags.writeable


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"t": [[0, 1]]}, r"t: expected shape \(N,\), got shape \(1, 2\)"),
        ({"t": []}, "t: expected at least one sample, got 0"),
        ({"t": [0, np.nan]}, "t: expected finite times, got nan at index 1"),
        ({"t": [0, 0.1, 0.1]}, r"t: expected strictly increasing times, got duplicated time stamps \(1 in all\), "
         r"the first t\[1\] = t\[2\] = 0.1"),
        ({"t": [0, 0.2, 0.1]}, r"t: expected strictly increasing times, got t\[1\]=0.2 followed by t\[2\]=0.1"),
        ({"t": [0, 1], "gyr1": np.zeros((3, 3))}, r"gyr1: expected shape \(2, 3\) to match t, got shape \(3, 3\)"),
        ({"t": [0, 1], "acc2": np.zeros((2, 4))}, r"acc2: expected shape \(2, 3\) to match t, got shape \(2, 4\)"),
        ({"t": [0, 1], "gyr1": [[0, 0, np.inf], [0, 0, 0]]}, "gyr1: expected finite values or all-NaN rows, got inf at "
         "row 0"),
        ({"t": [0, 1], "gyr1": [[0, 0, 0], [np.nan, 0, 0]]}, "gyr1: expected a row to be all finite or all NaN"),
        ({"t": [0, 1], "quat1": [[1, 0, 0, 0], [1.1, 0, 0, 0]]}, r"quat1: expected unit quaternions .* got norm 1.1 "
         "at row 1"),
        ({"t": [0, 1], "axis1": [0, 0, 0]}, r"axis1: expected a finite non-zero axis, got \[0.0, 0.0, 0.0\]"),
        ({"t": [0, 1], "axis2": [0, 1]}, r"axis2: expected a 3-vector, got shape \(2,\)"),
        ({"t": [0, 1], "truth": Truth(angle=np.zeros(3))}, r"truth.angle: expected shape \(N,\) or \(N, k\) with N=2"),
        ({"t": [0, 1], "truth": Truth(delta=np.zeros((2, 2)))}, r"truth.delta: expected shape \(N,\) with N=2"),
        ({"t": [0, 1], "truth": Truth(quat1=[[2, 0, 0, 0], [1, 0, 0, 0]])}, "truth.quat1: expected unit quaternions"),
        ({"t": [0, 1], "truth": {"angle": [0, 0]}}, "truth: expected imujoint.Truth or None, got dict"),
    ],
)
def test_validation_errors(kw, msg):
    with pytest.raises(InputError, match=msg):
        Recording(**kw)


def test_dropout_rows_are_data():
    q = _q(3)
    q[1] = np.nan
    r = Recording(t=[0, 1, 2], quat1=q)
    assert np.isnan(r.quat1[1]).all() and np.isfinite(r.quat1[[0, 2]]).all()


def test_require_names_missing_and_present_fields():
    r = Recording(t=[0, 1], quat1=_q(2))
    with pytest.raises(InputError, match="X needs Recording fields quat2, axis1; this recording has quat1"):
        r.require("quat1", "quat2", "axis1", who="X")


def test_slice_and_replace_keep_validation():
    r = Recording(t=np.arange(5.0), quat1=_q(5), truth=Truth(angle=np.arange(5.0)))
    s = r.slice(1, 3)
    assert s.n == 2 and s.truth.angle.tolist() == [1.0, 2.0]
    with pytest.raises(InputError):
        r.replace(quat2=_q(4))


@pytest.mark.parametrize("kw, msg", [
    ({"quat2": _q(4)}, r"quat2: expected shape \(5, 4\) to match t, got shape \(4, 4\)"),
    ({"quat2": np.vstack([_q(4), [[1.1, 0, 0, 0]]])}, r"quat2: expected unit quaternions .* got norm 1.1 at row 4"),
    ({"gyr1": np.full((5, 3), np.inf)}, "gyr1: expected finite values or all-NaN rows, got inf at row 0"),
    ({"axis1": [0, 0, 0]}, "axis1: expected a finite non-zero axis"),
    ({"truth": {"angle": [0, 0]}}, "truth: expected imujoint.Truth or None, got dict"),
    ({"meta": []}, "meta: expected a dict, got list"),
])
def test_replace_checked_validates_the_changed_fields_like_replace(kw, msg):
    from imujoint.recording import replace_checked

    r = Recording(t=np.arange(5.0), quat1=_q(5))
    for f in (r.replace, lambda **c: replace_checked(r, **c)):
        with pytest.raises(InputError, match=msg):
            f(**kw)


def test_replace_checked_is_replace_without_checking_the_unchanged_fields_again():
    from imujoint.recording import replace_checked

    rng = np.random.default_rng(3)
    q = rng.standard_normal((6, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    g = rng.standard_normal((6, 3))
    g[2] = np.nan
    r = Recording(t=np.arange(6.0), quat1=q, gyr1=g, axis1=[0, 0, 1], meta={"a": 1})
    changes = {"quat2": q * (1 + 1e-4), "bias1": g, "axis2": [0, 2, 0], "truth": Truth(angle=np.zeros(6)),
               "meta": {"b": 2}}
    a, b = r.replace(**changes), replace_checked(r, **changes)
    for f in ("t", "quat1", "quat2", "gyr1", "bias1", "axis1", "axis2"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert not getattr(b, f).flags.writeable
    assert b.quat1 is r.quat1 and b.gyr1 is r.gyr1  # the unchanged arrays are r's own
    np.testing.assert_array_equal(a.truth.angle, b.truth.angle)
    assert b.meta == {"b": 2} and r.meta == {"a": 1} and r.quat2 is None
    with pytest.raises(TypeError, match="unknown or unchangeable Recording fields"):
        replace_checked(r, t=np.arange(6.0))


def test_estimate_fields():
    e = Estimate(t=np.zeros(2), angle=np.zeros(2), delta=np.zeros(2), quat1=_q(2), quat2=_q(2))
    assert e.info == {} and e.delta_std is None


def test_recording_owns_copies_of_caller_arrays():
    n = 5
    kw = {"t": np.arange(n, dtype=float), "quat1": _q(n), "quat2": _q(n), "axis1": np.array([0.0, 1.0, 0.0]),
          "axis2": np.array([0.0, 0.0, 1.0])}
    for f in ("gyr1", "gyr2", "acc1", "acc2", "mag1", "mag2", "bias1", "bias2"):
        kw[f] = np.ones((n, 3))
    tk = {"angle": np.zeros(n), "delta": np.zeros(n), "axis_inclination": np.zeros(n), "quat1": _q(n), "quat2": _q(n)}
    r = Recording(**kw, truth=Truth(**tk))
    before = {f: getattr(r, f).copy() for f in kw} | {f"truth.{f}": getattr(r.truth, f).copy() for f in tk}
    for a in (*kw.values(), *tk.values()):
        assert a.flags.writeable
        a[0] = 7.0  # must neither raise nor reach the recording
    for f in kw:
        np.testing.assert_array_equal(getattr(r, f), before[f], err_msg=f)
        assert not np.shares_memory(getattr(r, f), kw[f]), f
    for f in tk:
        np.testing.assert_array_equal(getattr(r.truth, f), before[f"truth.{f}"], err_msg=f)


def test_recording_t_is_independent_of_a_view_of_the_caller_array():
    base = np.arange(5.0)
    r = Recording(t=base[:])
    base[3] = 100.0
    assert r.t.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    s = r.slice(1, 4)
    assert not np.shares_memory(s.t, r.t)


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"t": [0, 1 + 5j, 2]}, r"^t: expected real numbers in seconds \(float\), got complex128$"),
        ({"t": np.array([0, 1 + 5j, 2])}, r"^t: expected real numbers in seconds \(float\), got complex128$"),
        ({"t": np.array(["2024-01-01T00:00:00", "2024-01-01T00:00:01"], dtype="datetime64[ns]")},
         r"^t: expected real numbers in seconds \(float\), got datetime64\[ns\]; convert to seconds"),
        ({"t": np.array([0, 10], dtype="timedelta64[ms]")}, r"got timedelta64\[ms\]; convert to seconds"),
        ({"t": ["0", "0.01", "x"]}, r"^t: expected real numbers in seconds \(float\), got strings \(<U4\)$"),
        ({"t": [True, False]}, r"^t: expected real numbers in seconds \(float\), got bool$"),
        ({"t": np.array([0.0, None, 2.0])}, r"^t: expected real numbers in seconds \(float\), got object$"),
        ({"t": [[0, 1], [2]]}, r"^t: expected real numbers in seconds \(float\), got a ragged sequence"),
        ({"t": [0, 1], "gyr1": np.zeros((2, 3), dtype=bool)}, r"^gyr1: expected real numbers \(float\), got bool$"),
        ({"t": [0, 1], "quat2": np.ones((2, 4), dtype=complex)}, r"^quat2: expected real numbers .*, got complex"),
        ({"t": [0, 1], "axis1": "0 1 0"}, r"^axis1: expected real numbers \(float\), got strings"),
        ({"t": [0, 1], "truth": Truth(angle=[0j, 1j])}, r"^truth.angle: expected real numbers in rad \(float\), got "
         "complex128$"),
    ],
)
def test_non_real_dtypes_are_rejected(kw, msg):
    with pytest.raises(InputError, match=msg):
        Recording(**kw)


def test_integer_times_are_accepted_as_float_seconds():
    r = Recording(t=np.arange(3, dtype=np.int32), gyr1=np.zeros((3, 3), dtype=np.int64))
    assert r.t.dtype == np.float64 and r.gyr1.dtype == np.float64 and r.t.tolist() == [0.0, 1.0, 2.0]

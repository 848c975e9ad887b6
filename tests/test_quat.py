"""Quaternion identities as property tests over batch shapes."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imujoint import quat as Q

SHAPES = st.sampled_from([(), (1,), (5,), (3, 1, 2)])


def _rand(shape, seed):
    return Q.random(shape, np.random.default_rng(seed))


@settings(max_examples=30, deadline=None)
@given(SHAPES, st.integers(0, 2**31))
def test_mul_inverse_is_identity(shape, seed):
    q = _rand(shape, seed)
    ident = Q.canonical(Q.mul(q, Q.conj(q)))
    np.testing.assert_allclose(ident, np.broadcast_to([1.0, 0, 0, 0], shape + (4,)), atol=1e-12)
    assert Q.mul(q, q).shape == shape + (4,)


@settings(max_examples=30, deadline=None)
@given(SHAPES, st.integers(0, 2**31))
def test_rotate_matches_matrix_and_composition(shape, seed):
    rng = np.random.default_rng(seed)
    a, b = Q.random(shape, rng), Q.random(shape, rng)
    v = rng.standard_normal(shape + (3,))
    np.testing.assert_allclose(Q.rotate(a, v), np.einsum("...ij,...j->...i", Q.to_matrix(a), v), atol=1e-12)
    np.testing.assert_allclose(Q.rotate(Q.mul(a, b), v), Q.rotate(a, Q.rotate(b, v)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(Q.rotate(a, v), axis=-1), np.linalg.norm(v, axis=-1), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(SHAPES, st.integers(0, 2**31))
def test_matrix_and_rotvec_roundtrips(shape, seed):
    q = _rand(shape, seed)
    np.testing.assert_allclose(Q.from_matrix(Q.to_matrix(q)), q, atol=1e-12)
    np.testing.assert_allclose(Q.canonical(Q.from_rotvec(Q.to_rotvec(q))), q, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(Q.to_rotvec(q), axis=-1), Q.angle(q), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(SHAPES, st.integers(0, 2**31))
def test_slerp_endpoints_and_midpoint(shape, seed):
    rng = np.random.default_rng(seed)
    a, b = Q.random(shape, rng), Q.random(shape, rng)
    np.testing.assert_allclose(Q.canonical(Q.slerp(a, b, np.zeros(shape))), a, atol=1e-12)
    np.testing.assert_allclose(Q.canonical(Q.slerp(a, b, np.ones(shape))), Q.canonical(b), atol=1e-9)
    mid = Q.slerp(a, b, np.full(shape, 0.5))
    np.testing.assert_allclose(Q.angle(Q.mul(Q.conj(a), mid)), Q.angle(Q.mul(Q.conj(mid), b)), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(SHAPES, st.integers(0, 2**31))
def test_from_two_vectors_turns_a_onto_b(shape, seed):
    rng = np.random.default_rng(seed)
    a, b = rng.standard_normal(shape + (3,)), rng.standard_normal(shape + (3,))
    q = Q.from_two_vectors(a, b)
    np.testing.assert_allclose(Q.rotate(q, Q.normalize(a)), Q.normalize(b), atol=1e-12)


def test_from_two_vectors_antiparallel():
    for a in ([0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]):
        q = Q.from_two_vectors(a, -np.asarray(a))
        np.testing.assert_allclose(Q.rotate(q, a), -np.asarray(a), atol=1e-12)


def test_rot_z_heading_and_wrap():
    q = Q.rot_z(np.array([0.3, -2.0]))
    h = Q.heading(Q.rotate(q, np.array([1.0, 0, 0])))
    np.testing.assert_allclose(h, [0.3, -2.0], atol=1e-15)
    np.testing.assert_array_equal(Q.wrap_to_pi([np.pi, -np.pi, 3 * np.pi]), [np.pi, np.pi, np.pi])
    np.testing.assert_allclose(Q.wrap_to_pi([2 * np.pi + 0.1, -0.1]), [0.1, -0.1], atol=1e-15)


def test_hand_computed_product():
    # i * j = k
    np.testing.assert_array_equal(Q.mul([0, 1.0, 0, 0], [0, 0, 1.0, 0]), [0, 0, 0, 1.0])
    # 90 deg about z turns x onto y
    np.testing.assert_allclose(Q.rotate(Q.from_axis_angle([0, 0, 1.0], np.pi / 2), [1.0, 0, 0]), [0, 1, 0], atol=1e-15)


def test_shape_errors_name_the_shape():
    import pytest

    with pytest.raises(ValueError, match=r"\(\.\.\., 4\), got shape \(3,\)"):
        Q.mul([1.0, 0, 0], [1.0, 0, 0, 0])

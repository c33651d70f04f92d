"""The rotation convention (so3.py): identities that define it."""

import jax
import jax.numpy as jnp
import numpy as np

from thrusttrack import so3


def test_hat_is_cross_and_vee_inverts():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w, a = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(so3.hat(w) @ a, np.cross(w, a), atol=1e-15)
        np.testing.assert_allclose(so3.vee(so3.hat(w)), w, atol=0)


def test_exp_log_roundtrip_including_near_zero_and_pi():
    rng = np.random.default_rng(1)
    angles = [0.0, 1e-9, 1e-5, 0.3, 1.0, 2.5, np.pi - 1e-4, np.pi - 1e-7, np.pi]
    for th in angles:
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        R = np.asarray(so3.exp(ax * th))
        assert so3.orthogonality_error(R) < 1e-14
        assert np.linalg.det(R) > 0
        phi = np.asarray(so3.log(R))
        np.testing.assert_allclose(np.asarray(so3.exp(phi)), R, atol=1e-9)
        if th < np.pi - 1e-3:
            np.testing.assert_allclose(phi, ax * th, atol=1e-9)


def test_exp_is_the_flow_of_body_rate():
    """d/dt R exp(t ŵ)... = R ŵ at t = 0 (Ṙ = Rŵ, body angular velocity)."""
    rng = np.random.default_rng(2)
    R = so3.random_rotation(rng)
    w = rng.normal(size=3)
    _, dR = jax.jvp(lambda t: R @ so3.exp(t * w), (0.0,), (1.0,))
    np.testing.assert_allclose(dR, R @ so3.hat(w), atol=1e-14)
    # a body-frame vector b has world coordinates R b
    Rz = np.asarray(so3.rot_z(np.pi / 2))
    np.testing.assert_allclose(Rz @ np.array([1.0, 0, 0]), [0, 1.0, 0], atol=1e-15)


def test_exp_derivative_finite_at_zero():
    g = jax.jacfwd(lambda p: so3.exp(p))(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(np.asarray(g)[:, :, 2], np.asarray(so3.hat(jnp.array([0, 0, 1.0]))), atol=1e-15)


def test_project_and_reorthonormalize():
    rng = np.random.default_rng(3)
    R = so3.random_rotation(rng)
    M = R + 1e-3 * rng.normal(size=(3, 3))
    P = np.asarray(so3.project(M))
    assert so3.orthogonality_error(P) < 1e-14 and np.linalg.det(P) > 0
    # the nearest rotation: closer to M than R is
    assert np.linalg.norm(P - M) <= np.linalg.norm(R - M) + 1e-15
    # one Newton polar step squares the orthogonality error
    d = 1e-6
    N = R @ (np.eye(3) + d * (lambda A: A + A.T)(rng.normal(size=(3, 3))))
    e0 = so3.orthogonality_error(N)
    e1 = so3.orthogonality_error(np.asarray(so3.reorthonormalize(N)))
    assert e1 < 10 * e0**2 + 1e-15


def test_quaternion_orders_roundtrip():
    rng = np.random.default_rng(4)
    for _ in range(10):
        R = so3.random_rotation(rng)
        for order in ("wxyz", "xyzw"):
            q = so3.to_quaternion(R, order)
            np.testing.assert_allclose(np.asarray(so3.from_quaternion(q, order)), R, atol=1e-12)
    # the scalar is where the order says: identity rotation
    np.testing.assert_allclose(so3.to_quaternion(np.eye(3), "xyzw"), [0, 0, 0, 1])


def test_random_rotation_is_uniform():
    """Haar measure: the trace's mean is 0 and E[R] = 0 (for uniform SO(3))."""
    rng = np.random.default_rng(5)
    Rs = np.array([so3.random_rotation(rng) for _ in range(4000)])
    assert abs(np.mean(np.trace(Rs, axis1=1, axis2=2))) < 0.06
    assert np.max(np.abs(Rs.mean(axis=0))) < 0.04
    # bounded draws stay below the bound
    for _ in range(50):
        R = so3.random_rotation(rng, max_angle=0.5)
        assert np.linalg.norm(np.asarray(so3.log(R))) <= 0.5 + 1e-12

"""The one rotation convention of thrusttrack.

Convention
----------
* ``R`` maps **body** coordinates to **world** coordinates: a vector with body
  coordinates ``b`` has world coordinates ``R @ b``.
* ``w`` (ω) is the **body** angular velocity, so ``Ṙ = R hat(w)``.
* ``hat(w) @ a == cross(w, a)``; ``vee(hat(w)) == w``.
* ``exp(phi)`` is the rotation by the angle ``|phi|`` about ``phi/|phi|`` (Rodrigues).
* Quaternions, where needed at a boundary, are unit quaternions with an explicit
  order argument; inside thrusttrack only matrices are used.

Every other module uses these functions; nothing else re-derives a rotation formula.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "project",
    "reorthonormalize",
    "orthogonality_error",
    "from_axis_angle",
    "rot_x",
    "rot_y",
    "rot_z",
    "from_quaternion",
    "to_quaternion",
    "random_rotation",
]


def hat(w):
    """Skew matrix of ``w`` (…,3) → (…,3,3), with ``hat(w) @ a = w × a``."""
    w = jnp.asarray(w)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([o, -z, y], axis=-1),
            jnp.stack([z, o, -x], axis=-1),
            jnp.stack([-y, x, o], axis=-1),
        ],
        axis=-2,
    )


def vee(S):
    """Inverse of :func:`hat` (uses the skew part of ``S``)."""
    S = jnp.asarray(S)
    return 0.5 * jnp.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def _safe_norm(w):
    sq = jnp.sum(w * w, axis=-1)
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0), sq


def exp(phi):
    """Rotation matrix of the rotation vector ``phi`` (rad), smooth through 0."""
    phi = jnp.asarray(phi)
    th, th2 = _safe_norm(phi)
    small = th2 < 1e-8
    ts = jnp.where(small, 1.0, th)
    # sin(t)/t and (1-cos t)/t^2 with series near 0
    a = jnp.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, jnp.sin(ts) / ts)
    b = jnp.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - jnp.cos(ts)) / (ts * ts))
    K = hat(phi)
    eye = jnp.eye(3, dtype=phi.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R):
    """Rotation vector of ``R`` (angle in [0, π]). Accurate near 0 and near π."""
    R = jnp.asarray(R)
    tr = jnp.trace(R, axis1=-2, axis2=-1)
    c = jnp.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    th = jnp.arccos(c)
    v = vee(R)  # = sin(th) * axis
    s = jnp.sin(th)
    small = th < 1e-6
    near_pi = th > jnp.pi - 1e-3
    gen = v * jnp.where(small, 1.0 + th * th / 6.0, th / jnp.where(small | near_pi, 1.0, s))[..., None]
    # near π: axis from the symmetric part, R + I ≈ 2 a aᵀ
    B = 0.5 * (R + jnp.swapaxes(R, -1, -2)) + jnp.eye(3, dtype=R.dtype) * (0.5 * (1.0 - tr))[..., None, None]
    # B = (1-c) a aᵀ (exact for rotations); pick the column of largest norm
    cols = jnp.swapaxes(B, -1, -2)
    idx = jnp.argmax(jnp.sum(cols * cols, axis=-1), axis=-1)
    col = jnp.take_along_axis(cols, idx[..., None, None], axis=-2)[..., 0, :]
    col = col / jnp.linalg.norm(col, axis=-1, keepdims=True)
    # fix the sign with the skew part (sin θ · a)
    sgn = jnp.where(jnp.sum(col * v, axis=-1) < 0.0, -1.0, 1.0)
    pi_vec = col * (sgn * th)[..., None]
    return jnp.where(near_pi[..., None], pi_vec, gen)


def project(M):
    """Nearest rotation (Frobenius norm) to a 3×3 matrix, via the SVD (host or traced)."""
    M = jnp.asarray(M)
    U, _, Vt = jnp.linalg.svd(M)
    d = jnp.sign(jnp.linalg.det(U @ Vt))
    D = jnp.ones(M.shape[:-1], dtype=M.dtype).at[..., -1].set(d)
    return (U * D[..., None, :]) @ Vt


def reorthonormalize(R):
    """One Newton step of the polar decomposition, ``R (3I − RᵀR)/2``.

    For an ``R`` within δ of SO(3) the result is within O(δ²); used by the
    integrator after every step, where δ is at the level of the truncation error.
    """
    RtR = jnp.swapaxes(R, -1, -2) @ R
    return R @ (1.5 * jnp.eye(3, dtype=R.dtype) - 0.5 * RtR)


def orthogonality_error(R):
    """‖RᵀR − I‖ (Frobenius), NumPy, for reports and tests."""
    R = np.asarray(R)
    return np.linalg.norm(np.swapaxes(R, -1, -2) @ R - np.eye(3), axis=(-2, -1))


def from_axis_angle(axis, angle):
    """Rotation by ``angle`` (rad) about ``axis`` (normalised here)."""
    axis = jnp.asarray(axis, dtype=float)
    return exp(axis / jnp.linalg.norm(axis) * angle)


def rot_x(a):
    return from_axis_angle([1.0, 0.0, 0.0], a)


def rot_y(a):
    return from_axis_angle([0.0, 1.0, 0.0], a)


def rot_z(a):
    return from_axis_angle([0.0, 0.0, 1.0], a)


def from_quaternion(q, order: str = "wxyz"):
    """Rotation matrix of a unit quaternion. ``order`` is ``"wxyz"`` (scalar first) or ``"xyzw"`` (scalar last)."""
    q = jnp.asarray(q, dtype=float)
    if order == "xyzw":
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    elif order == "wxyz":
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    else:
        raise ValueError(f"quaternion order: {order!r} is not one of 'wxyz', 'xyzw'")
    n = jnp.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def to_quaternion(R, order: str = "wxyz"):
    """Unit quaternion (scalar ≥ 0) of a rotation matrix, NumPy (boundary use)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([w, x, y, z])
    if q[0] < 0:
        q = -q
    q = q / np.linalg.norm(q)
    if order == "wxyz":
        return q
    if order == "xyzw":
        return q[[1, 2, 3, 0]]
    raise ValueError(f"quaternion order: {order!r} is not one of 'wxyz', 'xyzw'")


def random_rotation(rng: np.random.Generator, max_angle: float | None = None) -> np.ndarray:
    """A rotation drawn from ``rng``: uniform (Haar) on SO(3), or with angle ≤ ``max_angle``
    about a uniformly random axis (angle density ∝ sin²(θ/2), i.e. Haar restricted)."""
    if max_angle is None:
        q = rng.normal(size=4)
        return np.asarray(from_quaternion(q / np.linalg.norm(q)))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    # rejection-sample θ with density ∝ sin²(θ/2) on [0, max_angle]
    while True:
        th = rng.uniform(0.0, max_angle)
        if rng.uniform() <= np.sin(0.5 * th) ** 2 / max(np.sin(0.5 * min(max_angle, np.pi)) ** 2, 1e-300):
            return np.asarray(exp(axis * th))

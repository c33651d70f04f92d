"""Minimum-snap piecewise polynomials through waypoints at given times.

Minimising ∫‖p⁽⁴⁾‖² dt with the waypoints fixed gives, by the Euler–Lagrange
equation p⁽⁸⁾ = 0, degree-7 pieces that are C⁶ at the interior waypoints. With the
velocity, acceleration and jerk zero at the first and last waypoint the linear
conditions determine the 8 coefficients of every piece, so the optimum is the
solution of one linear system (no QP). Before the first time the reference holds
the first waypoint; after the last it holds the last one (all derivatives zero
there, so the snap steps from its terminal value to 0 at t_f).
"""

from __future__ import annotations

from math import factorial

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from ..errors import ParameterError
from .base import Trajectory
from .heading import ConstantYaw

__all__ = ["MinimumSnap"]

_DEG = 7
_NC = _DEG + 1


def _row(tau: float, j: int, h: float) -> np.ndarray:
    """Coefficients of d^j/dt^j of Σ c_k τ^k at local time τ, with τ = (t − t_i)/h."""
    r = np.zeros(_NC)
    for k in range(j, _NC):
        r[k] = factorial(k) / factorial(k - j) * tau ** (k - j) / h**j
    return r


def _solve(points: np.ndarray, times: np.ndarray) -> np.ndarray:
    n = len(times) - 1
    h = np.diff(times)
    N = _NC * n
    A = np.zeros((N, N))
    b = np.zeros((N, points.shape[1]))
    r = 0
    for i in range(n):
        A[r, _NC * i:_NC * (i + 1)] = _row(0.0, 0, h[i]); b[r] = points[i]; r += 1
        A[r, _NC * i:_NC * (i + 1)] = _row(1.0, 0, h[i]); b[r] = points[i + 1]; r += 1
    for j in (1, 2, 3):
        A[r, 0:_NC] = _row(0.0, j, h[0]); r += 1
        A[r, _NC * (n - 1):] = _row(1.0, j, h[-1]); r += 1
    for i in range(n - 1):
        for j in range(1, 7):
            A[r, _NC * i:_NC * (i + 1)] = _row(1.0, j, h[i])
            A[r, _NC * (i + 1):_NC * (i + 2)] = -_row(0.0, j, h[i + 1])
            r += 1
    assert r == N
    coeffs = np.linalg.solve(A, b)
    return coeffs.reshape(n, _NC, points.shape[1])


@pytree_dataclass
class MinimumSnap(Trajectory):
    """Minimum-snap reference through ``waypoints`` (K, 3) at strictly increasing ``times`` (K,)."""

    waypoints: object
    times: object
    heading: object = None
    coeffs: object = None

    def __post_init__(self):
        try:
            W = np.asarray(self.waypoints, dtype=float)
            T = np.asarray(self.times, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("MinimumSnap", "waypoints must be (K, 3) numbers and times (K,) numbers") from None
        if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] < 2:
            raise ParameterError("MinimumSnap.waypoints", f"must have shape (K, 3) with K ≥ 2, not {W.shape}")
        if T.shape != (W.shape[0],):
            raise ParameterError("MinimumSnap.times", f"must have one time per waypoint, shape ({W.shape[0]},), not {T.shape}")
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(T))):
            raise ParameterError("MinimumSnap", "waypoints and times must be finite")
        if not np.all(np.diff(T) > 0):
            raise ParameterError("MinimumSnap.times", "must be strictly increasing", T.tolist())
        object.__setattr__(self, "waypoints", jnp.asarray(W))
        object.__setattr__(self, "times", jnp.asarray(T))
        object.__setattr__(self, "coeffs", jnp.asarray(_solve(W, T)))
        if self.heading is None:
            object.__setattr__(self, "heading", ConstantYaw(0.0))

    def derivatives(self, t):
        T = self.times
        n = T.shape[0] - 1
        t = jnp.asarray(t, dtype=float)
        i = jnp.clip(jnp.searchsorted(T, t, side="right") - 1, 0, n - 1)
        h = T[i + 1] - T[i]
        tau = jnp.clip((t - T[i]) / h, 0.0, 1.0)
        inside = (t >= T[0]) & (t <= T[-1])
        c = self.coeffs[i]  # (8, 3)
        rows = []
        for j in range(5):
            # Horner on the j-th derivative's coefficients c_k k!/(k−j)!, k ≥ j
            val = jnp.zeros(3, dtype=c.dtype)
            for k in range(_NC - 1, j - 1, -1):
                val = val * tau + c[k] * (factorial(k) / factorial(k - j))
            val = val / h**j
            if j > 0:
                val = jnp.where(inside, val, 0.0)
            rows.append(val)
        return jnp.stack(rows)

    def position(self, t):
        return self.derivatives(t)[0]

"""Rotor limits as a certified box: the largest box u ∈ [u_lo, u_hi], |τ_i| ≤ τ̄_i inside the
polytope the rotors can produce (docs/bounded.md §9).

Four rotors at body positions r_j = (x_j, y_j, 0), spinning in direction d_j = ±1 (thrust along
body z), with a drag torque κ f_j per rotor, give the wrench (RotorPy's convention)

    (u, τ) = M f,   M = [1 … 1; y_j …; −x_j …; κ d_j …]     (4 × 4),

and rotor thrusts f ∈ [f_min, f_max]⁴ give the polytope P = {w : f_min ≤ M⁻¹w ≤ f_max} (M
invertible). A box lies inside P iff its 16 vertices do: P is convex and the box is the convex
hull of its vertices; each row of M⁻¹w is linear, so its extremes over the box are at vertices.
Per rotor j, with M⁻¹ = [a_j, b_j] (a_j the thrust column):

    max_box f_j = a_j·(u_hi if a_j > 0 else u_lo) + Σ_i |b_ji| τ̄_i ,   min_box f_j likewise,

which :func:`largest_box` uses in closed form and :func:`box_inside` checks on the vertices.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from .._validate import finite_scalar
from ..errors import ParameterError
from ..plant import Limits

__all__ = ["Rotors", "largest_box", "box_vertices", "box_inside", "rotor_thrusts", "quadrotor_rotors"]


@dataclasses.dataclass(frozen=True)
class Rotors:
    """Four rotors: positions (4, 2) or (4, 3) m in the body frame (body z the thrust axis),
    directions (4,) ±1, drag κ m (yaw torque per newton of thrust), thrust range [f_min, f_max] N."""

    positions: object
    directions: object
    drag: float
    f_max: float
    f_min: float = 0.0

    def __post_init__(self):
        pos = np.asarray(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[0] != 4 or pos.shape[1] not in (2, 3) or not np.all(np.isfinite(pos)):
            raise ParameterError("Rotors.positions", "must be a finite (4, 2) or (4, 3) array, m", self.positions)
        d = np.asarray(self.directions, dtype=float)
        if d.shape != (4,) or not np.all(np.abs(d) == 1):
            raise ParameterError("Rotors.directions", "must be four of ±1", self.directions)
        finite_scalar("Rotors.drag", self.drag, positive=True)
        hi = finite_scalar("Rotors.f_max", self.f_max, positive=True)
        lo = finite_scalar("Rotors.f_min", self.f_min, nonneg=True)
        if not lo < hi:
            raise ParameterError("Rotors.f_min", f"must be < f_max = {hi:g}", lo)
        object.__setattr__(self, "positions", pos[:, :2])
        object.__setattr__(self, "directions", d)
        M = self.allocation
        if abs(np.linalg.det(M)) < 1e-12 * np.linalg.norm(M) ** 4:
            raise ParameterError("Rotors.positions", "the allocation matrix is singular", pos)

    @property
    def allocation(self) -> np.ndarray:
        """M (4, 4): (u, τx, τy, τz) = M f."""
        x, y = self.positions[:, 0], self.positions[:, 1]
        return np.vstack([np.ones(4), y, -x, float(self.drag) * self.directions])

    @staticmethod
    def x_config(arm: float, drag: float, f_max: float, f_min: float = 0.0) -> "Rotors":
        """The X configuration: rotors at arm·(±1, ±1)/√2, as RotorPy's (1: +x+y, 2: +x−y, 3: −x−y,
        4: −x+y), directions (1, −1, 1, −1)."""
        a = finite_scalar("arm", arm, positive=True) / np.sqrt(2.0)
        return Rotors(a * np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=float), (1, -1, 1, -1), drag, f_max, f_min)


def rotor_thrusts(rotors: Rotors, u, tau) -> np.ndarray:
    """(..., 4) rotor thrusts f = M⁻¹(u, τ) for thrusts (...,) and torques (..., 3)."""
    w = np.concatenate([np.asarray(u, dtype=float)[..., None], np.asarray(tau, dtype=float)], axis=-1)
    return w @ np.linalg.inv(rotors.allocation).T


def box_vertices(limits: Limits) -> np.ndarray:
    """(16, 4) the vertices (u, τx, τy, τz) of the box of ``limits``."""
    tm = np.asarray(limits.torque_max, dtype=float)
    us = (float(limits.thrust_min), float(limits.thrust_max))
    return np.array([(u, sx * tm[0], sy * tm[1], sz * tm[2]) for u, sx, sy, sz in itertools.product(us, *[(-1, 1)] * 3)])


def box_inside(limits: Limits, rotors: Rotors, *, rtol: float = 0.0) -> bool:
    """Whether the box of ``limits`` lies in the rotor polytope (its 16 vertices do; exact)."""
    f = rotor_thrusts(rotors, box_vertices(limits)[:, 0], box_vertices(limits)[:, 1:])
    tol = rtol * float(rotors.f_max)
    return bool(np.all(f >= float(rotors.f_min) - tol) and np.all(f <= float(rotors.f_max) + tol))


def largest_box(rotors: Rotors, thrust_min: float, thrust_max: float, shape=(1.0, 1.0, 1.0)) -> Limits:
    """The certified box for a thrust range [thrust_min, thrust_max] N: the torque box τ̄ = s·shape
    with the largest s such that the box lies in the rotor polytope (closed form, module doc).

    Criterion: the thrust range is what the manoeuvre needs (given); the torque box keeps the
    given proportions (e.g. ∝ diag J: the same angular-acceleration authority on every axis)
    and is as large as the rotors allow for that range. ParameterError when the range itself
    does not fit (no s > 0).
    """
    lo = finite_scalar("thrust_min", thrust_min, positive=True)
    hi = finite_scalar("thrust_max", thrust_max, positive=True)
    if not lo < hi:
        raise ParameterError("thrust_min", f"must be < thrust_max = {hi:g}", lo)
    shp = np.asarray(shape, dtype=float)
    if shp.shape != (3,) or not np.all(np.isfinite(shp)) or not np.all(shp > 0):
        raise ParameterError("shape", "must be three numbers > 0", shape)
    Minv = np.linalg.inv(rotors.allocation)
    a, b = Minv[:, 0], Minv[:, 1:]
    spread = np.abs(b) @ shp                               # Σ_i |b_ji| shape_i, per rotor
    f_top = np.maximum(a * hi, a * lo)
    f_bot = np.minimum(a * hi, a * lo)
    room = np.minimum(float(rotors.f_max) - f_top, f_bot - float(rotors.f_min))
    s = float(np.min(room / spread))
    if not s > 0:
        raise ParameterError("thrust_max", f"the thrust range [{lo:g}, {hi:g}] N alone does not fit the rotors "
                             f"(per-rotor [{float(rotors.f_min):g}, {float(rotors.f_max):g}] N)", (lo, hi))
    return Limits(torque_max=s * shp, thrust_min=lo, thrust_max=hi)


def quadrotor_rotors() -> Rotors:
    """The rotor set of ``quadrotor-guaranteed`` (the paper's 0.5 kg quadrotor, J = diag(.003, .003,
    .005) kg·m²): X configuration, arm 0.17 m (moment arm 0.12 m), drag κ = 0.016 m (yaw torque per
    newton, k_m/k_η), f ∈ [0, 2.5] N per rotor (thrust-to-weight 2.04). Stated, not measured."""
    return Rotors.x_config(0.17, 0.016, 2.5)

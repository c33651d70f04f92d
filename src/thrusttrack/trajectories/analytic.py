"""Built-in analytic references with closed-form derivatives (checked against
automatic differentiation in the tests).

All are of the form p_d(t) = c + v₀ t + Σ_axes A sin(ω t + φ), per world axis.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from .._validate import finite_array, finite_scalar, per_axis
from .base import Trajectory
from .heading import ConstantYaw

__all__ = ["Setpoint", "Hover", "Circle", "Helix", "FigureEight", "Lissajous"]


class _Sinusoidal(Trajectory):
    def _coefficients(self):  # -> center, velocity, amplitude, omega, phase (each (3,))
        raise NotImplementedError

    def position(self, t):
        c, v0, A, w, ph = self._coefficients()
        return c + v0 * t + A * jnp.sin(w * t + ph)

    def derivatives(self, t):
        c, v0, A, w, ph = self._coefficients()
        t = jnp.asarray(t, dtype=float)
        rows = []
        for k in range(5):
            s = A * w**k * jnp.sin(w * t + ph + k * jnp.pi / 2)
            if k == 0:
                s = s + c + v0 * t
            elif k == 1:
                s = s + v0
            rows.append(s)
        return jnp.stack(rows)


def _heading(h):
    return ConstantYaw(0.0) if h is None else h


@pytree_dataclass
class Setpoint(_Sinusoidal):
    """Hold a fixed position (m)."""

    point: object = (0.0, 0.0, 0.0)
    heading: object = None

    def __post_init__(self):
        object.__setattr__(self, "point", jnp.asarray(finite_array("Setpoint.point", self.point, (3,))))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _coefficients(self):
        z = jnp.zeros(3)
        return self.point, z, z, z, z


def Hover(position=(0.0, 0.0, 0.0), heading=None) -> Setpoint:
    """Alias of :class:`Setpoint`."""
    return Setpoint(position, heading)


@pytree_dataclass
class Circle(_Sinusoidal):
    """Horizontal circle: x = cx + r cos(2πt/T), y = cy + r sin(2πt/T), z = cz."""

    radius: float = 1.0
    period: float = 5.0
    center: object = (0.0, 0.0, 0.0)
    heading: object = None

    def __post_init__(self):
        object.__setattr__(self, "radius", jnp.asarray(finite_scalar("Circle.radius", self.radius, positive=True)))
        object.__setattr__(self, "period", jnp.asarray(finite_scalar("Circle.period", self.period, positive=True)))
        object.__setattr__(self, "center", jnp.asarray(finite_array("Circle.center", self.center, (3,))))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _coefficients(self):
        W = 2 * jnp.pi / self.period
        A = jnp.stack([self.radius, self.radius, 0.0 * self.radius])
        return self.center, jnp.zeros(3), A, jnp.stack([W, W, 0.0 * W]), jnp.array([jnp.pi / 2, 0.0, 0.0])


@pytree_dataclass
class Helix(_Sinusoidal):
    """Circle of ``radius`` and ``period`` in the xy-plane, climbing at ``climb`` m/s along z."""

    radius: float = 1.0
    period: float = 10.0
    climb: float = 0.1
    center: object = (0.0, 0.0, 0.0)
    heading: object = None

    def __post_init__(self):
        object.__setattr__(self, "radius", jnp.asarray(finite_scalar("Helix.radius", self.radius, positive=True)))
        object.__setattr__(self, "period", jnp.asarray(finite_scalar("Helix.period", self.period, positive=True)))
        object.__setattr__(self, "climb", jnp.asarray(finite_scalar("Helix.climb", self.climb)))
        object.__setattr__(self, "center", jnp.asarray(finite_array("Helix.center", self.center, (3,))))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _coefficients(self):
        W = 2 * jnp.pi / self.period
        A = jnp.stack([self.radius, self.radius, 0.0 * self.radius])
        v0 = jnp.stack([0.0 * self.climb, 0.0 * self.climb, self.climb])
        return self.center, v0, A, jnp.stack([W, W, 0.0 * W]), jnp.array([jnp.pi / 2, 0.0, 0.0])


@pytree_dataclass
class FigureEight(_Sinusoidal):
    """Lissajous 1:2 figure-eight: x = cx + a sin(Ωt), y = cy + b sin(2Ωt), z = cz + c sin(Ωt), Ω = 2π/T."""

    a: float = 1.0
    b: float = 0.5
    period: float = 8.0
    center: object = (0.0, 0.0, 0.0)
    c: float = 0.0
    heading: object = None

    def __post_init__(self):
        object.__setattr__(self, "a", jnp.asarray(finite_scalar("FigureEight.a", self.a)))
        object.__setattr__(self, "b", jnp.asarray(finite_scalar("FigureEight.b", self.b)))
        object.__setattr__(self, "c", jnp.asarray(finite_scalar("FigureEight.c", self.c)))
        object.__setattr__(self, "period", jnp.asarray(finite_scalar("FigureEight.period", self.period, positive=True)))
        object.__setattr__(self, "center", jnp.asarray(finite_array("FigureEight.center", self.center, (3,))))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _coefficients(self):
        W = 2 * jnp.pi / self.period
        return (self.center, jnp.zeros(3), jnp.stack([self.a, self.b, self.c]),
                jnp.stack([W, 2 * W, W]), jnp.zeros(3))


@pytree_dataclass
class Lissajous(_Sinusoidal):
    """General per-axis sinusoid p = center + velocity·t + amplitude·sin(omega·t + phase)."""

    amplitude: object = (1.0, 1.0, 0.0)
    omega: object = (1.0, 2.0, 0.0)
    phase: object = (0.0, 0.0, 0.0)
    center: object = (0.0, 0.0, 0.0)
    velocity: object = (0.0, 0.0, 0.0)
    heading: object = None

    def __post_init__(self):
        for name in ("amplitude", "omega", "phase", "center", "velocity"):
            object.__setattr__(self, name, jnp.asarray(per_axis(f"Lissajous.{name}", getattr(self, name))))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _coefficients(self):
        return self.center, self.velocity, self.amplitude, self.omega, self.phase

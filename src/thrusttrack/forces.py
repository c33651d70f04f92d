"""Known forces f(p, v) and torques f_ω(s) (paper §II), world and body frame.

A force is a pytree with ``__call__(p, v, mass) -> (3,)`` world-frame force in N,
written with ``jax.numpy`` so that the law can differentiate it. ``constant``
(a class attribute) says whether it depends on the state: when every known force
is constant the law uses the closed form of §III.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass
from ._validate import finite_array, finite_scalar, per_axis
from .errors import ParameterError

__all__ = [
    "Gravity",
    "ConstantForce",
    "LinearDrag",
    "QuadraticDrag",
    "ForceFunction",
    "TorqueFunction",
    "safe_norm",
    "total_force",
    "total_torque",
]


def safe_norm(v, axis=-1):
    """‖v‖ whose derivatives are finite at v = 0 (they are set to 0 there)."""
    sq = jnp.sum(v * v, axis=axis)
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


@pytree_dataclass
class Gravity:
    """Uniform gravity, f = m·(0, 0, −g). ``g`` in m/s² (≥ 0)."""

    g: float = 9.81
    constant = True

    def __post_init__(self):
        object.__setattr__(self, "g", jnp.asarray(finite_scalar("Gravity.g", self.g, nonneg=True)))

    def __call__(self, p, v, mass):
        return mass * jnp.array([0.0, 0.0, -1.0]) * self.g


@pytree_dataclass
class ConstantForce:
    """A constant world-frame force F (N)."""

    force: object
    constant = True

    def __post_init__(self):
        object.__setattr__(self, "force", jnp.asarray(finite_array("ConstantForce.force", self.force, (3,))))

    def __call__(self, p, v, mass):
        return self.force


@pytree_dataclass
class LinearDrag:
    """f = −c v (world frame), c ≥ 0 in N·s/m; a scalar or one per world axis."""

    c: object
    constant = False

    def __post_init__(self):
        object.__setattr__(self, "c", jnp.asarray(per_axis("LinearDrag.c", self.c, nonneg=True)))

    def __call__(self, p, v, mass):
        return -self.c * v


@pytree_dataclass
class QuadraticDrag:
    """f = −c ‖v‖ v (world frame), c ≥ 0 in N·s²/m²."""

    c: float
    constant = False

    def __post_init__(self):
        object.__setattr__(self, "c", jnp.asarray(finite_scalar("QuadraticDrag.c", self.c, nonneg=True)))

    def __call__(self, p, v, mass):
        return -self.c * safe_norm(v) * v


@pytree_dataclass(meta=("fn",))
class ForceFunction:
    """Any force ``fn(p, v) -> (3,)`` written with ``jax.numpy`` (world frame, N)."""

    fn: Callable
    constant = False

    def __post_init__(self):
        if not callable(self.fn):
            raise ParameterError("ForceFunction.fn", "must be a callable fn(p, v) -> (3,) array", self.fn)
        out = np.asarray(self.fn(jnp.zeros(3), jnp.zeros(3)))
        if out.shape != (3,):
            raise ParameterError("ForceFunction.fn", f"must return shape (3,), returned {out.shape}")

    def __call__(self, p, v, mass):
        return jnp.asarray(self.fn(p, v), dtype=p.dtype)


@pytree_dataclass(meta=("fn",))
class TorqueFunction:
    """A known body-frame torque ``fn(p, v, R, w) -> (3,)`` in N·m (paper's f_ω)."""

    fn: Callable

    def __post_init__(self):
        if not callable(self.fn):
            raise ParameterError("TorqueFunction.fn", "must be a callable fn(p, v, R, w) -> (3,)", self.fn)

    def __call__(self, p, v, R, w):
        return jnp.asarray(self.fn(p, v, R, w), dtype=p.dtype)


def total_force(forces, p, v, mass):
    f = jnp.zeros(3, dtype=p.dtype)
    for force in forces:
        f = f + force(p, v, mass)
    return f


def total_torque(torques, p, v, R, w):
    t = jnp.zeros(3, dtype=p.dtype)
    for torque in torques:
        t = t + torque(p, v, R, w)
    return t


def check_forces(field: str, forces) -> tuple:
    if forces is None:
        return ()
    if not isinstance(forces, (list, tuple)):
        forces = (forces,)
    for i, f in enumerate(forces):
        if not callable(f):
            raise ParameterError(f"{field}[{i}]", "must be a force such as tt.Gravity(9.81) or tt.ForceFunction(fn)", f)
    return tuple(forces)

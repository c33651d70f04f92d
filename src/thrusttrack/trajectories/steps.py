"""A desired path that jumps: piecewise-constant setpoints (the hop of docs/bounded.md §10–11)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .._validate import finite_array
from ..errors import ParameterError
from .base import Trajectory
from .heading import ConstantYaw

__all__ = ["Steps"]


@pytree_dataclass
class Steps(Trajectory):
    """p_d(t) = points[k] for times[k−1] ≤ t < times[k] (points[0] before times[0], the last from
    the last time on); every derivative is 0 (a jump has none: the law tracking it directly sees a
    step, the feedback governor of laws/erg.py only p_d). Element-wise JAX (the generated C prints
    it). points (n, 3) m, n ≥ 2; times (n − 1,) s, strictly increasing."""

    points: object
    times: object
    heading: object = None

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=float) if not isinstance(self.points, str) else None
        if pts is None or pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ParameterError("Steps.points", "must be n ≥ 2 points (n, 3)", self.points)
        pts = finite_array("Steps.points", pts, pts.shape)
        ts = finite_array("Steps.times", self.times, (pts.shape[0] - 1,))
        if not np.all(np.diff(ts) > 0):
            raise ParameterError("Steps.times", "must be strictly increasing", self.times)
        object.__setattr__(self, "points", jnp.asarray(pts))
        object.__setattr__(self, "times", jnp.asarray(ts))
        object.__setattr__(self, "heading", ConstantYaw(0.0) if self.heading is None else self.heading)

    def position(self, t):
        t = jnp.asarray(t, dtype=float)
        jumps = self.points[1:] - self.points[:-1]
        on = (t >= self.times)[:, None]
        return self.points[0] + jnp.sum(jnp.where(on, jumps, 0.0), axis=0)

    def derivatives(self, t):
        p = self.position(t)
        return jnp.concatenate([p[None], jnp.zeros((4, 3), dtype=p.dtype)])

"""RotorPy's motion-capture noise model (``rotorpy.sensors.external_mocap.MotionCapture``,
``with_noise=True``, no artifacts), seeded: what the controller measures of the state.

x_m = x + s·n_x,  v_m = v + s·n_v,  ω_m = ω + s·n_ω,  R_m = R·Exp(s·n_φ),  s = √(rate/2),
n_· ~ N(0, diag(density²)) per axis, independent per sample; ``rate`` is the sampling rate
(RotorPy builds its MotionCapture with the simulation rate). RotorPy perturbs the attitude
by the rotation nearest to I + hat(δφ); Exp(δφ) differs from it by O(‖δφ‖³) (≈ 4e-8 rad at
the default densities and 100 Hz). The draws come from ``jax.random`` with the key
``fold_in(PRNGKey(seed), sample index)``: one case's noise depends on its seed only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import so3
from .._pytree import pytree_dataclass
from .._validate import per_axis
from ..body import State
from ..errors import ParameterError

__all__ = ["MocapNoise", "ROTORPY_DEFAULT", "measure", "key_of", "draws", "perturb", "N_DRAWS"]

N_DRAWS = 12   # standard normals per sample: (4, 3), position, velocity, attitude, rate

# MotionCapture's default mocap_params densities (m/√Hz, m/s/√Hz, rad/√Hz, rad/s/√Hz)
ROTORPY_DEFAULT = dict(pos=0.0005, vel=0.005, att=0.0005, rate=0.0005)


@pytree_dataclass
class MocapNoise:
    """Noise densities per axis (a number or (3,), ≥ 0); defaults: RotorPy's MotionCapture
    defaults. The seed of the draws is the run's (``simulate_rotors(seed=...)``, one per case)."""

    pos: object = ROTORPY_DEFAULT["pos"]
    vel: object = ROTORPY_DEFAULT["vel"]
    att: object = ROTORPY_DEFAULT["att"]
    rate: object = ROTORPY_DEFAULT["rate"]

    def __post_init__(self):
        for k in ("pos", "vel", "att", "rate"):
            object.__setattr__(self, k, jnp.asarray(per_axis(f"mocap_noise.{k}", getattr(self, k), nonneg=True)))


def key_of(seed) -> np.ndarray:
    """The noise key of a case: PRNGKey(seed) as a uint32 pair (batchable: one seed per case);
    ``seed`` an integer in [0, 2³²)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**32:
        raise ParameterError("seed", "must be an integer in [0, 2**32)", seed)
    return np.asarray(jax.random.key_data(jax.random.PRNGKey(int(seed))))


def draws(key, j):
    """The standard normals (4, 3) of sample j (``key``: :func:`key_of` the case's seed)."""
    k = jax.random.fold_in(jax.random.wrap_key_data(key), j)
    return jax.random.normal(k, (4, 3), dtype=jnp.float64)


def measure(noise: MocapNoise, key, j, rate, state: State) -> State:
    """The measured state at sample j (``key``: :func:`key_of` the case's seed)."""
    return perturb(noise, draws(key, j), rate, state)


def perturb(noise: MocapNoise, n, rate, state: State) -> State:
    """The measured state of ``state`` with the sample's standard normals ``n`` (4, 3)
    (:func:`draws`; the generated C loop is fed them, drawn outside it)."""
    s = jnp.sqrt(rate / 2.0)
    dphi = s * noise.att * n[2]
    return State(state.p + s * noise.pos * n[0], state.v + s * noise.vel * n[1], state.R @ so3.exp(dphi),
                 state.w + s * noise.rate * n[3])

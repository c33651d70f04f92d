"""Shared test helpers: the paper's vehicles, random states, and the exact dV/dt
along the closed-loop vector field (forward-mode derivative, not a difference)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import thrusttrack as tt
from thrusttrack import so3
from thrusttrack.laws.extension import Ext
from thrusttrack.plant import Plant, plant_derivative

QUAD = dict(mass=0.5, inertia=[0.003, 0.003, 0.005], thrust_axis=[0, 0, 1])
NANOSAT = dict(mass=4.0, inertia=[0.03, 0.03, 0.015], thrust_axis=[1, 0, 0])


def quadrotor():
    return tt.RigidBody(**QUAD)


def nanosat():
    return tt.RigidBody(**NANOSAT)


def random_states(rng: np.random.Generator, n: int, u_scale: float, *, positive_u=False, w_scale=2.0):
    """n random (t, State, (u, u_dot)): any R (Haar), ω ~ N(0, w_scale²), u ≠ 0."""
    out = []
    for _ in range(n):
        t = rng.uniform(0.0, 10.0)
        p = rng.normal(size=3)
        v = rng.normal(size=3)
        R = so3.random_rotation(rng)
        w = rng.normal(scale=w_scale, size=3)
        u = rng.uniform(0.3, 2.0) * u_scale
        if not positive_u and rng.uniform() < 0.3:
            u = -u
        ud = rng.normal() * u_scale
        out.append((t, tt.State(jnp.asarray(p), jnp.asarray(v), jnp.asarray(R), jnp.asarray(w)), (u, ud)))
    return out


def dV_dt(ctrl, plant: Plant, t, state, ext, law_fn=None, which="V"):
    """See :func:`dV_dt_params`; jitted. ``which``: the diagnostic differentiated ("V" or "V_heading")."""
    return _dV_jit(ctrl.params, ctrl.trajectory, plant, jnp.asarray(t, dtype=float), state,
                   (jnp.asarray(ext[0], dtype=float), jnp.asarray(ext[1], dtype=float)), law_fn or ctrl.law, which)


def dV_dt_params(params, traj, plant: Plant, t, state, ext, law_fn, which="V"):
    """(dV/dt exact, Command, Diagnostics) at (t, state, ext) along the closed loop with ``plant``.

    V is taken from the law's diagnostics as a function of (t, state, ext); the
    tangent is the plant's true vector field (eqs. 2–4, with its disturbance)
    driven by the law's own torque and ü, and (u̇, ü) for the thrust states.
    """
    ext = Ext(jnp.asarray(ext[0], dtype=float), jnp.asarray(ext[1], dtype=float))
    dist = (jnp.zeros(3), jnp.zeros(3)) if plant.disturbance is None else plant.disturbance(t, state)

    def V_of(t_, p, v, R, w, u, ud):
        ref = traj.reference(t_)
        _, diag = law_fn(params, tt.State(p, v, R, w), Ext(u, ud), ref, dist)
        return getattr(diag, which)

    ref = traj.reference(t)
    cmd, diag = law_fn(params, state, ext, ref, dist)
    ds = plant_derivative(plant, t, state, ext.u, cmd.torque)
    _, dV = jax.jvp(V_of, (jnp.asarray(t, dtype=float), state.p, state.v, state.R, state.w, ext.u, ext.u_dot),
                    (jnp.ones(()), ds.p, ds.v, ds.R, ds.w, ext.u_dot, cmd.thrust_ddot))
    return dV, cmd, diag


_dV_jit = jax.jit(dV_dt_params, static_argnames=("law_fn", "which"))


def matched(a, b):
    """``b`` reordered to ``a`` by the nearest-neighbour assignment on |a_i − b_j| (SciPy's
    linear_sum_assignment): no sort, which a last-bit difference in a real part can flip between
    the two members of a conjugate pair."""
    from scipy.optimize import linear_sum_assignment

    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    rows, cols = linear_sum_assignment(np.abs(a[:, None] - b[None, :]))
    return b[cols[np.argsort(rows)]]


def perturbed_plant(plant: Plant) -> Plant:
    """A plant off the model in every declared way at once (docs/bounded.md §3.5, §12): mass ×0.93,
    inertia ×(0.85, 1.15, 0.9) per axis, a constant force and torque; for the error-dynamics identities."""
    body = plant.body
    J = np.asarray(body.inertia)
    return tt.Plant(tt.RigidBody(0.93 * float(body.mass), np.diag(J) * np.array([0.85, 1.15, 0.9]), body.thrust_axis),
                    forces=plant.forces,
                    disturbance=tt.disturbances.Constant(force=(0.01, -0.02, 0.015), torque=(1e-4, -5e-5, 1e-4)))

"""One control sample of the rotor plant's closed loop, the unit both back ends run: the
XLA loop (:func:`.loop.run_rotors`, a ``lax.scan`` of it) and the generated C (:mod:`.c_run`,
printed from its jaxpr).

Timing, as RotorPy's ``Environment``: the controller is called at t_j = t0 + j/rate with the
(measured) state at t_j (the first call starts the controller's states), and the vehicle is
stepped from t_j to t_{j+1} under that call's rotor speed commands and the wind.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import summary as sm
from ..body import State
from .control import Layout, controller_step
from .dynamics import RotorState, rotor_rk4
from .noise import perturb

__all__ = ["sample_fn", "initial_inner"]


def sample_fn(law_fn, desired_force, layout: Layout, params, consts, traj, plant, J_inv, t0, dt,
              n_sub: int, unroll: int = 1):
    """One control sample of the closed loop: ``sample(inner, j, draw, live) -> (inner',
    record)``, inner = ((state, controller carry, T at the previous call), alive, t_fail).
    The controller at sample j (the first call starts its states) measures the state
    perturbed by ``draw`` (the sample's (4, 3) mocap normals, :func:`.noise.draws`; None:
    the exact state); the record is of (t_j, state); the plant goes from t_j to t_{j+1}
    under the call's rotor commands, kept when ``live`` (a traced bool) and finite. Both
    the XLA loop (:func:`run_rotors`) and the generated C (:mod:`.c_run`) run it."""
    rp = plant.params
    c = consts
    rate = 1.0 / c.h
    T_of = lambda s: c.f_to_TM[0] @ (c.k_eta * s.speeds**2)   # noqa: E731  (the measured rotor thrust, as the adapter)

    def record(t, s, ref, T, out):
        p_d, v_d = traj.tracked(t, ref)
        wrench = c.f_to_TM @ (c.k_eta * s.speeds**2)
        z = jnp.zeros(3)
        rec = dict(t=t, p=s.p, v=s.v, R=s.R, w=s.w, u=out.ext.u, u_dot=out.ext.u_dot, thrust=T, torque=wrench[1:],
                   torque_cmd=out.cmd.torque, thrust_ddot=out.cmd.thrust_ddot, V=out.diag.V, W=out.diag.W,
                   heading_error=out.diag.heading_error, V_heading=out.diag.V_heading, p_d=p_d, v_d=v_d, delta=z,
                   delta_w=z, g_d=out.diag.g_d, rotor_speeds=s.speeds, rotor_cmd=out.speed,
                   clipped=out.clipped.astype(jnp.float64))
        if out.ext.obs is not None:
            rec["obs"] = out.ext.obs
        return rec

    def sample(inner, j, draw, live):
        (s, ctl, T_prev), alive, t_fail = inner
        t = sm.grid_time(t0, j * n_sub, dt, jnp)
        ref = jax.lax.optimization_barrier(traj.reference(t))
        body = State(s.p, s.v, s.R, s.w)
        meas = body if draw is None else perturb(plant.noise, draw, rate, body)
        T = T_of(s)
        first = j == 0
        out = controller_step(law_fn, desired_force, layout, first, params, c, meas, ref,
                              jnp.where(first, 0.0, c.h), T, jnp.where(first, T, T_prev), ctl)
        rec = record(t, s, ref, T, out)
        sn = jax.lax.fori_loop(0, n_sub, lambda i, x: rotor_rk4(rp, x, out.speed, plant.wind, dt, J_inv), s,
                               unroll=unroll)
        ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(sn)]))
        alive_n = alive & (ok | ~live)                # past the end (not live): only the closing record
        t_fail = jnp.where(alive & ~alive_n, t, t_fail)
        keep = alive_n & live
        sn = jax.tree.map(lambda a, b: jnp.where(keep, a, b), sn, s)
        ctl_n = jnp.where(keep, jnp.concatenate(out.carry), ctl)
        return ((sn, ctl_n, jnp.where(keep, T, T_prev)), alive_n, t_fail), rec

    return sample


def initial_inner(layout: Layout, state0: RotorState):
    """The loop's ``inner`` at t0 (:func:`sample_fn`): the controller's states zero (its first call starts them)."""
    return ((state0, jnp.zeros(layout.n_carry), jnp.zeros(())), jnp.asarray(True), jnp.asarray(jnp.nan, jnp.float64))

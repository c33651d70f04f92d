"""The rotor plant's equations: RotorPy's ``Multirotor._s_dot_fn`` and ``compute_body_wrench``
in JAX (docs/rotors.md, "Equations"), and the RK4 step of them under held rotor speed commands.

State (p, v, R, ω, Ω): position and velocity (world), attitude R (body → world), body rate ω,
rotor speeds Ω (rad/s). Inputs held over a step: the rotor speed commands Ω_c (clipped to
[speed_min, speed_max], as RotorPy's ``step`` does) and the wind w (m/s, world).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import so3

__all__ = ["RotorState", "rotor_derivative", "body_wrench", "rotor_rk4"]


class RotorState(NamedTuple):
    """The rotor plant's state: the rigid body's (p, v, R, w) and the rotor speeds (n,)."""

    p: jax.Array
    v: jax.Array
    R: jax.Array
    w: jax.Array
    speeds: jax.Array


def body_wrench(rp, w, speeds, airspeed_b):
    """(F_B, M_B): the body-frame force and moment of the rotors and the frame
    (RotorPy's ``compute_body_wrench`` with ``aero=True``) at body rate ``w``, rotor speeds
    ``speeds`` and body-frame airspeed ``airspeed_b`` = Rᵀ(v − wind)."""
    pos = rp.rotor_pos                                   # (n, 3)
    local = airspeed_b[None, :] + jnp.cross(w[None, :], pos)          # (n, 3): each hub's airspeed
    s2 = speeds**2
    lift = rp.k_eta * s2 + rp.k_h * (local[:, 0]**2 + local[:, 1]**2)
    zero = jnp.zeros_like(lift)                                         # (no scatter: the generated C has none)
    thrust = jnp.stack([zero, zero, lift], axis=1)                      # (n, 3), along body z
    drag_rotor = -speeds[:, None] * (jnp.stack([rp.k_d, rp.k_d, rp.k_z]) * local)     # H force at each hub
    flap = -rp.k_flap * speeds[:, None] * jnp.stack([local[:, 1], -local[:, 0], jnp.zeros_like(s2)], axis=1)
    speed_b = jnp.sqrt(airspeed_b[0]**2 + airspeed_b[1]**2 + airspeed_b[2]**2)
    parasitic = -speed_b * (rp.c_d * airspeed_b)
    F_hub = thrust + drag_rotor
    yaw = rp.rotor_dir * (rp.k_m * s2)
    M = jnp.sum(jnp.cross(pos, F_hub), axis=0) + jnp.sum(flap, axis=0) + jnp.stack([0.0, 0.0, jnp.sum(yaw)])
    return jnp.sum(F_hub, axis=0) + parasitic, M


def rotor_derivative(rp, s: RotorState, cmd_speeds, wind, J_inv=None) -> RotorState:
    """ṡ of the rotor plant (RotorPy's ``Multirotor._s_dot_fn``, ground contact off):
    Ω̇ = (clip(Ω_c) − Ω)/τ_m, ṗ = v, m v̇ = −m g e₃ + R F_B, Ṙ = R ω̂,
    J ω̇ = M_B − ω × Jω."""
    cmd = jnp.clip(cmd_speeds, rp.speed_min, rp.speed_max)
    airspeed_b = s.R.T @ (s.v - wind)
    F, M = body_wrench(rp, s.w, s.speeds, airspeed_b)
    J = rp.inertia
    acc = (jnp.stack([0.0, 0.0, -rp.mass * rp.gravity]) + s.R @ F) / rp.mass
    rhs = M - jnp.cross(s.w, J @ s.w)
    wdot = jnp.linalg.solve(J, rhs) if J_inv is None else J_inv @ rhs
    return RotorState(s.v, acc, s.R @ so3.hat(s.w), wdot, (cmd - s.speeds) / rp.tau_m)


def _axpy(a, ds, s):
    return jax.tree.map(lambda x, d: x + a * d, s, ds)


def rotor_rk4(rp, s: RotorState, cmd_speeds, wind, h, J_inv=None) -> RotorState:
    """One classical RK4 step of h (s) under held commands and wind; R pulled back onto
    SO(3) afterwards (one Newton step of the polar decomposition, as the rigid-body loop)."""
    f = lambda x: rotor_derivative(rp, x, cmd_speeds, wind, J_inv)  # noqa: E731
    k1 = f(s)
    k2 = f(_axpy(0.5 * h, k1, s))
    k3 = f(_axpy(0.5 * h, k2, s))
    k4 = f(_axpy(h, k3, s))
    sn = jax.tree.map(lambda x, a, b, c, d: x + h / 6.0 * (a + 2.0 * b + 2.0 * c + d), s, k1, k2, k3, k4)
    return sn._replace(R=so3.reorthonormalize(sn.R))

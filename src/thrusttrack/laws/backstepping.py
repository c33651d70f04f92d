"""The backstepping tracking law (paper §III–IV, corrected as in the errata).

One pure function, :func:`law`, is the law; everything else calls it:

    law(params, state, ext, ref, disturbance=None) -> (Command, Diagnostics)

(no time argument: the reference ``ref`` is already taken at the time of the call, and
nothing else in the law depends on time).

The levels (g_d, z1, z2, the desired ġ̇ = b, M1, M2; :class:`~.levels.Levels`) come from
one of three private modules, each imported only here:

* ``_closed`` — closed form (every known force constant, no redesign): the derivatives
  of g_d and a_d written out (docs/derivation.md, §3 and §4.3);
* ``_semi`` — the general path (state-dependent f(x) and/or the redesign of §IV), by
  default: the time derivatives of g_d and a_d along the known dynamics
  ẋ = Ax + B(f(x) + g), Ṙ = Rŵ, u̇ and the matrices M1 = (∂ₓg_d)B, M2 = (∂ₓa_d)B written
  out with the chain rule: closed forms for the linear parts, the reference's given
  derivatives, n_ε and the built-in forces, and AD only of f(x) (user forces) and η_i(x)
  alone (docs/derivation.md §6.2);
* ``_ad`` — the general path's AD reference (``LawParams.general_ad=True``): nested
  forward mode over g_d(s, x) and a_d(s, x, R, u) written once (nothing differentiated
  by hand); tests/test_fastpath.py checks ``_semi`` against it.

The torque, ü, the heading and the diagnostics are then the same for every path (this
module).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._validate import require_float64
from ..forces import total_torque
from . import _ad, _closed, _semi
from . import observer as _obs
from . import redesign as terms
from .extension import Ext, ExtRate
from .heading import heading_rate
from .levels import Levels, bt, force

__all__ = ["Ext", "ExtRate", "Command", "Diagnostics", "law", "levels", "desired_force", "lyapunov"]


class Command(NamedTuple):
    """torque τ (3,) N·m body frame; thrust_ddot ü (N/s²); ext_rate = ExtRate(u̇, ü, observer rate)."""

    torque: jax.Array
    thrust_ddot: jax.Array
    ext_rate: ExtRate


class Diagnostics(NamedTuple):
    V: jax.Array            # V2 = ½z0ᵀPz0 + ½‖z1‖² + ½‖z2‖²
    W: jax.Array            # ½z0ᵀQz0 + k1‖z1‖² + k2‖z2‖²  (V̇ = −W + Σ r_i)
    z0: jax.Array           # (6,) x − x_d
    z1: jax.Array           # (3,) g − g_d, N
    z2: jax.Array           # (3,) ġ − a_d, N/s
    residuals: jax.Array    # (4,) r0..r3 for the given true disturbance
    heading_error: jax.Array  # φ, rad
    V_heading: jax.Array    # ½φ² + ½s²
    heading_singular: jax.Array  # bool: h_d ∥ thrust direction
    g_d: jax.Array          # (3,) desired force, N


def _levels(params, ref, state, ext, dhat=None) -> Levels:
    x = jnp.concatenate([state.p, state.v])
    path = _closed if params.closed_form else (_ad if params.general_ad else _semi)
    if dhat is None:
        return path.levels(params, ref, x, state.R, state.w, ext.u, ext.u_dot)
    return path.levels(params, ref, x, state.R, state.w, ext.u, ext.u_dot, dhat)


def levels(params, ref, state, ext) -> Levels:
    """The law's levels at (state, ext, ref) on the path ``params`` selects (with an
    observer, its estimate d̂ joins f): what :func:`law` builds its command from."""
    dhat, _ = _observer_estimate(params, state, ext)
    return _levels(params, ref, state, ext, dhat)


def _observer_estimate(params, state, ext):
    """(d̂, d̂_ω) from Ext.obs, or (None, None) without an observer."""
    obs = getattr(params, "observer", None)
    if obs is None:
        return None, None
    if ext.obs is None:
        raise ValueError("the law has an observer but Ext.obs is None: start from controller.initial_ext(t, state)")
    return _obs.estimate(obs, params.mass, params.inertia, state.v, state.w, ext.obs)


def desired_force(params, ref, state):
    """The law's desired force g_d (3,) N, world, at (state, ref) with d̂ = 0:
    m p̈_d − K z0 − f(x) − η0 n_ε0(BᵀPz0) (eq. 26, corrected). The controller's start
    (``extension.initial_ext``) and the tilt of a start (the sweep) read it here."""
    x = jnp.concatenate([state.p, state.v])
    return _ad.g_desired(params, ref, jnp.zeros((), dtype=x.dtype), x)


def lyapunov(params, lv: Levels):
    """(V2, W) of the levels: V̇2 = −W + Σ r_i along the closed loop."""
    z0, z1, z2 = lv.z0, lv.z1, lv.z2
    V = 0.5 * z0 @ params.P @ z0 + 0.5 * z1 @ z1 + 0.5 * z2 @ z2
    W = 0.5 * z0 @ params.Q @ z0 + params.k1 * (z1 @ z1) + params.k2 * (z2 @ z2)
    return V, W


def law(params, state, ext, ref, disturbance=None):
    """Evaluate the tracking law.

    Parameters
    ----------
    params : LawParams
    state : State(p, v, R, w)
    ext : Ext(u, u_dot, obs), the thrust states (and the observer state when
        ``params.observer`` is set).
    ref : Reference, p_d … p_d⁽⁴⁾ and h_d, ḣ_d, ḧ_d at t.
    disturbance : optional (δ (3,) N world, δ_ω (3,) N·m body), the true unknown
        force and torque, used only for the residuals r0..r3 of V̇ = −W + Σ r_i.
        With an observer the residuals are those of the estimation errors δ − d̂,
        δ_ω − d̂_ω, with M1, M2 standing for N1, N2 (docs/robust.md).

    Returns
    -------
    (Command, Diagnostics)
    """
    require_float64("law")
    erg = getattr(params, "erg", None)
    if erg is not None:   # the feedback governor: the law tracks its applied reference p_a … p_a⁽⁴⁾ (laws/erg.py)
        p_d, ref = ref.p[0], erg.applied(ext.erg, ref.h)
    R, w = state.R, state.w
    u, u_dot = ext.u, ext.u_dot
    e, J, Jinv = params.e, params.inertia, params.inertia_inv
    dhat, dw_hat = _observer_estimate(params, state, ext)
    lv = _levels(params, ref, state, ext, dhat)
    b, z2 = lv.b, lv.z2

    # ω̇ × e u + e ü = c  (eq. 20 corrected, errata 6–8)
    we = jnp.cross(w, e)
    c = R.T @ b - jnp.cross(w, we) * u - 2.0 * we * u_dot
    u_ddot = e @ c
    u_div = jnp.where(u >= 0, 1.0, -1.0) * jnp.maximum(jnp.abs(u), params.u_floor)
    wdot_perp = jnp.cross(e, c) / u_div

    # torque-level redesign ν = −η3 n_ε3(J⁻¹ êRᵀz2)  (errata 16)
    y = Jinv @ jnp.cross(e, R.T @ z2)
    if params.redesign is not None:
        rd = params.redesign
        nu = terms.redesign_torque(rd.eta_at(3, state.p, state.v, R, w), rd.eps[3], y, jnp.where(u >= 0, 1.0, -1.0))
    else:
        nu = jnp.zeros(3, dtype=w.dtype)
    Jnu = Jinv @ nu
    Jnu_perp = Jnu - (e @ Jnu) * e

    # the free component λ of ω̇ along e: heading control, or rate damping
    if params.heading is not None:
        lam_h, phi, V_psi, singular = heading_rate(params, ref.h, R, w, wdot_perp + Jnu_perp)
        lam_h = jnp.where(singular, -params.rate_damping * (e @ w), lam_h)
    else:
        lam_h = -params.rate_damping * (e @ w)
        phi = V_psi = jnp.zeros((), dtype=w.dtype)
        singular = jnp.zeros((), dtype=bool)
    lam = lam_h - e @ Jnu

    wdot = wdot_perp + lam * e
    f_w = total_torque(params.torques, state.p, state.v, R, w)
    if dw_hat is not None:
        f_w = f_w + dw_hat  # the observer's torque estimate joins the known torque
    torque = J @ wdot + jnp.cross(w, J @ w) - f_w + nu

    V, W = lyapunov(params, lv)
    if disturbance is None:
        delta = jnp.zeros(3, dtype=w.dtype)
        delta_w = jnp.zeros(3, dtype=w.dtype)
    else:
        delta, delta_w = disturbance
    if dhat is not None:  # what the law's Lyapunov argument sees: the estimation errors
        delta, delta_w = delta - dhat, delta_w - dw_hat
    n0, n1, n2 = lv.n
    eta = lv.eta
    z1, z0 = lv.z1, lv.z0
    y1, y2 = lv.y1, lv.y2   # M1ᵀz1, M2ᵀz2
    w0 = bt(params, params.P @ lv.z0)
    residuals = jnp.stack([
        w0 @ (delta - eta[0] * n0),
        -y1 @ (delta + eta[1] * n1),
        -y2 @ (delta + eta[2] * n2),
        u * (y @ (nu + delta_w)),
    ])
    obs_rate = None
    if dhat is not None:
        x = jnp.concatenate([state.p, state.v])
        obs_rate = _obs.rates(params.observer, J, w, R @ e * u, force(params, x), dhat, torque,
                              f_w - dw_hat, dw_hat)
    erg_rate = None if erg is None else erg.rate(ext.erg, p_d, V)
    cmd = Command(torque=torque, thrust_ddot=u_ddot, ext_rate=ExtRate(u_dot, u_ddot, obs_rate, erg_rate))
    diag = Diagnostics(V=V, W=W, z0=z0, z1=z1, z2=z2, residuals=residuals,
                       heading_error=phi, V_heading=V_psi, heading_singular=singular, g_d=lv.gd)
    return cmd, diag

"""The backstepping tracking law (paper §III–IV, corrected as in the errata).

One pure function, :func:`law`, is the law; everything else calls it:

    law(params, t, state, ext, ref, disturbance=None) -> (Command, Diagnostics)

Two paths compute the same mathematics:

* **closed form** (every known force constant, no redesign): the derivatives of
  g_d and a_d written out (docs/derivation.md, §3 and §4.3);
* **general** (state-dependent f(x) and/or the redesign of §IV): g_d(s, x) and
  a_d(s, x, R, u) are written once, and their time derivatives along the known
  dynamics ẋ = Ax + B(f(x) + g), Ṙ = Rŵ, u̇ are taken with ``jax.jvp``; the
  matrices M1 = (∂ₓg_d)B and M2 = (∂ₓa_d)B with ``jax.jacfwd``. Nothing is
  differentiated by hand.

The reference enters as its Taylor coefficients (p_d … p_d⁽⁴⁾, h_d, ḣ_d, ḧ_d) at t;
the law evaluates the Taylor polynomial at a local time offset s (= 0), so that
the forward-mode derivative in s gives the reference's derivatives exactly.
"""

from __future__ import annotations

from math import factorial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import so3
from ..forces import total_force, total_torque
from . import observer as _obs
from .heading import heading_rate

__all__ = ["Ext", "Command", "Diagnostics", "law", "lyapunov", "n_eps"]


class Ext(NamedTuple):
    """The controller's own states: thrust u (N), its rate u̇ (N/s), and optionally the
    state of a disturbance observer (any pytree; None when there is no observer)."""

    u: jax.Array
    u_dot: jax.Array
    obs: object = None


class Command(NamedTuple):
    """torque τ (3,) N·m body frame; thrust_ddot ü (N/s²); ext_rate = (u̇, ü)."""

    torque: jax.Array
    thrust_ddot: jax.Array
    ext_rate: Ext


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


def n_eps(v, eps):
    """Smooth normalisation v / √(‖v‖² + ε²) (errata 17)."""
    return v / jnp.sqrt(jnp.sum(v * v) + eps * eps)


def _taylor(coeffs, s, k):
    """k-th derivative at offset s of the Taylor polynomial with coefficients ``coeffs``."""
    out = coeffs[k]
    for j in range(k + 1, coeffs.shape[0]):
        out = out + coeffs[j] * s ** (j - k) / factorial(j - k)
    return out


def redesign_level1(eta, eps, M1, z1):
    """The a_d redesign term −η1 M1 n_ε1(M1ᵀz1) (errata 14) and n1."""
    n1 = n_eps(M1.T @ z1, eps)
    return -eta * (M1 @ n1), n1


def redesign_level2(eta, eps, M2, z2):
    """The b_d redesign term −η2 M2 n_ε2(M2ᵀz2) (errata 15) and n2."""
    n2 = n_eps(M2.T @ z2, eps)
    return -eta * (M2 @ n2), n2


def redesign_torque(eta, eps, y, u_sign=1.0):
    """ν = −η3 n_ε3(y), y = J⁻¹êRᵀz2 (errata 16), times sgn(u).

    The residual it controls is r3 = u yᵀ(ν + δ_ω): for u > 0 this is the published
    (corrected) term; for u < 0 the sign flip keeps r3 ≤ 0.3003 |u| η3 ε3 instead of
    making the term push V2 up (the law is singular at u = 0 anyway).
    """
    return -eta * u_sign * n_eps(y, eps)


def _bt(params, y6):
    """Bᵀ y for y ∈ ℝ⁶ (B = [0; I/m])."""
    return y6[3:] / params.mass


def _x_ref(ref, s):
    return jnp.concatenate([_taylor(ref.p, s, 0), _taylor(ref.p, s, 1)])


# ----------------------------------------------------------------------------
# general path: g_d and a_d written once, differentiated with JAX
# ----------------------------------------------------------------------------

def _force(params, x):
    return total_force(params.forces, x[:3], x[3:], params.mass)


def _known_force(params, x, dhat):
    """f(x), plus the observer's estimate d̂ when there is one (held constant by the law)."""
    f = _force(params, x)
    return f if dhat is None else f + dhat


def _xdot_known(params, x, g, dhat=None):
    return jnp.concatenate([x[3:], (_known_force(params, x, dhat) + g) / params.mass])


def _g_desired(params, ref, s, x, dhat=None):
    """g_d(s, x) = m p̈_d − K z0 − f(x) − d̂ − η0 n_ε0(BᵀPz0)  (eq. 26, corrected; d̂ only with an observer)."""
    z0 = x - _x_ref(ref, s)
    gd = params.mass * _taylor(ref.p, s, 2) - params.K @ z0 - _known_force(params, x, dhat)
    if params.redesign is not None:
        rd = params.redesign
        w0 = _bt(params, params.P @ z0)
        gd = gd - rd.eta_at(0, x[:3], x[3:]) * n_eps(w0, rd.eps[0])
    return gd


def _b_columns(params, x):
    """The three columns of B = [0; I/m], as x-tangents (3, 6)."""
    return jnp.concatenate([jnp.zeros((3, 3), dtype=x.dtype), jnp.eye(3, dtype=x.dtype) / params.mass], axis=1)


def _dhat_columns(params, x):
    """With an observer, the d̂-tangents (4, 3) that go with the time tangent (0: d̂ is
    held) and with the three columns of B (L e_j: d̂ = L(mv − ξ) moves by L per unit of
    m·v), so that the "M" columns come out as N = (∂ₓψ)B + (∂_d̂ψ)L."""
    L = params.observer.gain
    return jnp.concatenate([jnp.zeros((1, 3), dtype=x.dtype), jnp.diag(L).astype(x.dtype)], axis=0)


def _a_desired(params, ref, s, x, R, u, dhat=None):
    """a_d(s, x, R, u) = ġ_d − BᵀPz0 − k1 z1 − η1 M1 n_ε1(M1ᵀz1)  (corrected).

    ġ_d (along the known dynamics) and the three columns of M1 = (∂ₓg_d)B are four
    forward-mode tangents of one linearisation of g_d. With an observer, d̂ is a
    fourth argument and M1 stands for N1 = (∂ₓg_d)B + (∂_d̂g_d)L (docs/robust.md).
    """
    e = params.e
    g = R @ e * u
    xdot = _xdot_known(params, x, g, dhat)
    ds = jnp.array([1.0, 0.0, 0.0, 0.0], dtype=x.dtype)
    dx = jnp.concatenate([xdot[None], _b_columns(params, x)], axis=0)
    if dhat is None:
        gd, gd_lin = jax.linearize(lambda s_, x_: _g_desired(params, ref, s_, x_), s, x)
        tang = jax.vmap(gd_lin)(ds, dx)          # (4, 3): ġ_d, then M1's columns
    else:
        gd, gd_lin = jax.linearize(lambda s_, x_, d_: _g_desired(params, ref, s_, x_, d_), s, x, dhat)
        tang = jax.vmap(gd_lin)(ds, dx, _dhat_columns(params, x))
    gd_dot, M1 = tang[0], tang[1:].T
    z0 = x - _x_ref(ref, s)
    z1 = g - gd
    a = gd_dot - _bt(params, params.P @ z0) - params.k1 * z1
    if params.redesign is not None:
        rd = params.redesign
        a = a + redesign_level1(rd.eta_at(1, x[:3], x[3:]), rd.eps[1], M1, z1)[0]
    return a, (gd, z0, z1, M1)


def _levels_general(params, ref, x, R, w, u, u_dot, dhat=None):
    s = jnp.zeros((), dtype=x.dtype)
    e = params.e
    g = R @ e * u
    gdot = R @ (jnp.cross(w, e) * u + e * u_dot)
    xdot = _xdot_known(params, x, g, dhat)
    z3 = jnp.zeros((3, 3, 3), dtype=x.dtype)
    ds = jnp.array([1.0, 0.0, 0.0, 0.0], dtype=x.dtype)
    dx = jnp.concatenate([xdot[None], _b_columns(params, x)], axis=0)
    dR = jnp.concatenate([(R @ so3.hat(w))[None], z3], axis=0)
    du = jnp.stack([u_dot, 0.0 * u_dot, 0.0 * u_dot, 0.0 * u_dot])
    # ȧ_d along the known dynamics and M2 = (∂ₓa_d)B: four tangents of one linearisation
    if dhat is None:
        a, a_lin, (gd, z0, z1, M1) = jax.linearize(
            lambda s_, x_, R_, u_: _a_desired(params, ref, s_, x_, R_, u_), s, x, R, u, has_aux=True)
        tang = jax.vmap(a_lin)(ds, dx, dR, du)
    else:  # with an observer: M1, M2 stand for N1, N2 (d̂ held; its B-column tangents L e_j)
        a, a_lin, (gd, z0, z1, M1) = jax.linearize(
            lambda s_, x_, R_, u_, d_: _a_desired(params, ref, s_, x_, R_, u_, d_), s, x, R, u, dhat, has_aux=True)
        tang = jax.vmap(a_lin)(ds, dx, dR, du, _dhat_columns(params, x))
    a_dot, M2 = tang[0], tang[1:].T
    z2 = gdot - a
    b = a_dot - z1 - params.k2 * z2
    n0 = n1 = n2 = jnp.zeros(3, dtype=x.dtype)
    eta = jnp.zeros(3, dtype=x.dtype)
    if params.redesign is not None:
        rd = params.redesign
        p, v = x[:3], x[3:]
        eta = jnp.stack([rd.eta_at(0, p, v), rd.eta_at(1, p, v), rd.eta_at(2, p, v)])
        n0 = n_eps(_bt(params, params.P @ z0), rd.eps[0])
        _, n1 = redesign_level1(eta[1], rd.eps[1], M1, z1)
        term2, n2 = redesign_level2(eta[2], rd.eps[2], M2, z2)
        b = b + term2
    return dict(gd=gd, z0=z0, z1=z1, z2=z2, b=b, M1=M1, M2=M2, n=(n0, n1, n2), eta=eta)


# ----------------------------------------------------------------------------
# closed form (constant f, no redesign): docs/derivation.md §3
# ----------------------------------------------------------------------------

def _levels_closed(params, ref, x, R, w, u, u_dot, dhat=None):
    m, K, P, k1, k2, e = params.mass, params.K, params.P, params.k1, params.k2, params.e
    f = _known_force(params, x, dhat)  # constant (d̂ is held by the law)
    pr = ref.p
    z0 = x - jnp.concatenate([pr[0], pr[1]])
    g = R @ e * u
    gdot = R @ (jnp.cross(w, e) * u + e * u_dot)
    gd = m * pr[2] - K @ z0 - f
    z1 = g - gd
    z0d = jnp.concatenate([x[3:] - pr[1], (f + g) / m - pr[2]])
    gd_dot = m * pr[3] - K @ z0d
    w0 = _bt(params, P @ z0)
    a = gd_dot - w0 - k1 * z1
    z2 = gdot - a
    z0dd = jnp.concatenate([(f + g) / m - pr[2], gdot / m - pr[3]])
    z1d = gdot - gd_dot
    a_dot = m * pr[4] - K @ z0dd - _bt(params, P @ z0d) - k1 * z1d
    b = a_dot - z1 - k2 * z2
    M1 = -K[:, 3:] / m
    M2 = (-K[:, :3] - P[3:, 3:] / m - k1 * K[:, 3:]) / m
    if dhat is not None:  # N1 = M1 + (∂_d̂g_d)L, N2 = M2 + (∂_d̂a_d)L with ∂_d̂g_d = −I, ∂_d̂a_d = −K_v/m − k1 I
        L = jnp.diag(params.observer.gain)
        M1 = M1 - L
        M2 = M2 - (K[:, 3:] / m + k1 * jnp.eye(3, dtype=x.dtype)) @ L
    zero = jnp.zeros(3, dtype=x.dtype)
    return dict(gd=gd, z0=z0, z1=z1, z2=z2, b=b, M1=M1, M2=M2, n=(zero, zero, zero), eta=zero)


# ----------------------------------------------------------------------------
# the law
# ----------------------------------------------------------------------------

def _levels(params, ref, state, ext, dhat=None):
    x = jnp.concatenate([state.p, state.v])
    fn = _levels_closed if params.closed_form else _levels_general
    if dhat is None:
        return fn(params, ref, x, state.R, state.w, ext.u, ext.u_dot)
    return fn(params, ref, x, state.R, state.w, ext.u, ext.u_dot, dhat)


def _observer_estimate(params, state, ext):
    """(d̂, d̂_ω) from Ext.obs, or (None, None) without an observer."""
    obs = getattr(params, "observer", None)
    if obs is None:
        return None, None
    if ext.obs is None:
        raise ValueError("the law has an observer but Ext.obs is None: start from controller.initial_ext(t, state)")
    return _obs.estimate(obs, params.mass, params.inertia, state.v, state.w, ext.obs)


def lyapunov(params, lv):
    z0, z1, z2 = lv["z0"], lv["z1"], lv["z2"]
    V = 0.5 * z0 @ params.P @ z0 + 0.5 * z1 @ z1 + 0.5 * z2 @ z2
    W = 0.5 * z0 @ params.Q @ z0 + params.k1 * (z1 @ z1) + params.k2 * (z2 @ z2)
    return V, W


def law(params, t, state, ext, ref, disturbance=None):
    """Evaluate the tracking law.

    Parameters
    ----------
    params : LawParams
    t : float, s (the reference ``ref`` is already taken at t).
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
    R, w = state.R, state.w
    u, u_dot = ext.u, ext.u_dot
    e, J, Jinv = params.e, params.inertia, params.inertia_inv
    dhat, dw_hat = _observer_estimate(params, state, ext)
    lv = _levels(params, ref, state, ext, dhat)
    b, z2 = lv["b"], lv["z2"]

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
        nu = redesign_torque(rd.eta_at(3, state.p, state.v, R, w), rd.eps[3], y, jnp.where(u >= 0, 1.0, -1.0))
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
    n0, n1, n2 = lv["n"]
    eta = lv["eta"]
    M1, M2, z1, z0 = lv["M1"], lv["M2"], lv["z1"], lv["z0"]
    w0 = _bt(params, params.P @ lv["z0"])
    residuals = jnp.stack([
        w0 @ (delta - eta[0] * n0),
        -(M1.T @ z1) @ (delta + eta[1] * n1),
        -(M2.T @ z2) @ (delta + eta[2] * n2),
        u * (y @ (nu + delta_w)),
    ])
    obs_rate = None
    if dhat is not None:
        x = jnp.concatenate([state.p, state.v])
        obs_rate = _obs.rates(params.observer, J, w, R @ e * u, _force(params, x), dhat, torque,
                              f_w - dw_hat, dw_hat)
    cmd = Command(torque=torque, thrust_ddot=u_ddot, ext_rate=Ext(u_dot, u_ddot, obs_rate))
    diag = Diagnostics(V=V, W=W, z0=z0, z1=z1, z2=z2, residuals=residuals,
                       heading_error=phi, V_heading=V_psi, heading_singular=singular, g_d=lv["gd"])
    return cmd, diag

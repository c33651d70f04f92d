"""Heading control about the thrust axis: the free component λ of ω̇ along e.

Heading error φ(t, R): the signed angle, about the thrust direction n = Re, from
the desired heading projected on the plane ⟂ n, h⊥ = h_d − (n·h_d) n, to the body's
heading axis R b (b ⟂ e). Rotating about e changes φ at exactly the rate e·ω, so

    φ̇ = e·ω + β(t, R, ω⊥),   φ̈ = λ + γ(t, R, ω, ω̇⊥),

with γ the second derivative of φ when λ = 0 (taken with ``jax.jvp``). With
s = φ̇ + k_φ φ and λ = −γ − k_φ φ̇ − φ − k_s s,

    V_ψ = ½φ² + ½s²,   V̇_ψ = −k_φ φ² − k_s s².

Singular where h⊥ = 0 (h_d parallel to the thrust direction): φ is undefined. Where
‖h⊥‖ < singular_tol·‖h_d‖ the evaluation substitutes the body axis for h⊥ (so every
output and derivative is finite, φ = 0) and the law falls back to rate damping.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import so3

__all__ = ["heading_error", "heading_rate"]


def _phi(e, b, tol, hcoef, s, R):
    h = hcoef[0] + hcoef[1] * s + 0.5 * hcoef[2] * s * s
    n = R @ e
    bw = R @ b
    hp = h - (n @ h) * n
    ok = jnp.sum(hp * hp) > (tol * tol) * jnp.sum(h * h)
    hp = jnp.where(ok, hp, bw)
    return jnp.arctan2(n @ jnp.cross(hp, bw), hp @ bw), ok


def heading_error(e, b, tol, hcoef, R):
    """φ (rad) and whether it is defined."""
    return _phi(e, b, tol, hcoef, jnp.zeros(()), R)


def heading_rate(params, hcoef, R, w, wdot_perp):
    """Return (λ, φ, V_ψ, singular) for the heading law of ``params.heading``."""
    hd = params.heading
    e, b = params.e, params.b
    s0 = jnp.zeros((), dtype=R.dtype)

    def phi_fn(s, R_):
        return _phi(e, b, hd.singular_tol, hcoef, s, R_)[0]

    def phidot_fn(s, R_, w_):
        return jax.jvp(phi_fn, (s, R_), (jnp.ones_like(s), R_ @ so3.hat(w_)))[1]

    phi, ok = _phi(e, b, hd.singular_tol, hcoef, s0, R)
    phidot, gamma = jax.jvp(phidot_fn, (s0, R, w), (jnp.ones_like(s0), R @ so3.hat(w), wdot_perp))
    sv = phidot + hd.kphi * phi
    lam = -gamma - hd.kphi * phidot - phi - hd.ks * sv
    V_psi = 0.5 * phi * phi + 0.5 * sv * sv
    singular = jnp.logical_not(ok)
    return lam, jnp.where(ok, phi, 0.0), jnp.where(ok, V_psi, 0.0), singular

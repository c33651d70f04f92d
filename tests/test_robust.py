"""The robust law (§IV corrected): V̇2 = −W + Σ r_i along the true closed loop, with
quadratic drag in the model and the plant and a bounded unknown disturbance; and the
residual bounds r_i ≤ 0.3003 η_i ε_i (r3 ≤ 0.3003 u η3 ε3) when η_i ≥ ρ (errata 14–17)."""

import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack.plant import Plant

from _physics import dV_dt, nanosat, quadrotor, random_states

RHO, RHO_W = 0.4, 2e-3          # the disturbance bounds, N and N·m
EPS = (0.05, 0.05, 0.5, 0.5)    # in the units of BᵀPz0, M1ᵀz1, M2ᵀz2 and J⁻¹êRᵀz2 (docs/derivation.md §7)
C_BOUND = 0.3003                # max_s (s − s²/√(s²+1)) = 0.300283 (docs/derivation.md)


def _ball(rng, radius):
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * radius * rng.uniform() ** (1 / 3)


def _robust_quad(eta=None, heading=None, traj=None):
    traj = traj or tt.trajectories.FigureEight(a=1.0, b=0.5, period=8.0, center=(0, 0, 1))
    eta = eta or (RHO, RHO, RHO, RHO_W)
    return tt.Backstepping(quadrotor(), traj, forces=[tt.Gravity(9.81), tt.QuadraticDrag(0.15)],
                           kp=4.0, kd=2.8, k1=3.0, k2=3.0,
                           redesign=tt.Redesign(eta=eta, eps=EPS), heading=heading)


def _check(ctrl, rng, n, u_scale, rho=RHO, rho_w=RHO_W, eta_scale=1.0):
    worst = 0.0
    for t, s, ext in random_states(rng, n, u_scale, positive_u=True):
        d = tt.disturbances.Constant(_ball(rng, rho), _ball(rng, rho_w))
        plant = Plant(body=ctrl.body, forces=ctrl.forces, disturbance=d)
        dV, cmd, diag = dV_dt(ctrl, plant, t, s, ext)
        r = np.asarray(diag.residuals)
        rhs = -float(diag.W) + float(r.sum())
        scale = float(diag.W) + float(np.abs(r).sum())
        worst = max(worst, abs(float(dV) - rhs) / scale)
        eta = np.asarray(ctrl.params.redesign.eta) * eta_scale
        bounds = C_BOUND * eta * np.asarray(EPS)
        bounds[3] *= ext[0]
        assert np.all(r <= bounds + 1e-12 * scale), (r, bounds)
    return worst


def test_robust_identity_quadrotor():
    worst = _check(_robust_quad(), np.random.default_rng(21), 110, 0.5 * 9.81)
    assert worst < 1e-9, worst


def test_robust_identity_with_heading_and_state_dependent_eta():
    """η0..η2 as functions of x, η3 of s, and the heading law on: the identity still holds."""
    eta = (lambda p, v: RHO * (1.0 + 0.1 * jnp.sum(v * v)), RHO,
           lambda p, v: RHO + 0.05 * jnp.sum(p * p), lambda p, v, R, w: RHO_W * (1.0 + 0.01 * jnp.sum(w * w)))
    ctrl = _robust_quad(eta=eta, heading=tt.Heading(kphi=4.0, ks=4.0))
    rng = np.random.default_rng(22)
    worst = 0.0
    for t, s, ext in random_states(rng, 100, 0.5 * 9.81, positive_u=True):
        d = tt.disturbances.Constant(_ball(rng, RHO), _ball(rng, RHO_W))
        plant = Plant(body=ctrl.body, forces=ctrl.forces, disturbance=d)
        dV, cmd, diag = dV_dt(ctrl, plant, t, s, ext)
        r = np.asarray(diag.residuals)
        rhs = -float(diag.W) + float(r.sum())
        worst = max(worst, abs(float(dV) - rhs) / (float(diag.W) + float(np.abs(r).sum())))
        # each η_i(x) ≥ ρ, so the bounds hold with the state's η
        p, v, w = s.p, s.v, s.w
        etas = np.array([float(eta[0](p, v)), RHO, float(eta[2](p, v)), float(eta[3](p, v, s.R, w))])
        bounds = C_BOUND * etas * np.asarray(EPS)
        bounds[3] *= ext[0]
        assert np.all(r <= bounds * (1 + 1e-9) + 1e-15)
    assert worst < 1e-9, worst


def test_robust_identity_nanosat_linear_drag():
    traj = tt.trajectories.Helix(radius=5.0, period=60.0, climb=0.05)
    ctrl = tt.Backstepping(nanosat(), traj, forces=[tt.LinearDrag([0.02, 0.03, 0.01])], kp=0.8, kd=1.6, k1=1.0, k2=1.0,
                           redesign=tt.Redesign(eta=(0.05, 0.05, 0.05, 1e-4), eps=EPS))
    worst = _check(ctrl, np.random.default_rng(23), 100, 0.5, rho=0.05, rho_w=1e-4)
    assert worst < 1e-9, worst


def test_nominal_with_disturbance_residuals():
    """Without the redesign the residuals are the raw disturbance terms, and the identity holds too."""
    traj = tt.trajectories.Circle(radius=1.0, period=5.0, center=(0, 0, 1))
    ctrl = tt.Backstepping(quadrotor(), traj, forces=[tt.Gravity(9.81), tt.QuadraticDrag(0.15)],
                           kp=4.0, kd=2.8, k1=3.0, k2=3.0)
    rng = np.random.default_rng(24)
    for t, s, ext in random_states(rng, 30, 0.5 * 9.81):
        d = tt.disturbances.Constant(_ball(rng, RHO), _ball(rng, RHO_W))
        plant = Plant(body=ctrl.body, forces=ctrl.forces, disturbance=d)
        dV, cmd, diag = dV_dt(ctrl, plant, t, s, ext)
        r = np.asarray(diag.residuals)
        assert abs(float(dV) - (-float(diag.W) + r.sum())) < 1e-9 * (float(diag.W) + np.abs(r).sum())

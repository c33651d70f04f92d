"""The certificate under declared uncertainty (laws/uncertainty.py, docs/bounded.md §3.5): the
exact error dynamics of a perturbed plant against the law itself (automatic differentiation),
the bounds of its terms, a flight at the certified bound that keeps V2 ≤ Γ* and the commands
in the box, and twice the bound reported as not covered."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from _physics import perturbed_plant
from thrusttrack.errors import ParameterError
from thrusttrack.laws.backstepping import law
from thrusttrack.laws.certificate import certify, error_maps, largest_uncertainty
from thrusttrack.laws.extension import Ext
from thrusttrack.laws.governor import Governor
from thrusttrack.laws.hold import hold_maps
from thrusttrack.laws.uncertainty import Uncertainty, accel_constants, offset_level
from thrusttrack.plant import plant_derivative

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
SIGMA, U0 = 0.21, 0.1585          # a certified (σ, u0) for nanosat-bounded (tests/test_certificate.py)
HORIZON, POINTS = 90.0, 1024
DIRECTION = Uncertainty(force=1e-3, torque=1e-3, mass=(0.9, 1.1), inertia=(0.8, 1.2))   # the target


@pytest.fixture(scope="module")
def case():
    setup = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=SIGMA, u0=U0)
    s = largest_uncertainty(setup.controller, LIMITS, ref, DIRECTION, horizon=HORIZON, points=POINTS, s_max=1.0,
                           iterations=8)
    assert 0 < s < 1
    unc = DIRECTION.scaled(s)
    cert = certify(setup.controller, LIMITS, ref, horizon=HORIZON, points=POINTS, uncertainty=unc)
    assert cert.level > 0 and cert.margin < cert.allowed, cert.reason
    return setup, ref, unc, cert


@pytest.mark.parametrize("kwargs, field", [
    (dict(force=-1.0), "Uncertainty.force"),
    (dict(torque=float("nan")), "Uncertainty.torque"),
    (dict(mass=(1.1, 0.9)), "Uncertainty.mass"),
    (dict(mass=(0.0, 1.1)), "Uncertainty.mass"),
    (dict(inertia=0.8), "Uncertainty.inertia"),
    (dict(inertia=(0.8, 1.2, 1.3)), "Uncertainty.inertia"),
])
def test_uncertainty_names_a_bad_field(kwargs, field):
    with pytest.raises(ParameterError) as ei:
        Uncertainty(**kwargs)
    assert ei.value.field == field


def test_certify_refuses_a_bad_uncertainty(case):
    setup, ref, unc, _ = case
    with pytest.raises(ParameterError) as ei:
        certify(setup.controller, LIMITS, ref, points=POINTS, uncertainty=(0.9, 1.1))
    assert ei.value.field == "uncertainty"
    with pytest.raises(ParameterError, match="continuous time") as ei:
        certify(setup.controller, LIMITS, ref, points=POINTS, uncertainty=unc, sample_period=1e-3)
    assert ei.value.field == "uncertainty"


def test_perturbed_error_dynamics_are_exact():
    """ζ̇ along a perturbed plant (mass, inertia, force, torque) under the law's own commands,
    by automatic differentiation of the law's ζ, equals Aζ + E_v Δa + E2 R(Δω̇ × e) u
    (module doc of laws/uncertainty.py), and Δa, Δω̇ are within the bounds the certificate uses."""
    setup = tt.scenarios.load("quadrotor").build()             # gravity as the known force: m g scales
    ctrl = setup.controller
    p = ctrl.params
    maps = error_maps(p)
    hm = hold_maps(p, maps)
    unc = Uncertainty(force=0.03, torque=2e-4, mass=(0.9, 1.1), inertia=(0.8, 1.2))
    true = perturbed_plant(setup.plant)
    s0 = setup.state0
    state = s0._replace(p=s0.p + jnp.array([0.3, -0.2, 0.1]), v=jnp.array([0.2, 0.1, -0.3]), w=jnp.array([0.4, -0.3, 0.2]))
    ext = Ext(jnp.asarray(5.2), jnp.asarray(0.7))
    t = 0.8
    traj = ctrl.trajectory

    def zeta(st, ex, tt_):
        _, d = law(p, st, ex, traj.reference(tt_))
        return jnp.concatenate([d.z0, d.z1, d.z2])

    cmd, _ = law(p, state, ext, traj.reference(t))
    sdot = plant_derivative(true, t, state, ext.u, cmd.torque)
    _, zdot = jax.jit(lambda x, dx: jax.jvp(zeta, x, dx))((state, ext, jnp.asarray(t)),
                                                         (sdot, Ext(ext.u_dot, cmd.thrust_ddot), jnp.asarray(1.0)))
    R, w, e = np.asarray(state.R), np.asarray(state.w), np.asarray(p.e)
    m = float(p.mass)
    Jm = np.asarray(p.inertia)
    f = np.asarray(tt.forces.total_force(p.forces, state.p, state.v, m))
    da = np.asarray(sdot.v) - (R @ e * float(ext.u) + f) / m
    wdot_cmd = np.linalg.solve(Jm, np.asarray(cmd.torque) - np.cross(w, Jm @ w))
    dw = np.asarray(sdot.w) - wdot_cmd
    z = np.asarray(zeta(state, ext, jnp.asarray(t)))
    E2 = np.vstack([np.zeros((9, 3)), np.eye(3)])
    want = hm.A @ z + hm.Ev @ da + E2 @ (R @ np.cross(dw, e) * float(ext.u))
    np.testing.assert_allclose(np.asarray(zdot), want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert np.abs(hm.Ev @ da).max() > 1e-3 and np.abs(dw).max() > 1e-2     # the perturbation terms are not negligible

    c_m, c_F, c_d = accel_constants(p, unc)
    assert np.linalg.norm(da) <= c_m * float(ext.u) + c_F + c_d
    lam = np.linalg.eigvalsh(Jm)
    kappa = np.sqrt(lam[-1] / lam[0]) * 0.25
    gam = 0.4 * lam[-1] / (2 * 0.8 * lam[0])
    assert np.linalg.norm(dw) <= kappa * np.linalg.norm(wdot_cmd) + gam * w @ w + unc.torque / (0.8 * lam[0])


def test_flight_at_the_certified_bound_keeps_the_set(case):
    """Started with V2(0) just inside Γ* on a plant at the corner of the certified set (lighter,
    inertia off by the certified factors, the force and torque at their bounds), the law keeps
    V2 ≤ Γ*, |e·ω| ≤ Ω and the unclipped commands in the box; the issue's 1 mN / 1 mN·m plant from
    the same start leaves Γ* (the check can fail)."""
    setup, ref, unc, cert = case
    ctrl = setup.controller.with_params(trajectory=ref)
    base = Ext(jnp.asarray(U0), jnp.asarray(0.0))
    _, d = law(ctrl.params, setup.state0, Ext(base.u + 1e-3, base.u_dot), ref.reference(0.0))
    ext0 = Ext(base.u + 1e-3 * np.sqrt(0.98 * cert.level / float(d.V)), base.u_dot)
    cov = cert.covers(ref, setup.state0, ext0, horizon=HORIZON, points=POINTS, uncertainty=unc)
    assert cov and cov.V2 > 0.97 * cert.level
    body = setup.plant.body
    J = np.diag(np.asarray(body.inertia)) * np.array([unc.inertia[0], unc.inertia[1], unc.inertia[0]])

    def fly(force, torque, mass, inertia):
        plant = tt.Plant(tt.RigidBody(mass * float(body.mass), inertia, body.thrust_axis),
                         disturbance=tt.disturbances.Constant(force=force, torque=torque))
        return tt.simulate(ctrl, setup.state0, ext0=ext0, plant=plant, t_final=20.0, dt=0.01, record_every=1)

    res = fly((0.0, unc.force, 0.0), (0.0, unc.torque, 0.0), unc.mass[0], J)
    V = np.asarray(res.V)
    assert V.max() <= cert.level
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    assert 0.01 <= np.asarray(res.u).min() and np.asarray(res.u).max() <= 1.0
    spin = np.abs(np.asarray(res.w) @ np.asarray(ctrl.params.e))
    assert spin.max() <= cert.spin
    off = fly((0.0, 1e-3, 0.0), (0.0, 1e-3, 0.0), 0.9, np.diag(np.asarray(body.inertia)) * 0.8)
    assert np.asarray(off.V).max() > 10 * cert.level


def test_twice_the_certified_bound_is_not_covered(case):
    setup, ref, unc, cert = case
    twice = unc.scaled(2.0)
    c2 = certify(setup.controller, LIMITS, ref, horizon=HORIZON, points=POINTS, uncertainty=twice)
    assert c2.level == 0 and c2.reason.startswith(f"uncertainty {twice}: ")
    assert c2.claim.startswith(f"nothing certified (every plant with {twice}")
    ext = Ext(jnp.asarray(U0), jnp.asarray(0.0))
    cov = cert.covers(ref, setup.state0, ext, horizon=HORIZON, points=POINTS, uncertainty=twice)
    assert not cov and any(r.startswith("uncertainty: force") for r in cov.reasons)
    assert cert.covers(ref, setup.state0, ext, horizon=HORIZON, points=POINTS, uncertainty=unc)
    nominal = certify(setup.controller, LIMITS, ref, horizon=HORIZON, points=POINTS)
    assert not nominal.covers(ref, setup.state0, ext, horizon=HORIZON, points=POINTS, uncertainty=unc)


def test_claim_states_the_plant_set(case):
    _, _, unc, cert = case
    assert cert.claim.startswith(f"every plant with {unc}, continuous time") and "\n" not in cert.claim
    assert f"V2(t) ≤ {cert.level:.6g}" in cert.claim and "e^(" not in cert.claim


def test_offset_level_is_the_equilibrium_of_a_constant_force():
    """offset_level: V2 of the error equilibrium under a constant force, against a flight of the
    law on the hover (quadrotor gains, gravity known) whose V2 settles there."""
    from thrusttrack.trajectories.analytic import Hover

    setup = tt.scenarios.load("quadrotor").build()
    ctrl = setup.controller.with_params(trajectory=Hover((0.0, 0.0, 1.0)))
    p = ctrl.params
    maps = error_maps(p)
    F = 0.02 * float(p.mass) * 9.81
    body = setup.plant.body
    s0 = setup.state0._replace(p=jnp.array([0.0, 0.0, 1.0]), R=jnp.eye(3), v=jnp.zeros(3), w=jnp.zeros(3))
    plant = tt.Plant(body, forces=setup.plant.forces, disturbance=tt.disturbances.Constant(force=(F, 0.0, 0.0)))
    res = tt.simulate(ctrl, s0, ext0=(float(p.mass) * 9.81, 0.0), plant=plant, t_final=25.0, dt=0.005)
    want = offset_level(hold_maps(p, maps), maps.H, F / float(p.mass))
    np.testing.assert_allclose(float(np.asarray(res.V)[-1]), want, rtol=1e-4)

"""The certificate of the law with its observer in the loop (laws/integral.py, docs/bounded.md §12):
the exact error dynamics of the observed loop on a perturbed plant (automatic differentiation of
the law's own ζ and d̂), flights at the certified bound (a force bias, a torque bias, a mass error)
that keep the commands in the box and √(2V2) under the certified curve at every step and converge
where the law without the observer keeps an offset, and twice the bound not certified."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from _physics import perturbed_plant
from thrusttrack.errors import ParameterError
from thrusttrack.laws.backstepping import law
from thrusttrack.laws.certificate import certify
from thrusttrack.laws.extension import Ext
from thrusttrack.laws.governor import Governor
from thrusttrack.laws.integral import bound_curve, certify_observed, observed_maps
from thrusttrack.laws.observer import estimate
from thrusttrack.laws.uncertainty import Uncertainty
from thrusttrack.plant import plant_derivative

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
SIGMA, POINTS = 0.1, 1024
OBSERVER = tt.Observer(gain=1.0, torque_gain=1.0)
# each kind alone, just inside the largest the certificate gives for this plan (docs/bounded.md §12)
AT_BOUND = {"force": Uncertainty(force=2.3e-3), "torque": Uncertainty(torque=2.8e-4),
            "mass": Uncertainty(mass=(0.9968, 1.0032))}


@pytest.fixture(scope="module")
def case():
    setup = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=SIGMA)
    ctrl = setup.controller.with_params(observer=OBSERVER, trajectory=ref)
    u0 = Governor(LIMITS).initial_thrust(setup.controller.params, ref.desired, 0.0, setup.state0)
    return setup, ref, ctrl, u0


def test_observed_error_dynamics_are_exact():
    """ζ̇ = Aζ + E_f δ̃ + E2 R((J⁻¹δ̃_ω) × e) u and ḋ̂ = L(δ_e − d̂), ḋ̂_ω = L_ω(δ_ωe − d̂_ω) (module doc of
    laws/integral.py) along a perturbed plant (mass ×0.93, inertia per axis, a force and a torque)
    under the law's own commands, with a nonzero estimate; by automatic differentiation of the law."""
    setup = tt.scenarios.load("quadrotor").build()
    obs = tt.Observer(gain=3.0, torque_gain=2.0)
    ctrl = setup.controller.with_params(observer=obs)
    p = ctrl.params
    om = observed_maps(p, 3.0)
    true = perturbed_plant(setup.plant)
    s0 = setup.state0
    state = s0._replace(p=s0.p + jnp.array([0.3, -0.2, 0.1]), v=jnp.array([0.2, 0.1, -0.3]), w=jnp.array([0.4, -0.3, 0.2]))
    e0 = ctrl.initial_ext(0.0, state)
    obs0 = e0.obs._replace(xi=e0.obs.xi - jnp.array([0.01, 0.02, -0.03]), zeta=e0.obs.zeta - jnp.array([1e-4, 0, 2e-4]))
    ext = Ext(jnp.asarray(5.2), jnp.asarray(0.7), obs0)
    t = 0.8
    traj = ctrl.trajectory

    def zeta(st, ex, tt_):
        _, d = law(p, st, ex, traj.reference(tt_))
        return jnp.concatenate([d.z0, d.z1, d.z2])

    def dhat(st, ex):
        return jnp.concatenate(estimate(obs, p.mass, p.inertia, st.v, st.w, ex.obs))

    cmd, _ = law(p, state, ext, traj.reference(t))
    sdot = plant_derivative(true, t, state, ext.u, cmd.torque)
    xdot = Ext(ext.u_dot, cmd.thrust_ddot, cmd.ext_rate.obs)
    _, zdot = jax.jvp(zeta, (state, ext, jnp.asarray(t)), (sdot, xdot, jnp.asarray(1.0)))
    dh, dhdot = jax.jvp(dhat, (state, ext), (sdot, xdot))
    R, w, e = np.asarray(state.R), np.asarray(state.w), np.asarray(p.e)
    m, Jm = float(p.mass), np.asarray(p.inertia)
    g = R @ e * float(ext.u)
    f = np.asarray(tt.forces.total_force(p.forces, state.p, state.v, m))
    d_e = m * np.asarray(sdot.v) - g - f                                         # δ_e
    d_we = Jm @ np.asarray(sdot.w) + np.cross(w, Jm @ w) - np.asarray(cmd.torque)   # δ_ωe
    dt_f, dt_w = d_e - np.asarray(dh[:3]), d_we - np.asarray(dh[3:])
    np.testing.assert_allclose(np.asarray(dhdot), np.concatenate([3.0 * dt_f, 2.0 * dt_w]), rtol=1e-9, atol=1e-12)
    z = np.asarray(zeta(state, ext, jnp.asarray(t)))
    E2 = np.vstack([np.zeros((9, 3)), np.eye(3)])
    want = om.A @ z + om.Ef @ dt_f + E2 @ (R @ np.cross(np.linalg.solve(Jm, dt_w), e) * float(ext.u))
    np.testing.assert_allclose(np.asarray(zdot), want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert np.abs(om.Ef @ dt_f).max() > 1e-3 and np.abs(dt_w).max() > 1e-5     # the terms are not negligible


def test_bound_curve_solves_the_comparison_equation():
    """Y of bound_curve against an independent integration of Ẏ = −(α/2)Y + aε + bε_ω (DOP853),
    and its peak against a dense evaluation (the peak bounds the curve from above, tightly)."""
    from scipy.integrate import solve_ivp
    args = dict(y0=0.01, alpha=0.3, a=2.0, L=1.5, eps0=0.02, rate_f=0.004, b=7.0, Lw=0.8, c=3e-4, eps_w_const=1e-4)
    cur = bound_curve(**args)

    def rhs(t, y):
        eps = np.exp(-1.5 * t) * 0.02 + (1 - np.exp(-1.5 * t)) * 0.004 / 1.5
        return [-0.15 * y[0] + 2.0 * eps + 7.0 * (1e-4 + 3e-4 * np.exp(-0.8 * t))]
    ts = np.linspace(0, 80, 801)
    sol = solve_ivp(rhs, (0, 80), [0.01], t_eval=ts, method="DOP853", rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cur(ts), sol.y[0], rtol=1e-9)
    dense = cur(np.linspace(0, 400, 400001)).max()
    assert dense <= cur.peak() <= dense * (1 + 1e-3)
    assert cur.limit == pytest.approx((2.0 * 0.004 / 1.5 + 7.0 * 1e-4) / 0.15)


def test_refuses_out_of_scope(case):
    setup, ref, ctrl, _ = case
    with pytest.raises(ParameterError) as ei:
        certify_observed(setup.controller.with_params(trajectory=ref), LIMITS, ref, points=POINTS)
    assert ei.value.field == "controller.observer"
    with pytest.raises(ParameterError) as ei:
        certify_observed(ctrl.with_params(observer=tt.Observer(gain=(1.0, 2.0, 1.0))), LIMITS, ref, points=POINTS)
    assert ei.value.field == "controller.observer.gain"
    with pytest.raises(ParameterError) as ei:
        certify_observed(ctrl, LIMITS, ref, (0.9, 1.1), points=POINTS)
    assert ei.value.field == "uncertainty"
    with pytest.raises(ParameterError) as ei:
        certify_observed(ctrl, LIMITS, ref, rate=-1.0, points=POINTS)
    assert ei.value.field == "rate"
    with pytest.raises(ParameterError) as ei:         # the certificate without the observer still refuses it
        certify(ctrl, LIMITS, ref, points=POINTS)
    assert ei.value.field == "controller.observer"


def _fly(setup, ctrl, u0, kind, unc):
    body = setup.plant.body
    force = (0.0, unc.force, 0.0) if kind == "force" else (0.0, 0.0, 0.0)
    torque = (0.0, unc.torque, 0.0) if kind == "torque" else (0.0, 0.0, 0.0)
    mass = unc.mass[0] * float(body.mass)
    plant = tt.Plant(tt.RigidBody(mass, np.diag(np.asarray(body.inertia)), body.thrust_axis),
                     disturbance=tt.disturbances.Constant(force=force, torque=torque))
    return tt.simulate(ctrl, setup.state0, ext0=(u0, 0.0), plant=plant, t_final=200.0, dt=0.02)


@pytest.mark.parametrize("kind", ["force", "torque", "mass"])
def test_flight_at_the_certified_bound(case, kind):
    """At the certified bound: the unclipped commands in the box and √(2V2) ≤ Y(t) ≤ √(2Γ) at every step;
    the error converges (force, torque: to the nominal run's own residual) where the law without the
    observer keeps an offset; twice the bound is not certified and not covered."""
    setup, ref, ctrl, u0 = case
    unc = AT_BOUND[kind]
    cert = certify_observed(ctrl, LIMITS, ref, unc, points=POINTS)
    assert cert.level > 0, cert.reason
    assert cert.covers(ref, setup.state0, ctrl.initial_ext(0.0, setup.state0)._replace(u=jnp.asarray(u0)),
                       points=POINTS, uncertainty=unc)
    res = _fly(setup, ctrl, u0, kind, unc)
    assert res.backend == "c"
    V, t = np.asarray(res.V), np.asarray(res.t)
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    assert 0.01 <= np.asarray(res.u).min() and np.asarray(res.u).max() <= 1.0
    assert np.all(V <= cert.V2_bound(t)) and V.max() <= cert.level
    assert V.max() > 1e-3 * cert.level                         # the perturbation is felt
    err = np.linalg.norm(np.asarray(res.position_error).reshape(len(t), -1), axis=-1)
    off = _fly(setup, setup.controller.with_params(trajectory=ref), u0, kind, unc)
    err_off = np.linalg.norm(np.asarray(off.position_error).reshape(len(t), -1), axis=-1)
    if kind in ("force", "torque"):
        nominal = tt.simulate(ctrl, setup.state0, ext0=(u0, 0.0), plant=setup.plant, t_final=200.0, dt=0.02)
        err_nom = np.linalg.norm(np.asarray(nominal.position_error).reshape(len(t), -1), axis=-1)
        assert abs(err[-1] - err_nom[-1]) < 1e-6 and err_off[-1] > 2.0 * err[-1]
    else:   # on the helix the mass error is a rotating force: the first-order observer lags it (§12)
        assert err_off[-1] > 4.0 * err[-1]
    twice = unc.scaled(2.0)
    c2 = certify_observed(ctrl, LIMITS, ref, twice, points=POINTS)
    assert c2.level == 0 and c2.claim.startswith(f"nothing certified (every plant with {twice}")
    cov = cert.covers(ref, setup.state0, ctrl.initial_ext(0.0, setup.state0)._replace(u=jnp.asarray(u0)),
                      points=POINTS, uncertainty=twice)
    assert not cov and cov.reasons[0].startswith("uncertainty: ")


def test_constant_bias_bound_goes_to_zero(case):
    """A constant force alone: the certified curve's limit is 0 (V2 → 0 is proved, not only measured)."""
    _, ref, ctrl, _ = case
    cert = certify_observed(ctrl, LIMITS, ref, AT_BOUND["force"], points=POINTS)
    assert cert.limit == 0.0 and "V2 → 0" in cert.claim and "\n" not in cert.claim
    mass = certify_observed(ctrl, LIMITS, ref, AT_BOUND["mass"], points=POINTS)
    assert mass.limit > 0 and "in the limit" in mass.claim


def test_scenario_key_names_a_bad_value(capsys):
    from thrusttrack import cli
    base = ["show", "nanosat-guaranteed", "--set", "controller.observer.gain=1.0"]
    assert cli.main(base + ["--set", "governor.uncertainty.mass=[1.1, 0.9]"]) == 2
    err = capsys.readouterr().err.strip()
    assert "governor.uncertainty.mass" in err and "0 < lo ≤ 1 ≤ hi" in err and len(err.splitlines()) == 1
    assert cli.main(base + ["--set", "governor.uncertainty.force=-1"]) == 2
    assert "governor.uncertainty.force" in capsys.readouterr().err
    assert cli.main(base) == 2        # the observer in the guaranteed mode without a declared set: still refused
    assert "without a declared uncertainty ([governor.uncertainty]" in capsys.readouterr().err


def test_scenario_with_the_observer_is_certified_and_flies():
    """nanosat-guaranteed with [controller.observer] and [governor.uncertainty] force = 2 mN: the build
    picks a σ the observed certificate covers, and the run with a 2 mN constant force keeps the box."""
    sc = tt.scenarios.load("nanosat-guaranteed", ["controller.observer.gain=1.0", "controller.observer.torque_gain=1.0",
                                                  "governor.uncertainty.force=2e-3", "simulation.t_final=60"])
    setup = sc.build() if hasattr(sc, "build") else sc
    ctrl = setup.controller
    assert ctrl.params.observer is not None and float(ctrl.trajectory.sigma) < 0.28
    body = setup.plant.body
    plant = tt.Plant(body, disturbance=tt.disturbances.Constant(force=(0.0, 2e-3, 0.0)), limits=setup.plant.limits)
    res = tt.simulate(ctrl, setup.state0, plant=plant, **setup.sim)
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    assert 0.01 <= np.asarray(res.u).min() and np.asarray(res.u).max() <= 1.0


def test_covers_names_what_is_outside(case):
    """covers: a nonzero initial estimate, a start above the certified level, a larger rate: each not covered."""
    setup, ref, ctrl, u0 = case
    unc = AT_BOUND["force"]
    cert = certify_observed(ctrl, LIMITS, ref, unc, points=POINTS)
    e0 = ctrl.initial_ext(0.0, setup.state0)._replace(u=jnp.asarray(u0))
    assert cert.covers(ref, setup.state0, e0, points=POINTS, uncertainty=unc)
    moved = e0._replace(obs=e0.obs._replace(xi=e0.obs.xi + 1e-4))
    cov = cert.covers(ref, setup.state0, moved, points=POINTS, uncertainty=unc)
    assert not cov and "the observer's estimate at t0 is not 0" in cov.reasons[0]
    cov = cert.covers(ref, setup.state0, e0._replace(u=jnp.asarray(u0 + 1e-3)), points=POINTS, uncertainty=unc)
    assert not cov and "> the certified start level" in cov.reasons[0]
    cov = cert.covers(ref, setup.state0, e0, points=POINTS, uncertainty=unc, rate=1e-6)
    assert not cov and cov.reasons[0].startswith("force rate 1e-06 N/s > certified 0 N/s")


def test_the_nanosat_force_and_torque_targets_are_certified(case):
    """The issue's 1 mN and 1 mN·m together (constant), with the bandwidths the certificate picks
    (L = 10, L_ω = 30 1/s): certified, the bound's limit 0; a flight with both at the bound (one
    direction each) keeps the box and the curve and converges to the nominal residual."""
    setup, ref, _, u0 = case
    ctrl = setup.controller.with_params(observer=tt.Observer(gain=10.0, torque_gain=30.0), trajectory=ref)
    unc = Uncertainty(force=1e-3, torque=1e-3)
    cert = certify_observed(ctrl, LIMITS, ref, unc, points=POINTS)
    assert cert.level > 0 and cert.limit == 0.0, cert.reason
    body = setup.plant.body
    plant = tt.Plant(body, disturbance=tt.disturbances.Constant(force=(0.0, 6e-4, 8e-4), torque=(0.0, 0.0, 1e-3)))
    res = tt.simulate(ctrl, setup.state0, ext0=(u0, 0.0), plant=plant, t_final=200.0, dt=0.01)  # L_ω·dt = 0.3
    V, t = np.asarray(res.V), np.asarray(res.t)
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    assert 0.01 <= np.asarray(res.u).min() and np.asarray(res.u).max() <= 1.0
    assert np.all(V <= cert.V2_bound(t)) and V.max() > 1e-4 * cert.level
    err = np.linalg.norm(np.asarray(res.position_error).reshape(len(t), -1), axis=-1)
    assert err[-1] < 3e-5                                      # the nominal run's residual is 2.3e-5 m


def test_sweep_refuses_the_observed_guaranteed_mode(tmp_path, capsys):
    """The sweep plans each case with the nominal certificate: with the observer it is refused in one
    line (exit 2) before anything is written."""
    from thrusttrack import cli
    out = tmp_path / "sw"
    code = cli.main(["sweep", "nanosat-guaranteed", "--n", "4", "--out", str(out), "--set", "controller.observer.gain=1.0",
                     "--set", "governor.uncertainty.force=1e-4"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.splitlines()[-1].startswith("thrusttrack: error: controller.observer: a sweep plans each case")
    assert not out.exists()


def test_the_observed_guaranteed_flight_agrees_with_xla(case):
    """The certified loop (law + observer on the governed reference, a constant force and torque) on the
    generated-C path and on Backend.JAX (XLA): every recorded series to 1e-12 of its scale, or to 10×
    what one rounding of the start grows into (the series part of tests/test_simulate_c.py's _agree;
    its summary part compares V_final = 2e-11 to 1e-12 relative, below what the cancellation in
    z0 = x − x_a (x ≈ 5 m) leaves)."""
    from test_simulate_c import _both
    setup, ref, ctrl, u0 = case
    body = setup.plant.body
    plant = tt.Plant(body, disturbance=tt.disturbances.Constant(force=(0.0, 2e-3, 0.0), torque=(0.0, 0.0, 2e-4)))
    c, j, moved = _both(ctrl, setup.state0, sensitivity=True, ext0=(u0, 0.0), plant=plant, t_final=20.0, dt=0.02)
    for name, a in j.arrays().items():
        b, m = getattr(c, name), getattr(moved, name)
        scale = float(np.max(np.abs(a))) or 1.0
        allowed = max(1e-12 * scale, 10.0 * float(np.max(np.abs(m - a))))
        assert float(np.max(np.abs(b - a))) <= allowed, name
    assert np.abs(np.asarray(c.d_hat)).max() > 1e-4          # the observer is in the compared loop

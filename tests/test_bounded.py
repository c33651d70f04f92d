"""The guaranteed (bounded-input) mode: the certificate against its own claim, and the
closed loop of nanosat-guaranteed within the bounds (docs/bounded.md)."""

import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack import so3
from thrusttrack.body import State
from thrusttrack.laws.backstepping import law
from thrusttrack.laws.extension import Ext
from thrusttrack.laws.certificate import bound_constants, command_bound, error_maps
from thrusttrack.laws.governor import Governor

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)


@pytest.fixture(scope="module")
def bounded():
    setup = tt.scenarios.load("nanosat-bounded").build()
    plan = Governor(LIMITS).plan(setup.controller, setup.state0)
    return setup, plan


def _state_from_errors(params, ref, zeta, heading_angle, spin):
    """The (state, ext) whose law errors are ζ = (z0, z1, z2) at ``ref`` (docs/bounded.md §3.1)."""
    maps = error_maps(params)
    m, K, e = float(params.mass), np.asarray(params.K), np.asarray(params.e)
    r = np.asarray(ref.p)
    z0 = zeta[:6]
    g = m * r[2] - K @ z0 + zeta[6:9]          # f = 0 on the nanosat
    u = np.linalg.norm(g)
    n = g / u
    # a rotation taking e to n, then a turn about n by heading_angle
    R0 = np.asarray(so3.exp(jnp.asarray(np.cross(e, n) / max(np.linalg.norm(np.cross(e, n)), 1e-300)
                                        * np.arccos(np.clip(e @ n, -1, 1)))))
    R = np.asarray(so3.exp(jnp.asarray(n * heading_angle))) @ R0
    gdot = m * r[3] + maps.La @ zeta
    bg = R.T @ gdot
    u_dot = e @ bg
    w_cross_e = (bg - e * u_dot) / u
    w = np.cross(e, w_cross_e) + spin * e
    state = State(jnp.asarray(r[0] + z0[:3]), jnp.asarray(r[1] + z0[3:]), jnp.asarray(R), jnp.asarray(w))
    return state, Ext(jnp.asarray(u), jnp.asarray(u_dot))


def _ellipsoid_samples(H, level, n, rng):
    """n points of {½ζᵀHζ ≤ level}, half of them on its boundary."""
    w, U = np.linalg.eigh(H)
    y = rng.normal(size=(n, 12))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    rad = np.sqrt(2 * level) * np.where(np.arange(n) % 2 == 0, 1.0, rng.uniform(size=n) ** (1 / 12))
    return (y * rad[:, None]) @ (U @ np.diag(w ** -0.5) @ U.T)


def test_command_bound_holds_at_sampled_states(bounded):
    """At states built from sampled ζ on and inside {V2 ≤ Γ} (Γ far above the certified level,
    with spin), the law's own errors are ζ, its V is ½ζᵀHζ, and its unclipped torque and thrust
    are inside the proved bound. A missing term of the bound would fail here."""
    setup, plan = bounded
    params = setup.controller.params
    maps = error_maps(params)
    k = bound_constants(params, maps)
    ref_traj = plan.reference
    rng = np.random.default_rng(5)
    level, spin = 2e-3, 0.03
    worst = 0.0
    for t in (0.0, 3.0, 11.0, 40.0):
        ref = ref_traj.reference(t)
        r = np.asarray(ref.p)
        bound = command_bound(k, np.linalg.norm(float(params.mass) * r[2]), np.linalg.norm(r[3]),
                              np.linalg.norm(r[4]), spin, level)
        for zeta in _ellipsoid_samples(maps.H, level, 40, rng):
            s = spin * rng.uniform(-1, 1)
            state, ext = _state_from_errors(params, ref, zeta, rng.uniform(0, 2 * np.pi), s)
            cmd, diag = law(params, state, ext, ref)
            np.testing.assert_allclose(np.concatenate([diag.z0, diag.z1, diag.z2]), zeta, atol=1e-12)
            assert abs(float(diag.V) - 0.5 * zeta @ maps.H @ zeta) <= 1e-12
            tau = np.abs(np.asarray(cmd.torque))
            assert np.all(tau <= bound.torque * (1 + 1e-12)), (t, tau, bound.torque)
            assert float(bound.thrust_lo) <= float(ext.u) <= float(bound.thrust_hi)
            worst = max(worst, float(np.max(tau / bound.torque)))
    assert worst > 0.2   # the bound is not vacuous: the samples reach a fifth of it


def test_certified_set_gives_commands_within_limits(bounded):
    """The certificate's own claim: sampled states of {V2 ≤ Γ*} at sampled times give unclipped
    torque within τ_max and thrust within [u_min, u_max]."""
    setup, plan = bounded
    cert = plan.certificate
    assert cert.level > 0
    params = setup.controller.params
    rng = np.random.default_rng(11)
    for t in rng.uniform(0.0, 60.0, 6):
        ref = plan.reference.reference(float(t))
        for zeta in _ellipsoid_samples(cert.maps.H, cert.level, 20, rng):
            state, ext = _state_from_errors(params, ref, zeta, rng.uniform(0, 2 * np.pi), 0.0)
            cmd, _ = law(params, state, ext, ref)
            assert np.all(np.abs(np.asarray(cmd.torque)) <= 0.01)
            assert 0.01 <= float(ext.u) <= 1.0


def test_not_covered_reference_and_state(bounded):
    """A faster governor (σ above the certified one) violates the derivative bounds at the
    certified level: reported as not covered, with the time; so is a state with V2 > Γ*."""
    setup, plan = bounded
    cert = plan.certificate
    fast = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=0.4, u0=float(plan.ext0.u))
    cov = cert.covers(fast, setup.state0, plan.ext0)
    assert not cov and any("leaves the certified region" in r for r in cov.reasons)
    assert cert.covers(plan.reference, setup.state0, plan.ext0)
    off = Ext(plan.ext0.u + 10 * np.sqrt(cert.level), plan.ext0.u_dot)
    cov = cert.covers(plan.reference, setup.state0, off)
    assert not cov and any("V2" in r for r in cov.reasons)


@pytest.fixture(scope="module")
def guaranteed_run():
    sc = tt.scenarios.load("nanosat-guaranteed", overrides=["simulation.t_final=60", "simulation.record_every=1"])
    return sc, sc.simulate()


def test_nanosat_guaranteed_never_clips_and_converges(guaranteed_run):
    """Every step: the unclipped torque within ±10 mN·m, u within [0.01, 1] N (so the delivered
    command IS the law's); the error against the desired helix below 1 cm from 45 s on."""
    sc, res = guaranteed_run
    tc = np.abs(np.asarray(res.torque_cmd))
    u = np.asarray(res.u)
    assert tc.max() <= 0.01 and 0.01 <= u.min() and u.max() <= 1.0
    np.testing.assert_array_equal(np.asarray(res.torque), np.asarray(res.torque_cmd))
    desired = sc.build().controller.trajectory.desired
    t = np.asarray(res.t)
    np.testing.assert_allclose(np.asarray(res.p_d), np.asarray(desired.sample(t))[:, 0], rtol=0, atol=1e-12)
    err = np.linalg.norm(np.asarray(res.p) - np.asarray(res.p_d), axis=1)
    assert err[0] > 2.9 and np.all(err[t >= 45.0] < 0.01)
    assert res.summary()["settle_time_s"] < 45.0


def test_V2_non_increasing_from_inside_the_level_set(bounded):
    """Started off the applied reference (V2(0) ≈ 0.37 Γ* > 0, through u0), V2 against the applied
    reference does not rise along the run and decays at least at the claimed rate α, and the
    commands stay within the bounds, as certified."""
    setup, plan = bounded
    cert = plan.certificate
    du = 0.5 * np.sqrt(cert.level)
    ext0 = Ext(plan.ext0.u + du, plan.ext0.u_dot)
    cov = cert.covers(plan.reference, setup.state0, ext0)
    # z1 = Re·δu, and through ż0 the level-1 term a_d moves by −(K_v/m + k1)z1: z2 = (K_v/m + k1)z1
    p = setup.controller.params
    z1 = np.asarray(setup.state0.R) @ np.asarray(p.e) * du
    z2 = (np.asarray(p.K)[:, 3:] / float(p.mass) + float(p.k1) * np.eye(3)) @ z1
    assert cov and abs(cov.V2 - 0.5 * (z1 @ z1 + z2 @ z2)) < 1e-9 * cov.V2
    res = tt.simulate(plan.controller, setup.state0, ext0=ext0, plant=setup.plant, t_final=30.0, dt=0.01)
    V = np.asarray(res.V)
    assert V[0] > 0 and np.max(np.diff(V)) <= 1e-9 * V[0]
    t = np.asarray(res.t)
    assert np.all(V <= V[0] * np.exp(-cert.alpha * t) * (1 + 1e-6))   # the claimed rate α
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01 and np.asarray(res.u).min() >= 0.01


def test_basilisk_10hz_stays_within_the_bounds():
    """Basilisk at its 10 Hz flight-software rate (sample-and-hold: outside the continuous-time
    certificate, a measurement): the unclipped command stays within ±10 mN·m and the thrust
    within range at every sample, and the error against the desired helix ends below 1 cm."""
    pytest.importorskip("Basilisk")
    from thrusttrack.integrations.basilisk import run_scenario

    sc = tt.scenarios.load("nanosat-guaranteed", overrides=["simulation.t_final=60"])
    res = run_scenario(sc)
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    u = np.asarray(res.u)
    assert 0.01 <= u.min() and u.max() <= 1.0
    t = np.asarray(res.t)
    err = np.linalg.norm(np.asarray(res.p) - np.asarray(res.p_d), axis=1)
    assert err[0] > 2.9 and np.all(err[t >= 45.0] < 0.01)


def test_guaranteed_sweep_never_leaves_the_bounds_at_any_step(tmp_path):
    """`thrusttrack sweep`'s guaranteed mode (docs/bounded.md §6) on 6 random cases (attitude
    uniform on SO(3), 3 m, body rates in the 0.05 rad/s ball), 30 s: every case gets its own
    certified plan; the unclipped torque command and the thrust state stay within the limits
    at EVERY step (counted in the loop, not on the records); V2 ≤ Γ* along each run (the
    certified set is invariant, V2(0) = 0). The clipped law on the same cases does leave them
    (the count is not vacuous), and a case's replay scenario repeats its state and plan exactly."""
    from thrusttrack import sweep

    spec = sweep.SweepSpec(n=6, seed=7, chunk=6, position_error=3.0, body_rate=0.05)
    short = ["simulation.t_final=30", "simulation.dt=0.02"]
    g = sweep.run_sweep(tt.scenarios.load("nanosat-guaranteed", short), spec, str(tmp_path / "g")).rows
    assert g["planned"].all() and np.all(g["level"] > 0)
    assert np.all(g["torque_violation_steps"] == 0) and np.all(g["thrust_violation_steps"] == 0)
    assert np.all(g["clip_time"] == 0.0)
    assert np.all(g["peak_torque_cmd"] <= 0.01) and np.all(g["u_lo"] > 0.01) and np.all(g["u_hi"] < 1.0)
    assert np.all(g["V_initial"] <= g["level"]) and np.all(g["V_max"] <= g["level"])
    assert np.all(g["rate0"] > 0) and np.all(g["rate0"] <= 0.05)
    c = sweep.run_sweep(tt.scenarios.load("nanosat-bounded", short), spec, str(tmp_path / "c")).rows
    np.testing.assert_array_equal(c["pos0_error"], g["pos0_error"])     # the same cases
    np.testing.assert_array_equal(c["rate0"], g["rate0"])
    assert np.all(c["torque_violation_steps"] > 0) and np.all(c["clip_time"] > 0)
    scn = tt.scenarios.load("nanosat-guaranteed", short)
    case = sweep.case_scenario(scn, spec, 4).build()
    s4, _ = sweep.sample_case(scn.build(), spec, 4)
    for x, y in zip(case.state0, s4):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(case.controller.trajectory.sigma) == g["sigma"][4] and float(case.sim["ext0"].u) == g["u0"][4]


def test_batched_plans_equal_single_plans(bounded):
    """Governor.plan_batch (the sweep's planner: one screening program for the whole chunk)
    picks, for each state, the plan Governor.plan picks alone, with the same certificate."""
    setup, plan = bounded
    from thrusttrack.sweep import SweepSpec, sample_case

    spec = SweepSpec(n=3, seed=1, position_error=3.0, body_rate=0.05)
    states = [setup.state0] + [sample_case(setup, spec, i)[0] for i in range(3)]
    gov = Governor(LIMITS)
    many = gov.plan_batch(setup.controller, states)
    assert many[0].sigma == plan.sigma == 0.28 and float(many[0].ext0.u) == pytest.approx(0.307, abs=5e-4)
    for s, pb in zip(states[1:], many[1:]):
        one = gov.plan(setup.controller, s)
        assert pb.sigma == one.sigma and float(pb.ext0.u) == float(one.ext0.u)
        np.testing.assert_array_equal(np.asarray(pb.reference.q), np.asarray(one.reference.q))
        assert pb.certificate.level == one.certificate.level > 0

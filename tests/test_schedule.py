"""A sequence of certified plans (laws/schedule.py, docs/bounded.md §4.1): the governor's σ
raised at given times when a faster plan from there is certified. The reference is continuous
up to p⁽³⁾ at every switch (so ζ and V2 are), its closed-form derivatives are those of its own
position, the law's commands stay inside every segment's proved bound and the limits (sampled
states of each segment's certified set, and flights under the default back end and JAX), the
flight settles sooner than the single plan, and bad re-plan times are refused by name."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack.errors import ParameterError
from thrusttrack.laws.backstepping import law
from thrusttrack.laws.certificate import bound_constants, command_bound, error_maps
from thrusttrack.laws.governor import Governor
from thrusttrack.laws.schedule import ScheduledGovernor, ScheduledReference, check_replan
from thrusttrack.trajectories.base import taylor_derivatives

from test_bounded import _ellipsoid_samples, _state_from_errors

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
REPLAN = (5.0, 10.0, 15.0, 20.0, 30.0)


@pytest.fixture(scope="module")
def sched():
    setup = tt.scenarios.load("nanosat-bounded").build()
    gov = Governor(LIMITS)
    one = gov.plan(setup.controller, setup.state0)
    plan = ScheduledGovernor(gov, REPLAN).plan(setup.controller, setup.state0)
    return setup, one, plan


def test_sigma_is_raised_and_every_segment_is_certified(sched):
    setup, one, plan = sched
    cert, ref = plan.certificate, plan.reference
    assert isinstance(ref, ScheduledReference) and len(cert.segments) == len(REPLAN) + 1
    assert cert.sigmas[0] == one.sigma == 0.28          # the first segment is the single plan
    assert all(b >= a for a, b in zip(cert.sigmas, cert.sigmas[1:])) and cert.sigmas[-1] > 2 * one.sigma
    assert all(c.level > 0 and c.all_time for c in cert.segments)
    assert 0 < cert.level <= min(c.level for c in cert.segments) and cert.growth < 1e-12
    assert cert.covers(ref, setup.state0, plan.ext0)
    assert "sequence of 6 certified plans" in cert.claim and "for all t ≥ t0" in cert.claim


def test_the_reference_is_continuous_to_the_jerk_and_its_derivatives_are_its_own(sched):
    """p … p⁽³⁾ agree on both sides of every switch (ζ is continuous there); p⁽⁴⁾ jumps (the
    feed-forward). Inside a segment the closed form equals automatic differentiation of the
    position (an independent computation)."""
    _, _, plan = sched
    ref = plan.reference
    jumped = 0
    for k, t in enumerate(np.asarray(ref.starts)[1:], start=1):
        before = np.asarray(ref.segment(k - 1).derivatives(float(t)))
        after = np.asarray(ref.derivatives(float(t)))
        np.testing.assert_allclose(after[:4], before[:4], rtol=0, atol=1e-12)
        np.testing.assert_allclose(after, np.asarray(ref.segment(k).derivatives(float(t))), rtol=0, atol=1e-12)
        jumped += float(np.max(np.abs(after[4] - before[4]))) > 1e-6
    assert jumped >= 2
    for t in (2.0, 7.5, 12.0, 26.0, 45.0):
        ad = np.asarray(taylor_derivatives(ref.position, t, 4))
        np.testing.assert_allclose(np.asarray(ref.derivatives(t)), ad, rtol=0, atol=1e-10)


def test_sampled_states_of_each_segment_stay_inside_its_bound_and_the_limits(sched):
    """States built from sampled ζ on and inside {V2 ≤ Γ_k} at times of segment k: the law's
    unclipped torque is within segment k's proved bound and the limits, the thrust too."""
    setup, _, plan = sched
    params = setup.controller.params
    maps = error_maps(params)
    k_ = bound_constants(params, maps)
    ref = plan.reference
    starts = list(np.asarray(ref.starts)) + [80.0]
    rng = np.random.default_rng(23)
    worst = 0.0
    for k, cert in enumerate(plan.certificate.segments):
        for t in rng.uniform(starts[k], starts[k + 1], 3):
            r = ref.reference(float(t))
            p = np.asarray(r.p)
            bound = command_bound(k_, np.linalg.norm(float(params.mass) * p[2]), np.linalg.norm(p[3]),
                                  np.linalg.norm(p[4]), cert.spin, cert.level)
            for zeta in _ellipsoid_samples(maps.H, cert.level, 12, rng):
                state, ext = _state_from_errors(params, r, zeta, rng.uniform(0, 2 * np.pi), 0.0)
                cmd, _ = law(params, state, ext, r)
                tau = np.abs(np.asarray(cmd.torque))
                assert np.all(tau <= bound.torque * (1 + 1e-12)) and np.all(tau <= 0.01)
                assert 0.01 <= float(ext.u) <= 1.0
                worst = max(worst, float(np.max(tau / 0.01)))
    assert worst > 0.05


def test_flight_never_leaves_the_limits_and_settles_sooner(sched):
    """The default back end (generated C) and JAX fly the sequence to the same numbers; the
    unclipped command never leaves the limits, V2 stays below each segment's level on that
    segment (RK4's step across a switch, where ü jumps, adds its own error to V2 there: the
    continuous loop's V2 does not grow), and the error is < 1 cm sooner than with the single plan (39.4 s, docs/bounded.md §5)."""
    setup, one, plan = sched
    runs = {}
    for b in (tt.Backend.AUTO, tt.Backend.JAX):
        with warnings.catch_warnings():
            warnings.simplefilter("error")     # AUTO must not fall back to JAX
            runs[b] = tt.simulate(plan.controller, setup.state0, ext0=plan.ext0, plant=setup.plant, t_final=80.0,
                                  dt=0.01, backend=b)
    a, j = runs[tt.Backend.AUTO], runs[tt.Backend.JAX]
    assert a.backend == "c"
    np.testing.assert_allclose(a.p, j.p, rtol=0, atol=1e-9)
    assert np.all(np.abs(a.torque_cmd) <= 0.01) and a.u.min() > 0.01 and a.u.max() < 1.0
    assert a.saturation()["torque_any"] == 0.0
    starts = list(np.asarray(plan.reference.starts)) + [np.inf]
    for k, cert in enumerate(plan.certificate.segments):
        on = (a.t >= starts[k]) & (a.t < starts[k + 1])
        assert np.max(a.V[on]) <= 0.5 * cert.level, k
    single = tt.simulate(one.controller, setup.state0, ext0=one.ext0, plant=setup.plant, t_final=80.0, dt=0.01)
    assert a.settle_time(0.01) < 0.8 * single.settle_time(0.01)


def test_covers_refuses_a_state_above_the_level_or_another_reference(sched):
    setup, one, plan = sched
    cov = plan.certificate.covers(one.reference, setup.state0, one.ext0)
    assert not cov and "not this certificate's schedule" in str(cov)
    from thrusttrack.laws.extension import Ext
    off = Ext(jnp.asarray(float(plan.ext0.u) * 1.01), jnp.asarray(0.0))
    cov = plan.certificate.covers(plan.reference, setup.state0, off)
    assert not cov and "schedule's level" in str(cov)


@pytest.mark.parametrize("times, sp, says", [
    ((5.0, 5.0), 0.0, "must be strictly increasing times > 0"),
    ((0.0, 5.0), 0.0, "must be strictly increasing times > 0"),
    ((5.0, float("nan")), 0.0, "must be strictly increasing times > 0"),
    ((5.0,), 0.01, "continuous time only"),
])
def test_bad_replan_times_are_refused_by_name(times, sp, says):
    with pytest.raises(ParameterError) as e:
        check_replan(times, sp)
    assert e.value.field == "Governor.replan" and says in str(e.value)


def test_the_scenario_key_is_checked_and_used():
    with pytest.raises(ParameterError) as e:
        tt.scenarios.load("nanosat-guaranteed", ["governor.replan=[10, 5]"]).build()
    assert e.value.field == "governor.replan" and "strictly increasing" in str(e.value)
    setup = tt.scenarios.load("nanosat-guaranteed", ["governor.replan=[5, 10]", "governor.sigma_min=0.2"]).build()
    assert isinstance(setup.governor, ScheduledGovernor) and isinstance(setup.controller.trajectory, ScheduledReference)
    assert np.asarray(setup.controller.trajectory.starts).tolist() == [0.0, 5.0, 10.0]
    # one plan only under a declared uncertainty (docs/bounded.md §12), and no re-planning with the feedback form
    with pytest.raises(ParameterError) as e:
        tt.scenarios.load("nanosat-guaranteed", ["governor.replan=[5, 10]", "governor.uncertainty={force = 1e-4}",
                                                 "controller.observer={gain = 1.0}"]).build()
    assert e.value.field == "governor.replan" and "one plan with the observer" in str(e.value)
    # re-planning is the plan's: an override of it on the feedback form switches back to the plan (as sigma_max)
    assert "erg" not in tt.scenarios.load("quadrotor-erg", ["governor.replan=[5, 10]"]).config["governor"]


def test_the_sweep_flies_the_sequence_of_plans(tmp_path):
    """`thrusttrack sweep` with governor.replan (docs/bounded.md §6): every case planned as a
    sequence (one compiled batch of ScheduledReferences), no step with the unclipped command
    outside the limits, no clip, and sooner than the same cases with one plan."""
    from thrusttrack import sweep

    spec = sweep.SweepSpec(n=4, seed=2026, chunk=4, position_error=3.0, body_rate=0.05)
    short = ["simulation.t_final=90", "simulation.dt=0.02", "governor.sigma_min=0.02"]
    s = sweep.run_sweep(tt.scenarios.load("nanosat-guaranteed", short + ["governor.replan=[10, 20, 30, 45]"]), spec,
                        str(tmp_path / "s")).rows
    one = sweep.run_sweep(tt.scenarios.load("nanosat-guaranteed", short), spec, str(tmp_path / "o")).rows
    assert s["planned"].all() and np.all(s["level"] > 0)
    assert np.all(s["torque_violation_steps"] == 0) and np.all(s["thrust_violation_steps"] == 0)
    assert np.all(s["clip_time"] == 0.0) and np.all(s["peak_torque_cmd"] <= 0.01)
    np.testing.assert_array_equal(s["sigma"], one["sigma"])           # the same first plans
    assert np.all(s["settle_time"] <= one["settle_time"]) and np.median(s["settle_time"]) < 0.8 * np.median(one["settle_time"])

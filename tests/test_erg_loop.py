"""The feedback governor inside the product's loop (issue 23 item 3, docs/bounded.md §11): its state
ξ is the controller's (Ext.erg), integrated by ``simulate`` (the generated C by default, XLA agreeing)
and ``simulate_batch`` with the vehicle; the same numbers as the governor's own RK4 loop ``erg.fly``;
sampled-data runs refused with the reason; the robust threshold on a declared uncertainty keeps V2 in
its budget and the commands in the box under a constant force at the declared bound."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack.body import State
from thrusttrack.errors import ParameterError
from thrusttrack.laws.erg import erg_params, erg_start, fly, governed
from thrusttrack.laws.extension import Ext
from thrusttrack.laws.uncertainty import Uncertainty
from thrusttrack.scenarios import ScenarioError

LIMITS = tt.Limits(torque_max=(0.0203013, 0.0203013, 0.0338356), thrust_min=2.4525, thrust_max=7.3575)
TM = np.asarray(LIMITS.torque_max)
HOVER = 4.905
BODY = tt.RigidBody(mass=0.5, inertia=(0.003, 0.003, 0.005), thrust_axis=(0.0, 0.0, 1.0))
HOP = tt.trajectories.Steps([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], [700.0])   # the audit's 1 m hop at 700 s
AT_REST = State(jnp.asarray([0.0, 0.0, 1.0]), jnp.zeros(3), jnp.eye(3), jnp.zeros(3))


def _ctrl(traj=HOP):
    return tt.Backstepping(BODY, traj, forces=[tt.Gravity(9.81)], kp=10.0, kd=6.0, k1=5.0, k2=5.0)


def _plant(force=None):
    dist = None if force is None else tt.disturbances.Constant(force=tuple(force))
    return tt.Plant(BODY, forces=(tt.Gravity(9.81),), limits=LIMITS, disturbance=dist)


def _in_box(r):
    return bool(np.all(np.abs(r.torque_cmd) <= TM) and r.u.min() >= 2.4525 and r.u.max() <= 7.3575)


@pytest.fixture(scope="module")
def hop_runs():
    """The hop from hover at 699 s to 701 s at 2 ms, every step recorded: the default back end and XLA."""
    ctrl = _ctrl()
    g = governed(ctrl, erg_params(ctrl, LIMITS))
    with warnings.catch_warnings():
        warnings.simplefilter("error")     # no fallback warning: the default path is the generated C
        c = tt.simulate(g, AT_REST, t0=699.0, t_final=701.0, dt=0.002, plant=_plant(), record_every=1)
    x = tt.simulate(g, AT_REST, t0=699.0, t_final=701.0, dt=0.002, plant=_plant(), record_every=1,
                    backend=tt.Backend.JAX)
    return ctrl, g, c, x


def test_simulate_flies_the_governor_in_the_generated_c_and_absorbs_the_hop(hop_runs):
    """The default back end is the C (the walker prints erg.threshold's 48-step bisection); the hop is
    absorbed: commands in the box at every step, Δ ≥ 0, the target w moves at ≤ v_max toward p_d."""
    _, g, c, _ = hop_runs
    assert c.backend == "c"
    assert _in_box(c) and c.erg_margin.min() >= 0
    assert np.abs(c.torque_cmd).max() / TM[0] < 0.01
    assert np.all(c.erg_w[c.t < 700.0] == c.erg_w[0])
    assert 0.5 < c.erg_w[-1, 0] < 1.0
    assert np.abs(np.diff(c.erg_w[:, 0])).max() <= 1.0 * 0.002 * (1 + 1e-9)
    np.testing.assert_array_equal(c.p_d[c.t >= 700.0], np.broadcast_to([1.0, 0.0, 1.0], (int(np.sum(c.t >= 700.0)), 3)))
    # the applied reference leaves the hover point smoothly (the 4th-order chain lags w: 1 cm after 1 s)
    assert 0.005 < c.p_a[-1, 0] < c.erg_w[-1, 0] and np.abs(np.diff(c.p_a[:, 0])).max() < 1e-4


def test_the_c_and_xla_agree(hop_runs):
    """To rounding: the states to 1e-12; the margin to 1e-9 of Γ_c, because Γ_c(V2) depends on √(2V2)
    and V2 is RK4 round-off here (~1e-27), where dΓ_c/d√V2 is ~2e3 (Γ_c(1e-6) = 0.73 Γ_c(0))."""
    _, _, c, x = hop_runs
    assert x.backend == "jax"
    for k in ("p", "v", "w", "u", "erg_w", "p_a"):
        np.testing.assert_allclose(getattr(c, k), getattr(x, k), rtol=0, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(c.torque_cmd, x.torque_cmd, rtol=0, atol=1e-12 * TM[0])
    np.testing.assert_allclose(c.erg_margin, x.erg_margin, rtol=0, atol=1e-9 * x.erg_threshold.max())


def test_simulate_agrees_with_the_governors_own_loop(hop_runs):
    """``simulate`` and ``erg.fly`` integrate the same closed loop (vehicle, thrust state, ξ) by the same
    classical RK4 with the law at every stage and p_d at the stage times; they differ only in the
    rounding of the SO(3) re-projection and the order of operations, so they agree to rounding (1e-12 m,
    1e-12 of the box), far inside RK4's own error at 2 ms (the steps are identical, not just accurate)."""
    ctrl, g, _, x = hop_runs
    xi0 = erg_start(ctrl, g.params.erg, AT_REST, HOVER)
    ts, V2, Vc, G, D, tau, u, p, w = fly(ctrl, g.params.erg, tt.Plant(BODY, forces=(tt.Gravity(9.81),)), AT_REST,
                                          Ext(jnp.asarray(HOVER), jnp.asarray(0.0)), xi0, HOP,
                                          t0=699.0, t_final=701.0, dt=0.002)
    assert float(x.u[0]) == HOVER and np.allclose(x.erg_w[0], xi0.w, rtol=0, atol=1e-15)
    np.testing.assert_allclose(x.t[:-1], ts, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x.p[:-1], p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x.erg_w[:-1], w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x.torque_cmd[:-1], tau, rtol=0, atol=1e-12 * TM[0])


def test_simulate_batch_flies_the_governor_per_case():
    """Three starts at once (default back end) give each case simulate's numbers (XLA) to rounding."""
    ctrl = _ctrl(tt.trajectories.Setpoint((1.0, 0.0, 1.0)))
    g = governed(ctrl, erg_params(ctrl, LIMITS))
    P = np.array([[0.0, 0.0, 1.0], [0.5, -0.5, 1.0], [1.0, 1.0, 1.2]])
    S = State(jnp.asarray(P), jnp.zeros((3, 3)), jnp.broadcast_to(jnp.eye(3), (3, 3, 3)), jnp.zeros((3, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        br = tt.simulate_batch(g, S, t_final=1.0, dt=0.002, plants=_plant())
    for i in range(3):
        c = br.case(i)
        r = tt.simulate(g, State(*(a[i] for a in S)), t_final=1.0, dt=0.002, plant=_plant(), record_every=1,
                        backend=tt.Backend.JAX)
        np.testing.assert_allclose(c.p, r.p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(c.erg_w, r.erg_w, rtol=0, atol=1e-12)
        assert c.erg_margin.min() >= 0 and _in_box(c)


def test_sampled_data_runs_are_refused_with_the_reason():
    ctrl = _ctrl(tt.trajectories.Setpoint((1.0, 0.0, 1.0)))
    g = governed(ctrl, erg_params(ctrl, LIMITS))
    for run in (lambda: tt.simulate(g, AT_REST, t_final=1.0, dt=0.002, plant=_plant(), control_rate=100.0),
                lambda: tt.simulate_batch(g, [AT_REST, AT_REST], t_final=1.0, dt=0.002, plants=_plant(),
                                          control_rate=100.0)):
        with pytest.raises(ParameterError) as ei:
            run()
        assert ei.value.field == "control_rate" and "continuous loop only" in str(ei.value)
    with pytest.raises(ScenarioError) as ei:
        tt.scenarios.load("quadrotor-erg", overrides=["simulation.control_rate=100"])
    assert ei.value.field == "simulation.control_rate"


def test_the_scenario_key_is_validated():
    sc = tt.scenarios.load("quadrotor-erg")
    assert sc.build().controller.params.erg is not None
    bad = [(["governor.erg.v_max=0"], "governor.erg.v_max"),
           (["governor.uncertainty={mass = [1.1, 1.2]}"], "governor.uncertainty.mass"),
           (["governor.uncertainty={force = 1.0}"], "governor.erg")]
    for over, field in bad:
        with pytest.raises(ScenarioError) as ei:
            tt.scenarios.load("quadrotor-erg", overrides=over).build()
        assert ei.value.field == field, (over, ei.value.field, str(ei.value))
    # the plan's keys do not go with the feedback form in one file (an override of one replaces the other)
    text = tt.scenarios.builtin_text("quadrotor-erg").replace("[governor.erg]", "[governor]\nsigma_max = 2.0\n\n[governor.erg]")
    with pytest.raises(ScenarioError) as ei:
        tt.scenarios.loads(text, name="both")
    assert ei.value.field == "governor.sigma_max" and "only one of governor.erg" in str(ei.value)
    assert "erg" not in tt.scenarios.load("quadrotor-erg", overrides=["governor.sigma_max=2"]).config["governor"]
    # the nanosatellite (f = 0) is refused with erg_params' reason
    with pytest.raises(ScenarioError) as ei:
        tt.scenarios.load("nanosat-guaranteed", overrides=["governor={erg = {}}"]).build()
    assert ei.value.field == "governor.erg" and "f ≠ 0" in str(ei.value)


def test_robust_threshold_holds_under_a_force_at_the_declared_bound():
    """Declared ‖δ‖ ≤ 10 μN (robust threshold, §11.2): a constant 10 μN force from 695 s, the hop at
    700 s. Proved, and checked at every step: V2 ≤ the budget ℓ_d, Δ ≥ 0, the commands in the box; the
    hop is absorbed (w and the vehicle reach p_d). The nominal threshold under the same force (not
    proved for it) is measured alongside: it also stays in the box here, and moves faster."""
    ctrl = _ctrl()
    F = 1e-5
    force = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0) * F
    rob = erg_params(ctrl, LIMITS, uncertainty=Uncertainty(force=F))
    levels, values = rob.table
    assert values[0] > 0 and np.all(np.diff(values) <= 0)
    out = {}
    for name, ep in (("robust", rob), ("nominal", erg_params(ctrl, LIMITS))):
        r = tt.simulate(governed(ctrl, ep), AT_REST, t0=695.0, t_final=710.0, dt=0.002, plant=_plant(force),
                        record_every=1)
        assert r.backend == "c" and _in_box(r), name
        out[name] = r
    r = out["robust"]
    assert r.V.max() <= levels[0] and r.erg_margin.min() >= 0
    assert r.V.max() > 1e-9                              # the force did raise V2 (it is not the nominal flight)
    assert abs(r.erg_w[-1, 0] - 1.0) < 1e-6 and abs(r.p[-1, 0] - 1.0) < 0.01
    n = out["nominal"]
    i = np.searchsorted(r.t, 701.0)
    assert n.erg_w[i, 0] > r.erg_w[i, 0]                 # the robust threshold (4.8 vs 8.1) slows the reference


def test_robust_threshold_refuses_an_uncertainty_it_cannot_hold():
    """10× the largest certifiable force: no V2 budget; the error names ERG.uncertainty and the ratio."""
    with pytest.raises(ParameterError) as ei:
        erg_params(_ctrl(), LIMITS, uncertainty=Uncertainty(force=1e-4))
    assert ei.value.field == "ERG.uncertainty" and "α·√(V2/2)" in str(ei.value)


def test_the_governed_law_is_refused_where_it_has_no_state():
    """evaluate (no ξ to give) and an ext0 whose ξ has the wrong shape name what is wrong; a law with an
    observer is not governed (the proof is for the law without one)."""
    ctrl = _ctrl(tt.trajectories.Setpoint((1.0, 0.0, 1.0)))
    g = governed(ctrl, erg_params(ctrl, LIMITS))
    with pytest.raises(ParameterError) as ei:
        g.evaluate(0.0, AT_REST, (HOVER, 0.0))
    assert ei.value.field == "controller" and "Ext.erg" in str(ei.value)
    ext = g.initial_ext(0.0, AT_REST)
    assert float(ext.u) == HOVER and ext.erg.y.shape == (4, 3)
    with pytest.raises(ParameterError) as ei:
        tt.simulate(g, AT_REST, t_final=0.1, dt=0.002, plant=_plant(), ext0=ext._replace(erg=ext.erg._replace(w=np.zeros(2))))
    assert ei.value.field == "ext0.erg.w"
    with pytest.raises(ParameterError) as ei:
        tt.simulate(ctrl, AT_REST, t_final=0.1, dt=0.002, plant=_plant(), ext0=ext)
    assert ei.value.field == "ext0.erg"
    obs = ctrl.with_params(observer=tt.Observer(gain=2.0))
    with pytest.raises(ParameterError) as ei:
        governed(obs, erg_params(ctrl, LIMITS))
    assert ei.value.field in ("controller", "controller.observer")

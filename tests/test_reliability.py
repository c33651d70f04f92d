"""Reliability: every user input validated with a named error, singular states finite,
non-finite runs stopped with a status, the nominal error dynamics as designed, long runs."""

import contextlib
import io
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import thrusttrack as tt
from thrusttrack import so3
from thrusttrack.checks import error_dynamics_matrix
from thrusttrack.cli import main

from _physics import QUAD, quadrotor, random_states

G = [tt.Gravity(9.81)]
TRAJ = tt.trajectories.Setpoint((0.0, 0.0, 1.0))
S0 = tt.State(np.array([0.0, 0, 1]), np.zeros(3), np.eye(3), np.zeros(3))


def _ctrl(**kw):
    args = dict(forces=G, kp=4.0, kd=2.8, k1=3.0, k2=3.0)
    args.update(kw)
    return tt.Backstepping(quadrotor(), TRAJ, **args)


class BadShape(tt.trajectories.Trajectory):
    heading = tt.trajectories.ConstantYaw(0.0)

    def derivatives(self, t):
        return jnp.zeros((3, 3))


class NaNSnap(tt.trajectories.Trajectory):
    heading = tt.trajectories.ConstantYaw(0.0)

    def derivatives(self, t):
        return jnp.zeros((5, 3)).at[4, 0].set(jnp.nan)


API_CASES = [
    ("mass", lambda: tt.RigidBody(mass=-0.5, inertia=QUAD["inertia"], thrust_axis=[0, 0, 1])),
    ("mass", lambda: tt.RigidBody(mass=float("nan"), inertia=QUAD["inertia"], thrust_axis=[0, 0, 1])),
    ("mass", lambda: tt.RigidBody(mass="heavy", inertia=QUAD["inertia"], thrust_axis=[0, 0, 1])),
    ("inertia", lambda: tt.RigidBody(mass=0.5, inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], thrust_axis=[0, 0, 1])),
    ("inertia", lambda: tt.RigidBody(mass=0.5, inertia=[0.003, -0.003, 0.005], thrust_axis=[0, 0, 1])),
    ("inertia", lambda: tt.RigidBody(mass=0.5, inertia=[0.003, 0.003], thrust_axis=[0, 0, 1])),
    ("thrust_axis", lambda: tt.RigidBody(mass=0.5, inertia=QUAD["inertia"], thrust_axis=[0, 0, 0])),
    ("thrust_axis", lambda: tt.RigidBody(mass=0.5, inertia=QUAD["inertia"], thrust_axis=[0, 0, float("inf")])),
    ("kp", lambda: _ctrl(kp=-1.0)),
    ("kd", lambda: _ctrl(kd=[1.0, 0.0, 1.0])),
    ("k1", lambda: _ctrl(k1=0.0)),
    ("k2", lambda: _ctrl(k2=-2.0)),
    ("Q", lambda: _ctrl(Q=np.diag([1, 1, 1, 1, 1, -1.0]))),
    ("Q", lambda: _ctrl(Q=np.ones((6, 6)) + np.eye(6) * np.array([0, 0, 0, 0, 0, 1.0])[:, None])),
    ("Redesign.eps", lambda: tt.Redesign(eta=(0.1, 0.1, 0.1, 0.0), eps=(0.1, 0.0, 0.1, 0.1))),
    ("Redesign.eta[2]", lambda: tt.Redesign(eta=(0.1, 0.1, -0.1, 0.0), eps=(0.1, 0.1, 0.1, 0.1))),
    ("Heading.kphi", lambda: tt.Heading(kphi=0.0, ks=1.0)),
    ("limits.thrust_min", lambda: tt.Limits(thrust_min=0.0, thrust_max=10.0)),
    ("limits.thrust_min", lambda: tt.Limits(thrust_min=5.0, thrust_max=2.0)),
    ("limits.torque_max", lambda: tt.Limits(torque_max=[0.01, 0.0, 0.01])),
    ("trajectory", lambda: tt.simulate(tt.Backstepping(quadrotor(), BadShape(), forces=G, kp=4, kd=2.8, k1=3, k2=3), S0, t_final=1.0, dt=1e-2, record_every=1)),
    ("trajectory", lambda: tt.simulate(tt.Backstepping(quadrotor(), NaNSnap(), forces=G, kp=4, kd=2.8, k1=3, k2=3), S0, t_final=1.0, dt=1e-2, record_every=1)),
    ("state0.p", lambda: tt.simulate(_ctrl(), S0._replace(p=np.array([0.0, np.nan, 1.0])), t_final=1.0, dt=1e-2, record_every=1)),
    ("state0.R", lambda: tt.simulate(_ctrl(), S0._replace(R=np.diag([1.0, 1.0, -1.0])), t_final=1.0, dt=1e-2, record_every=1)),
    ("state0.R", lambda: tt.simulate(_ctrl(), S0._replace(R=np.eye(3) * 1.01), t_final=1.0, dt=1e-2, record_every=1)),
    ("state.w", lambda: _ctrl().evaluate(0.0, S0._replace(w=np.array([0.0, np.inf, 0.0])), (4.9, 0.0))),
    ("ext.u", lambda: _ctrl().evaluate(0.0, S0, (np.nan, 0.0))),
    ("dt", lambda: tt.simulate(_ctrl(), S0, t_final=1.0, dt=-1e-3, record_every=1)),
    ("t_final", lambda: tt.simulate(_ctrl(), S0, t_final=0.0, dt=1e-3, record_every=1)),
    ("control_rate", lambda: tt.simulate(_ctrl(), S0, t_final=1.0, dt=1e-3, control_rate=300.0, record_every=1)),
]


@pytest.mark.parametrize("field,make", API_CASES, ids=[f"{i}-{c[0]}" for i, c in enumerate(API_CASES)])
def test_api_rejects_with_named_field(field, make):
    with pytest.raises(tt.ParameterError) as info:
        make()
    msg = str(info.value)
    assert msg.startswith(field) or f"{field}:" in msg, msg
    assert any(w in msg for w in ("must", "allowed", "needs", "failed")), msg


def test_triangle_inequality_warns_with_numbers():
    with pytest.warns(UserWarning, match="triangle inequality"):
        tt.RigidBody(mass=1.0, inertia=[0.001, 0.001, 0.01], thrust_axis=[0, 0, 1])


def test_step_size_warning_names_the_mode():
    with pytest.warns(UserWarning, match=r"fastest closed-loop mode \|λ\| = 3.45"):
        tt.simulate(_ctrl(), S0, t_final=1.0, dt=0.25, record_every=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tt.simulate(_ctrl(), S0, t_final=0.2, dt=1e-2, record_every=1)  # well inside: no warning


CLI_CASES = [
    ("vehicle.mass", "vehicle.mass=-1"),
    ("vehicle.inertia", "vehicle.inertia=[[1,2,0],[0,1,0],[0,0,1]]"),
    ("vehicle.inertia", "vehicle.inertia=[0.003,-0.003,0.005]"),
    ("vehicle.thrust_axis", "vehicle.thrust_axis=[0,0,0]"),
    ("controller.kp", "controller.kp=0"),
    ("controller.k1", "controller.k1=-3"),
    ("controller.k2", "controller.k2='fast'"),
    ("controller.Q", "controller.Q=[1,1,1,1,1,-1]"),
    ("controller.redesign.eps", "controller.redesign={eta=[0.1,0.1,0.1,0],eps=[0.1,0,0.1,0.1]}"),
    ("controller.redesign.eta", "controller.redesign={eta=[0.1,-1,0.1,0],eps=[0.1,0.1,0.1,0.1]}"),
    ("limits.thrust_min", "limits.thrust_min=0"),
    ("limits.torque_max", "limits.torque_max=-0.01"),
    ("simulation.dt", "simulation.dt=0"),
    ("initial.angular_velocity", "initial.angular_velocity=[0,nan,0]"),
    ("initial.position", "initial.position=[0,1]"),
]


@pytest.mark.parametrize("key,override", CLI_CASES, ids=[c[1] for c in CLI_CASES])
def test_cli_rejects_with_named_key(tmp_path, key, override):
    out = tmp_path / "out"
    err, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
        code = main(["run", "quadrotor", "--out", str(out), "--quiet", "--set", override])
    text = err.getvalue()
    assert code == 2, text
    assert key in text, text
    assert "Traceback" not in text
    assert len(text.strip().splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())


def test_tiny_thrust_and_fast_spin_stay_finite():
    """1,000 random states with u ∈ [1e-9, 1e-3] N and ω up to ~10³ rad/s: every output finite."""
    traj = tt.trajectories.FigureEight(a=1.0, b=0.5, period=8.0, center=(0, 0, 1))
    laws = [
        tt.Backstepping(quadrotor(), traj, forces=G, kp=4, kd=2.8, k1=3, k2=3),
        tt.Backstepping(quadrotor(), traj, forces=G + [tt.QuadraticDrag(0.15)], kp=4, kd=2.8, k1=3, k2=3,
                        redesign=tt.Redesign(eta=(0.3, 0.3, 0.3, 1e-3), eps=(0.05, 0.05, 0.5, 0.5)), heading=tt.Heading(2.0, 2.0)),
    ]
    rng = np.random.default_rng(71)
    for i in range(1000):
        ctrl = laws[i % 2]
        R = so3.random_rotation(rng)
        w = rng.normal(size=3) * 10 ** rng.uniform(-1, 3)
        u = 10 ** rng.uniform(-9, -3) * (1 if rng.uniform() < 0.8 else -1)
        s = tt.State(rng.normal(size=3), rng.normal(size=3) * 3, R, w)
        out = ctrl.evaluate(rng.uniform(0, 10), s, (u, rng.normal()))
        for name in ("torque", "thrust_ddot", "V", "W", "z0", "z1", "z2", "residuals", "heading_error", "V_heading"):
            assert np.all(np.isfinite(getattr(out, name))), (i, name)


def test_normalised_terms_at_zero_are_finite():
    """At the reference itself every redesign vector is 0: n_ε(0) = 0 and its derivatives are finite."""
    traj = tt.trajectories.Circle(radius=1.0, period=5.0, center=(0, 0, 1))
    ctrl = tt.Backstepping(quadrotor(), traj, forces=G + [tt.QuadraticDrag(0.15)], kp=4, kd=2.8, k1=3, k2=3,
                           redesign=tt.Redesign(eta=(0.3, 0.3, 0.3, 1e-3), eps=(0.05, 0.05, 0.5, 0.5)))
    ref = np.asarray(traj.derivatives(0.0))
    s = tt.State(ref[0], ref[1], np.eye(3), np.zeros(3))
    ext = ctrl.initial_ext(0.0, s)
    out = ctrl.evaluate(0.0, s, ext)
    assert np.all(np.isfinite(out.torque)) and np.isfinite(out.thrust_ddot)
    assert np.linalg.norm(out.z0) < 1e-12


def test_nonfinite_run_stops_with_status_and_time():
    """A run driven unstable (dt far beyond the RK4 limit) stops at the failure, no NaN arrays."""
    ctrl = _ctrl(kp=400.0, kd=28.0, k1=300.0, k2=300.0)
    s0 = S0._replace(p=np.array([1.0, 0, 1]))
    with pytest.warns(UserWarning, match="fastest closed-loop mode"):
        res = tt.simulate(ctrl, s0, t_final=20.0, dt=0.05, record_every=1)
    assert res.status == tt.Status.NONFINITE
    assert np.isfinite(res.t_fail) and 0 < res.t_fail < 20.0
    assert res.t[-1] <= res.t_fail + 1e-12
    for name in ("p", "v", "R", "w", "u", "torque", "V"):
        assert np.all(np.isfinite(getattr(res, name))), name
    assert not res.summary()["ok"] and res.summary()["t_fail"] == pytest.approx(res.t_fail)


def test_error_dynamics_decay_as_designed():
    """In (z0, z1, z2) the nominal closed loop is linear: z(t) = exp(Mt) z(0). The simulation
    agrees to the integrator's accuracy, so the errors decay at the designed rates."""
    traj = tt.trajectories.FigureEight(a=1.0, b=0.5, period=8.0, center=(0, 0, 1))
    ctrl = tt.Backstepping(quadrotor(), traj, forces=G, kp=4.0, kd=2.8, k1=3.0, k2=3.0)
    ref0 = np.asarray(traj.derivatives(0.0))
    s0 = tt.State(ref0[0] + np.array([0.3, -0.2, 0.1]), ref0[1], np.asarray(so3.rot_x(0.3)), np.array([0.2, 0, 0.0]))
    res = tt.simulate(ctrl, s0, t_final=4.0, dt=1e-3, record_every=500)
    M = error_dynamics_matrix(ctrl.params)
    # z along the run, from the law's diagnostics at the recorded states
    zs = []
    for k in range(len(res.t)):
        st = tt.State(res.p[k], res.v[k], res.R[k], res.w[k])
        o = ctrl.evaluate(res.t[k], st, (res.u[k], res.u_dot[k]))
        zs.append(np.concatenate([o.z0, o.z1, o.z2]))
    zs = np.array(zs)
    for k, t in enumerate(res.t):
        pred = scipy.linalg.expm(M * t) @ zs[0]
        assert np.linalg.norm(zs[k] - pred) <= 1e-7 * np.linalg.norm(zs[0]), (t, np.linalg.norm(zs[k] - pred))
    assert np.linalg.norm(zs[-1]) < 0.2 * np.linalg.norm(zs[0])


def test_one_hour_hover_with_small_disturbances():
    body = quadrotor()
    ctrl = tt.Backstepping(body, tt.trajectories.Setpoint((0.0, 0.0, 1.0)), forces=G, kp=4.0, kd=2.8, k1=3.0, k2=3.0,
                           heading=tt.Heading(1.0, 1.0))
    d = tt.disturbances.Sum((tt.disturbances.BandLimited(bound=0.02, band=(0.01, 0.5), seed=3, torque_bound=1e-5),
                             tt.disturbances.Constant([0.005, 0.0, 0.0])))
    res = tt.simulate(ctrl, S0, t_final=3600.0, dt=4e-3, disturbance=d, record_every=250)
    assert res.ok and res.t[-1] == pytest.approx(3600.0)
    assert so3.orthogonality_error(res.R[-1]) < 1e-9
    err = res.position_error
    assert np.max(err[res.t > 60]) < 0.05  # bounded: a few cm for 20 mN of unknown force
    assert np.max(err[res.t > 1800]) <= 1.5 * np.max(err[(res.t > 60) & (res.t <= 1800)])  # not drifting


def test_compiled_programs_are_bounded_and_given_back(monkeypatch):
    """A long-lived process that compiles many shapes must not run out of memory maps
    (XLA maps every kernel; past vm.max_map_count the next compile segfaults). The cache of
    compiled runs is an LRU of PROGRAMS.max_programs programs, an evicted program's maps are given
    back, and a kept program is reused without a compile and gives the same answer."""
    from thrusttrack import compile_cache as C
    from thrusttrack.simulate import simulate
    if C.map_count() is None:
        pytest.skip("memory maps are counted from /proc (Linux)")
    tt.clear_caches()
    ctrl = _ctrl()
    s0 = S0._replace(p=np.array([0.2, 0, 1]))
    monkeypatch.setattr(C.PROGRAMS, "max_programs", 2)
    kw = dict(t_final=0.05, dt=0.001)
    jx = dict(kw, backend=tt.Backend.JAX)   # XLA's programs are what is bounded
    base = C.map_count()[0]
    first = simulate(ctrl, s0, record_every=1, **jx)
    one = C.map_count()[0] - base  # what one program holds (hundreds of maps)
    maps = []
    for k in range(2, 8):
        simulate(ctrl, s0, record_every=k, **jx)
        assert len(C.PROGRAMS) <= 2
        maps.append(C.map_count()[0])
    assert one > 100
    # six more compiles with two kept: the maps of the evicted ones came back (JAX keeps
    # ~10 per compile of its own bookkeeping, far below one program's)
    assert maps[-1] - maps[1] < one / 2, (one, maps)
    again = simulate(ctrl, s0, record_every=7, **jx)
    assert again.compile_time == 0.0
    # one cache for simulate's and simulate_batch's programs: evicting a batch program gives
    # its maps back too
    states = [s0, s0._replace(p=np.array([0.0, 0.2, 1.0]))]
    tt.simulate_batch(ctrl, states, summary_only=True, **kw)
    before = C.map_count()[0]
    for k in (2, 3):
        simulate(ctrl, s0, record_every=k, **jx)  # evicts the batch program, then another
    assert C.map_count()[0] - before < one / 2
    # near the system's limit every kept program is given back before the next compile
    monkeypatch.setattr(C.PROGRAMS, "map_budget", 0.0)
    res = simulate(ctrl, s0, record_every=1, **jx)
    assert len(C.PROGRAMS) == 1
    np.testing.assert_array_equal(res.p, first.p)


def test_clear_caches_calls_every_registered_cache_and_empties_the_programs():
    """Modules with compiled functions of their own register a clear with the compile
    cache (nothing reaches into another module's dict by name); clear_caches calls
    each and empties the cache of compiled runs."""
    from thrusttrack import compile_cache as C

    mine = {"program": object()}
    C.register(mine.clear)
    try:
        tt.simulate(_ctrl(), S0._replace(p=np.array([0.2, 0, 1])), t_final=0.01, dt=0.001, record_every=1,
                    backend=tt.Backend.JAX)   # an XLA program in PROGRAMS
        assert len(C.PROGRAMS) >= 1
        tt.clear_caches()
        assert mine == {} and len(C.PROGRAMS) == 0
    finally:
        C.unregister(mine.clear)
    with pytest.raises(TypeError, match="callable"):
        C.register("not a function")

"""The rotor-level plant (issue 24): RotorPy's Multirotor equations in JAX, checked against
RotorPy itself (its state derivative at random states, commands and wind; a 10 s flight under
one command sequence), its parameters' validation, and the closed loop of the RotorPy
adapter's controller on it. Numbers: docs/rotors.md."""

import copy
import functools
import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from thrusttrack import so3
from thrusttrack.errors import ParameterError
from thrusttrack.rotors import RotorParams, RotorState, rotor_derivative, rotor_rk4

HAVE_ROTORPY = importlib.util.find_spec("rotorpy") is not None
needs_rotorpy = pytest.mark.skipif(not HAVE_ROTORPY, reason="RotorPy is not installed (pip install thrusttrack[rotorpy])")

if HAVE_ROTORPY:
    from rotorpy.vehicles.crazyflie_params import quad_params as CF
    from rotorpy.vehicles.hummingbird_params import quad_params as HB
    from rotorpy.vehicles.multirotor import Multirotor

    # every aerodynamic term on: the hummingbird with a flapping moment and unequal parasitic drag
    HB_ALL = dict(HB, k_flap=2.0e-5, c_Dx=0.4e-2, c_Dy=0.6e-2, c_Dz=1.1e-2)
    VEHICLES = {"crazyflie": CF, "hummingbird": HB, "hummingbird+flap": HB_ALL}
else:
    VEHICLES = {}

deriv = jax.jit(rotor_derivative)
rk4 = jax.jit(rotor_rk4)


def _random_case(rng, qp):
    lo, hi = qp["rotor_speed_min"], qp["rotor_speed_max"]
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return {"x": rng.normal(size=3), "v": 3.0 * rng.normal(size=3), "q": q, "w": 4.0 * rng.normal(size=3),
            "wind": 3.0 * rng.normal(size=3), "rotor_speeds": rng.uniform(lo, hi, 4)}, \
        rng.uniform(lo - 0.2 * hi, 1.2 * hi, 4)       # commands also outside the range (clipped)


@needs_rotorpy
@pytest.mark.parametrize("name", list(VEHICLES))
def test_derivative_agrees_with_rotorpy_statedot(name):
    """ṡ at 50 random states, rotor speed commands (in and out of range) and winds: every
    component within 1e-9 of RotorPy's, relative to the component's scale (Ṙ against the
    derivative of RotorPy's quaternion, R(q)'s exact directional derivative along q̇)."""
    qp = VEHICLES[name]
    veh = Multirotor(qp, control_abstraction="cmd_motor_speeds")
    rp = RotorParams.from_rotorpy(qp)
    rng = np.random.default_rng(24)
    for _ in range(50):
        st, cmd = _random_case(rng, qp)
        ref = veh.statedot(copy.deepcopy(st), {"cmd_motor_speeds": cmd}, 0.01)
        s = Multirotor._pack_state(st)
        full = veh._s_dot_fn(0.0, s, np.clip(cmd, qp["rotor_speed_min"], qp["rotor_speed_max"]))
        R = so3.from_quaternion(st["q"], order="xyzw")
        got = deriv(rp, RotorState(jnp.asarray(st["x"]), jnp.asarray(st["v"]), R, jnp.asarray(st["w"]),
                                   jnp.asarray(st["rotor_speeds"])), jnp.asarray(cmd), jnp.asarray(st["wind"]))
        _, Rdot = jax.jvp(lambda q: so3.from_quaternion(q, order="xyzw"), (jnp.asarray(st["q"]),),
                          (jnp.asarray(full[6:10]),))
        pairs = [(got.p, full[0:3]), (got.v, ref["vdot"]), (got.v, full[3:6]), (got.w, ref["wdot"]),
                 (got.w, full[10:13]), (got.speeds, full[16:20]), (got.R, Rdot)]
        for a, b in pairs:
            a, b = np.asarray(a), np.asarray(b)
            assert np.max(np.abs(a - b)) <= 1e-9 * max(np.max(np.abs(b)), 1e-12), (name, a, b)


@needs_rotorpy
@pytest.mark.parametrize("name", ["crazyflie", "hummingbird"])
def test_ten_second_flight_agrees_with_rotorpy(name):
    """10 s under one sequence of rotor speed commands held 10 ms each (hover plus
    differential sines and seeded steps) and a constant wind: RK4 at 0.5 ms against RotorPy's
    own ``Multirotor.step`` with solve_ivp DOP853 at rtol = atol = 1e-10 (its quaternion
    renormalised per step, as RotorPy does): positions within 1e-6 m throughout."""
    qp = VEHICLES[name]
    rp = RotorParams.from_rotorpy(qp)
    veh = Multirotor(qp, control_abstraction="cmd_motor_speeds",
                     integrator_kwargs={"method": "DOP853", "rtol": 1e-10, "atol": 1e-10})
    hover = np.sqrt(qp["mass"] * 9.81 / (4 * qp["k_eta"]))
    rng = np.random.default_rng(5)
    wind = np.array([1.0, -0.5, 0.2])
    period, n_sub = 0.01, 20
    st = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": wind, "rotor_speeds": np.full(4, hover)}
    s = RotorState(jnp.zeros(3), jnp.zeros(3), jnp.eye(3), jnp.zeros(3), jnp.full(4, hover))
    pattern = np.array([1.0, -1.0, 1.0, -1.0])
    worst = 0.0
    for k in range(1000):
        t = k * period
        cmd = hover * (1.0 + 0.01 * np.sin(2 * np.pi * 0.5 * t) + 0.004 * np.sin(2 * np.pi * 0.3 * t) * pattern
                       + 0.002 * np.sin(2 * np.pi * 0.7 * t + np.arange(4)) + 0.002 * rng.normal(size=4))
        st = veh.step(st, {"cmd_motor_speeds": cmd}, period)
        st["wind"] = wind
        for _ in range(n_sub):
            s = rk4(rp, s, jnp.asarray(cmd), jnp.asarray(wind), period / n_sub)
        worst = max(worst, float(np.max(np.abs(np.asarray(s.p) - st["x"]))))
    travel = float(np.linalg.norm(st["x"]))
    assert travel > 0.5, travel                 # it flew somewhere: the comparison means something
    assert worst <= 1e-6, (worst, travel)


def test_rotor_params_validation_names_the_field():
    good = dict(mass=0.5, inertia=np.diag([3e-3, 3e-3, 6e-3]), rotor_pos=0.17 * np.array(
        [[1, 1, 0], [1, -1, 0], [-1, -1, 0], [-1, 1, 0]]) / np.sqrt(2), rotor_dir=[1, -1, 1, -1], k_eta=5e-6, k_m=1e-7,
        tau_m=0.005, speed_min=0.0, speed_max=1500.0)
    RotorParams(**good)
    for field, value, msg in [("mass", -1.0, "rotors.mass"), ("tau_m", 0.0, "rotors.tau_m"),
                              ("rotor_dir", [1, -1, 2, -1], "rotors.rotor_dir"),
                              ("inertia", np.diag([1.0, -1.0, 1.0]), "rotors.inertia"),
                              ("rotor_pos", np.zeros((4, 2)), "rotors.rotor_pos"),
                              ("speed_min", 2000.0, "rotors.speed_min"), ("c_d", [0.0, -1.0, 0.0], "rotors.c_d")]:
        with pytest.raises(ParameterError, match=msg.replace(".", r"\.")):
            RotorParams(**dict(good, **{field: value}))
    with pytest.raises(ParameterError, match="rotors.params"):
        RotorParams.from_rotorpy("crazyfly")


# -- the closed loop -----------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _cf_controller():
    """RotorPyController for RotorPy's Crazyflie at 100 Hz, JAX (its design takes a while: shared)."""
    from thrusttrack.integrations.rotorpy import RotorPyController
    return RotorPyController(CF, backend="jax", sample_rate=100.0)


def _circle():
    import thrusttrack as tt
    return tt.trajectories.Circle(radius=0.5, period=6.0, center=(0.0, 0.0, 1.0))


@needs_rotorpy
def test_closed_loop_agrees_with_rotorpy_environment_flight():
    """RotorPyController (JAX) in RotorPy's Environment and Multirotor (Crazyflie, 100 Hz,
    constant wind; solve_ivp DOP853 at rtol = atol = 1e-10) against the same controller's
    rotor_control() in simulate_rotors (RK4 at 0.5 ms): the two integrate the same equations
    under the same controller, so they differ by the integrators' errors only, and those
    (RK4's ~h⁴ with τ_m = 72 ms, DOP853's tolerance) are far below 1e-8 m; measured 6e-13 m."""
    import warnings

    import thrusttrack as tt
    from rotorpy.environments import Environment
    from rotorpy.wind.default_winds import ConstantWind
    from thrusttrack.integrations.rotorpy import RotorPyTrajectory, initial_state
    from thrusttrack.rotors.loop import RotorPlant, simulate_rotors

    ctrl = _cf_controller()
    traj = _circle()
    s0 = tt.State([0.1, 0.0, 0.8], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])
    wind = np.array([0.5, -0.3, 0.0])
    res = simulate_rotors(ctrl.rotor_control(), traj, RotorPlant(RotorParams.from_rotorpy(CF), wind=wind), s0,
                          t_final=1.0, dt=0.01 / 20)
    veh = Multirotor(CF, initial_state=initial_state(s0, CF), control_abstraction="cmd_motor_speeds",
                     integrator_kwargs={"method": "DOP853", "rtol": 1e-10, "atol": 1e-10})
    ctrl.reset()
    env = Environment(vehicle=veh, controller=ctrl, trajectory=RotorPyTrajectory(traj),
                      wind_profile=ConstantWind(*wind), sim_rate=100.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = env.run(t_final=1.0, terminate=False)
    x = np.asarray(ref["state"]["x"])
    n = res.p.shape[0]
    np.testing.assert_allclose(np.asarray(ref["time"])[:n], res.t, rtol=0, atol=1e-12)
    assert np.max(np.linalg.norm(res.p - res.p_d, axis=1)) > 0.2      # it flew from off the path
    assert np.max(np.abs(x[:n] - res.p)) <= 1e-8
    np.testing.assert_allclose(np.asarray(ref["control"]["cmd_motor_speeds"])[:n], res.meta["rotor_cmd"], rtol=0, atol=1e-5)


def test_mocap_noise_has_rotorpy_statistics():
    """measure(): per-axis standard deviations √(rate/2)·density (RotorPy's MotionCapture
    scaling) within 5 % over 4000 samples, the attitude's as the rotation vector of Rᵀ R_m,
    uncorrelated from one sample to the next, and the same from RotorPy's own MotionCapture."""
    from thrusttrack.body import State
    from thrusttrack.rotors.noise import MocapNoise, key_of, measure

    dens = dict(pos=[1e-3, 2e-3, 3e-3], vel=0.01, att=[2e-3, 1e-3, 5e-4], rate=4e-3)
    noise = MocapNoise(**dens)
    rate = 200.0
    R0 = so3.exp(jnp.array([0.3, -0.2, 0.5]))
    st = State(jnp.array([1.0, 2.0, 3.0]), jnp.array([0.5, 0.0, -0.5]), R0, jnp.array([0.1, 0.2, 0.3]))
    m = jax.vmap(lambda j: measure(noise, jnp.asarray(key_of(7)), j, rate, st))(jnp.arange(4000))
    dphi = np.asarray(jax.vmap(lambda R: so3.log(R0.T @ R))(m.R))
    scale = np.sqrt(rate / 2)
    devs = {"pos": np.asarray(m.p - st.p), "vel": np.asarray(m.v - st.v), "att": dphi, "rate": np.asarray(m.w - st.w)}
    for k, d in devs.items():
        want = scale * np.broadcast_to(np.asarray(dens[k], dtype=float), (3,))
        np.testing.assert_allclose(d.std(axis=0), want, rtol=0.05, err_msg=k)
        lag1 = [np.corrcoef(d[:-1, i], d[1:, i])[0, 1] for i in range(3)]
        assert np.max(np.abs(lag1)) < 0.06, (k, lag1)
    if HAVE_ROTORPY:
        from rotorpy.sensors.external_mocap import MotionCapture
        np.random.seed(3)
        mc = MotionCapture(rate, {"pos_noise_density": np.asarray(dens["pos"]), "vel_noise_density": np.full(3, 0.01),
                                  "att_noise_density": np.asarray(dens["att"]), "rate_noise_density": np.full(3, 4e-3),
                                  "vel_artifact_max": 0, "vel_artifact_prob": 0, "rate_artifact_max": 0,
                                  "rate_artifact_prob": 0})
        st_rp = {"x": np.asarray(st.p), "v": np.asarray(st.v), "q": so3.to_quaternion(np.asarray(R0), order="xyzw"),
                 "w": np.asarray(st.w)}
        xs = np.array([mc.measurement(st_rp, with_noise=True)["x"] for _ in range(4000)])
        np.testing.assert_allclose(xs.std(axis=0), scale * np.asarray(dens["pos"]), rtol=0.05)


@needs_rotorpy
def test_batch_noise_is_seeded_per_case_and_matches_one_run():
    """simulate_rotors_batch with mocap noise, seeds (4, 9, 4): cases 0 and 2 fly alike, case 1
    differently, and case 1 is simulate_rotors(seed=9)'s flight. Densities a tenth of RotorPy's
    position/velocity defaults: at RotorPy's defaults this controller saturates its rotors at
    ~40 % of the samples (docs/rotors.md) and the flights' sensitivity amplifies the last-bit
    differences between XLA's batch lanes; here they stay at rounding (1e-9 m). On XLA
    (Backend.JAX): the default C path's seeding is tests/test_rotors_c.py's (the same seeds, C vs
    XLA and the C batch against one-vehicle C runs), at no second C build of this size."""
    import thrusttrack as tt
    from thrusttrack.rotors.loop import RotorPlant, simulate_rotors, simulate_rotors_batch
    from thrusttrack.rotors.noise import MocapNoise

    ctrl = _cf_controller().rotor_control()
    plant = RotorPlant(RotorParams.from_rotorpy(CF), noise=MocapNoise(pos=5e-5, vel=5e-4))
    traj = tt.trajectories.Hover([0.0, 0.0, 1.0])
    s0 = tt.State([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])
    out, alive, _, _, _ = simulate_rotors_batch(ctrl, traj, plant, [s0] * 3, t_final=1.0, seeds=[4, 9, 4],
                                                summary_only=False, backend=tt.Backend.JAX)
    assert alive.all()
    p = out["p"]
    np.testing.assert_allclose(p[0], p[2], rtol=0, atol=1e-9)
    assert np.max(np.abs(p[0] - p[1])) > 1e-5
    one = simulate_rotors(ctrl, traj, plant, s0, t_final=1.0, seed=9, backend=tt.Backend.JAX)
    np.testing.assert_allclose(one.p, p[1], rtol=0, atol=1e-9)
    assert one.meta["rotor_saturation"] == 0.0
    np.testing.assert_array_equal(out["summary"]["status"], [0, 0, 0])

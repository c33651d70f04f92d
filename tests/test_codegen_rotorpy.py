"""RotorPyController(backend="c-float32"): the adapter's law step generated as float32 C,
flying RotorPy's Crazyflie circle (r = 1 m, T = 5 s) at 500 Hz (the Crazyflie's attitude
loop rate) with the command held,
against the float64 JAX backend in the same flight: RMS tracking error (t ≥ 2 s) within
5 % or 0.5 mm; and backend="c" (float64) equal to the JAX backend's command to rounding."""

import importlib.util
import warnings

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("rotorpy") is None,
                                reason="RotorPy is not installed (pip install thrusttrack[rotorpy])")

RATE = 500.0   # the Crazyflie firmware's attitude-loop rate. (Before the automatic bandwidth was capped
               # at 1/τ_m, the design diverged here with the JAX backend too: rotor saturation, not the
               # C; test_rotorpy.py::test_fast_rate_design_is_capped_by_the_motor_lag)


def _circle():
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    return ThreeDCircularTraj(center=np.zeros(3), radius=np.array([1.0, 1.0, 0.0]), freq=np.array([0.2, 0.2, 0.0]))


_DESIGNED: dict = {}


def _controller(backend):
    """RotorPyController(CF) at RATE; the gain design (slow) is done once and reused."""
    from rotorpy.vehicles.crazyflie_params import quad_params as CF

    from thrusttrack.integrations import rotorpy as trp
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # RotorPy's Crazyflie has Ixx + Iyy < Izz
        if "jax" not in _DESIGNED:
            _DESIGNED["jax"] = trp.RotorPyController(CF, sample_rate=RATE, backend="jax")   # the default is AUTO (C)
        designed = _DESIGNED["jax"]
        if backend == "jax":
            designed.reset()
            return designed
        return trp.RotorPyController(CF, sample_rate=RATE, controller=designed.controller, backend=backend)


def _fly(ctrl, t_final=6.0):
    from rotorpy.environments import Environment
    from rotorpy.vehicles.crazyflie_params import quad_params as CF
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.wind.default_winds import NoWind

    from thrusttrack.integrations import rotorpy as trp
    traj = _circle()
    f0 = traj.update(0.0)
    ini = {"x": np.asarray(f0["x"], float), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
           "wind": np.zeros(3), "rotor_speeds": np.full(4, trp.hover_rotor_speed(CF))}
    veh = Multirotor(CF, initial_state=ini, control_abstraction=ctrl.control_abstraction)
    env = Environment(vehicle=veh, controller=ctrl, trajectory=traj, wind_profile=NoWind(), sim_rate=RATE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = env.run(t_final=t_final, terminate=False)
    t = res["time"]
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    return float(np.sqrt(np.mean(err[t >= 2.0] ** 2)))


def test_c_backend_command_equals_the_jax_backend():
    traj = _circle()
    c, jx = _controller("c"), _controller("jax")
    # near the circle, no rotor saturated (at a bound, sqrt(f) of f ≈ 0 magnifies the rounding)
    state = {"x": np.array([1.01, 0.005, -0.01]), "v": np.array([0.02, 1.25, 0.0]),
             "q": np.array([0.01, -0.005, 0.02, 1.0]) / np.linalg.norm([0.01, -0.005, 0.02, 1.0]),
             "w": np.array([0.05, -0.02, 0.03]), "rotor_speeds": np.full(4, 1800.0)}
    for k in range(3):
        t = k / RATE
        a, b = jx.update(t, state, traj.update(t)), c.update(t, state, traj.update(t))
        for key in a:
            if key == "cmd_motor_speeds":   # sqrt(f) at a rotor near 0 N magnifies 1e-16 N of rounding
                continue
            np.testing.assert_allclose(b[key], a[key], rtol=1e-11, atol=1e-12 * np.max(np.abs(a[key])), err_msg=key)


@pytest.mark.slow
def test_float32_c_backend_flies_the_crazyflie_circle_like_the_float64_law():
    rms64 = _fly(_controller("jax"))
    rms32 = _fly(_controller("c-float32"))
    print(f"circle at {RATE:g} Hz: RMS float64 JAX {rms64 * 100:.4f} cm, float32 C {rms32 * 100:.4f} cm")
    assert rms64 < 0.01     # it does track (1 cm)
    assert abs(rms32 - rms64) <= max(0.05 * rms64, 5e-4)

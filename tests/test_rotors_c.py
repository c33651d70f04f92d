"""The rotor plant's closed loop on the generated C back end (thrusttrack.rotors.c_run):
simulate_rotors and simulate_rotors_batch under Backend.C agree with Backend.JAX (XLA) to
rounding, the C batch is N one-vehicle C runs bit for bit, and Backend.AUTO falls back to
XLA with the reason (Backend.C refuses with it).

Not bit-identical to XLA: the C calls libm's sqrt/sin/cos/atan2/pow where XLA uses its own
polynomial approximations of the transcendental functions (last-bit differences), and the
closed loop carries those differences along; measured ≤ 1.4e-14 of each quantity's size over
1 s. The bound is 1e-11 of the quantity's largest magnitude.

The substep is 2.5 ms (4 RK4 substeps per 100 Hz sample, not the default 20): the same
program with a shorter unrolled substep loop, so that the C compiles in seconds.
"""

import functools
import warnings

import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack import backend as backend_mod
from thrusttrack.errors import ParameterError

rotorpy = pytest.importorskip("rotorpy", reason="the controller's design is RotorPyController's (thrusttrack[rotorpy])")
from rotorpy.vehicles.crazyflie_params import quad_params as CF  # noqa: E402

from thrusttrack.rotors import MocapNoise, RotorParams  # noqa: E402
from thrusttrack.rotors.loop import RotorPlant, simulate_rotors, simulate_rotors_batch  # noqa: E402

DT = 0.01 / 4
REL = 1e-11
NOISE = MocapNoise(pos=5e-5, vel=5e-4)   # a tenth of RotorPy's: no saturation, rounding stays rounding
SERIES = ("p", "v", "R", "w", "u", "torque")


@functools.lru_cache(maxsize=1)
def _control():
    from thrusttrack.integrations.rotorpy import RotorPyController
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return RotorPyController(CF, backend="jax", sample_rate=100.0).rotor_control()


def _traj():
    return tt.trajectories.Circle(radius=0.5, period=6.0, center=(0.0, 0.0, 1.0))


def _s0(dx=0.0):
    return tt.State([0.1 + dx, 0.0, 0.8], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])


def _close(c, x, what):
    c, x = np.asarray(c), np.asarray(x)
    assert c.shape == x.shape, what
    scale = max(float(np.max(np.abs(x))), 1e-300)
    err = float(np.max(np.abs(c - x)))
    assert err <= REL * scale, f"{what}: C − XLA = {err:.3g}, {err / scale:.3g} of its size"


@pytest.mark.parametrize("noise", [None, NOISE], ids=["exact", "mocap-noise"])
def test_one_flight_c_agrees_with_xla(noise):
    """One flight off the circle in a wind, 1 s: the C and XLA runs agree to 1e-11 of each
    series' size (positions, attitude, rates, rotor speeds and commands), and say which ran."""
    plant = RotorPlant(RotorParams.from_rotorpy(CF), wind=[0.5, -0.3, 0.1], noise=noise)
    kw = dict(t_final=1.0, dt=DT, seed=7)
    c = simulate_rotors(_control(), _traj(), plant, _s0(), backend=tt.Backend.C, **kw)
    x = simulate_rotors(_control(), _traj(), plant, _s0(), backend=tt.Backend.JAX, **kw)
    assert (c.backend, x.backend) == ("c", "jax")
    assert c.status == x.status == tt.Status.OK
    assert np.max(np.linalg.norm(x.p - x.p_d, axis=1)) > 0.2     # it flew from off the path
    np.testing.assert_array_equal(c.t, x.t)
    for k in SERIES:
        _close(getattr(c, k), getattr(x, k), k)
    for k in ("rotor_speeds", "rotor_cmd"):
        _close(c.meta[k], x.meta[k], k)
    assert c.meta["rotor_saturation"] == x.meta["rotor_saturation"]
    if noise is not None:   # the noise came through: the noisy flight differs from the exact one
        exact = simulate_rotors(_control(), _traj(), RotorPlant(plant.params, wind=plant.wind), _s0(),
                                backend=tt.Backend.C, **kw)
        assert np.max(np.abs(exact.meta["rotor_cmd"] - c.meta["rotor_cmd"])) > 1.0


@pytest.mark.parametrize("noise", [None, NOISE], ids=["exact", "mocap-noise"])
def test_batch_c_agrees_with_xla_and_is_one_vehicle_c_runs(noise):
    """Three cases (seeds 4, 9, 4; with noise: one plant per case, winds differing; without:
    one shared plant): the C batch's records and summary agree with the XLA batch's to 1e-11,
    and each case's records are the one-vehicle C run's (its seed, its plant) bit for bit."""
    params = RotorParams.from_rotorpy(CF)
    if noise is None:
        plants = RotorPlant(params, wind=[0.3, 0.0, 0.0])
        plist = [plants] * 3
    else:
        plist = [RotorPlant(params, wind=[0.1 * i, -0.2, 0.0], noise=noise) for i in range(3)]
        plants = plist
    states = [_s0(0.0), _s0(0.05), _s0(-0.1)]
    seeds = [4, 9, 4]
    kw = dict(t_final=1.0, dt=DT, seeds=seeds, summary_only=False)
    out_c, alive_c, _, _, _ = simulate_rotors_batch(_control(), _traj(), plants, states, backend=tt.Backend.C, **kw)
    out_x, alive_x, _, _, _ = simulate_rotors_batch(_control(), _traj(), plants, states, backend=tt.Backend.JAX, **kw)
    assert alive_c.all() and alive_x.all()
    for k in ("p", "v", "R", "w", "rotor_speeds", "rotor_cmd"):
        _close(out_c[k], out_x[k], k)
    np.testing.assert_array_equal(out_c["summary"]["status"], out_x["summary"]["status"])
    for k in ("final_position_error_m", "rms_position_error_m", "max_position_error_m", "peak_thrust_N"):
        _close(out_c["summary"][k], out_x["summary"][k], k)
    for i in range(3):
        one = simulate_rotors(_control(), _traj(), plist[i], states[i], t_final=1.0, dt=DT, seed=seeds[i],
                              backend=tt.Backend.C)
        for k in ("p", "v", "R", "w"):
            np.testing.assert_array_equal(out_c[k][i], getattr(one, k), err_msg=f"case {i}, {k}")
        np.testing.assert_array_equal(out_c["rotor_cmd"][i], one.meta["rotor_cmd"], err_msg=f"case {i}")
    if noise is not None:   # seeded per case: cases 0 and 2 differ only by their start, case 1 by its seed too
        assert np.max(np.abs(out_c["rotor_cmd"][0] - out_c["rotor_cmd"][1])) > 1.0


@pytest.fixture
def no_compiler(monkeypatch):
    """No C compiler (and no C loop built before in the process, every warning shown)."""
    from thrusttrack.simulate import c_batch, c_loop
    monkeypatch.setattr(backend_mod, "_WARNED", set())
    monkeypatch.setattr(c_loop, "_LOOPS", {})
    monkeypatch.setattr(c_batch, "_LOOPS", {})
    monkeypatch.setenv("CC", "/nonexistent/thrusttrack-no-cc")


def test_auto_falls_back_to_xla_with_the_reason_and_c_refuses(no_compiler):
    """Without a C compiler: AUTO runs XLA (SimResult.backend "jax") after a BackendWarning
    naming the call and the reason, giving XLA's numbers; Backend.C is a ParameterError on
    ``backend`` with the same reason; Backend.C_FLOAT32 is refused (float64 only)."""
    plant = RotorPlant(RotorParams.from_rotorpy(CF))
    kw = dict(t_final=0.05, dt=DT)
    with pytest.warns(tt.BackendWarning, match=r"simulate_rotors: Backend.AUTO runs JAX .* no C compiler was found"):
        auto = simulate_rotors(_control(), _traj(), plant, _s0(), **kw)
    assert auto.backend == "jax"
    xla = simulate_rotors(_control(), _traj(), plant, _s0(), backend="jax", **kw)
    np.testing.assert_array_equal(auto.p, xla.p)
    with pytest.raises(ParameterError, match=r"backend.*cannot run simulate_rotors: no C compiler was found"):
        simulate_rotors(_control(), _traj(), plant, _s0(), backend=tt.Backend.C, **kw)
    with pytest.raises(ParameterError, match=r"backend.*float64"):
        simulate_rotors(_control(), _traj(), plant, _s0(), backend=tt.Backend.C_FLOAT32, **kw)
    with pytest.warns(tt.BackendWarning, match=r"simulate_rotors_batch: Backend.AUTO runs JAX .* no C compiler"):
        simulate_rotors_batch(_control(), _traj(), plant, [_s0()] * 2, **kw)
    with pytest.raises(ParameterError, match=r"cannot run simulate_rotors_batch: no C compiler was found"):
        simulate_rotors_batch(_control(), _traj(), plant, [_s0()] * 2, backend=tt.Backend.C, **kw)
    with pytest.raises(ParameterError, match=r"backend.*must be one of"):
        simulate_rotors(_control(), _traj(), plant, _s0(), backend="fortran", **kw)

"""The rotor plant from scenario files and the CLI (issue 24): the [plant.rotors] and
[plant.mocap_noise] keys (each bad value refused naming the key; at the CLI one line, exit
2, nothing written), `thrusttrack run crazyflie-rotors` against a direct simulate_rotors
call, and a small `thrusttrack sweep` whose cases have their own noise seeds.
Numbers: docs/rotors.md."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest

from thrusttrack import cli
from thrusttrack.scenarios import ScenarioError, builtin_text, load, loads

HAVE_ROTORPY = importlib.util.find_spec("rotorpy") is not None
needs_rotorpy = pytest.mark.skipif(not HAVE_ROTORPY, reason="RotorPy is not installed (pip install thrusttrack[rotorpy])")

TEXT = builtin_text("crazyflie-rotors")
SHORT = ["simulation.t_final=1.0"]      # the tests' horizon (the compile, not the horizon, is their cost)

# the Crazyflie of rotorpy.vehicles.crazyflie_params, key by key (no RotorPy needed)
EXPLICIT = ("plant.rotors={mass = 0.03, inertia = [1.43e-05, 1.43e-05, 2.89e-05], "
            "rotor_pos = [[0.030405591590739998, 0.030405591590739998, 0.0], [0.030405591590739998, -0.030405591590739998, 0.0], "
            "[-0.030405591590739998, -0.030405591590739998, 0.0], [-0.030405591590739998, 0.030405591590739998, 0.0]], rotor_dir = [1, -1, 1, -1], "
            "k_eta = 2.3e-08, k_m = 7.8e-10, k_d = 1.02506e-06, k_z = 7.553e-07, tau_m = 0.072, "
            "speed_min = 0.0, speed_max = 2500.0}")

# (override, the key the error names, a piece of its message): refused by the schema (no JAX, no RotorPy)
BAD = [
    ('plant.rotors.params="bebop"', "plant.rotors.params", 'must be one of "crazyflie", "crazyfliebrushless", '
                                                           '"hummingbird"'),
    ("plant.rotors.sample_rate=0", "plant.rotors.sample_rate", "must be a finite number > 0 (Hz)"),
    ("plant.rotors.sample_rate=300", "simulation.dt", "must be a whole number ≥ 1 of steps dt"),
    ("plant.rotors.lag_compensation=1", "plant.rotors.lag_compensation", "must be true or false"),
    ("plant.rotors.wind=[1, 2]", "plant.rotors.wind", "must be a list of 3 numbers (m/s)"),
    ("plant.rotors.k_eta=-1", "plant.rotors.k_eta", "must be a finite number > 0"),
    ("plant.rotors.tau_m=0", "plant.rotors.tau_m", "must be a finite number > 0 (s)"),
    ("plant.rotors.speed_min=3000", None, None),   # with params: RotorParams at build (below)
    ("plant.rotors.masss=1", "plant.rotors.masss", "unknown key (did you mean `plant.rotors.mass`?)"),
    ("plant.mocap_noise.pos=-1", "plant.mocap_noise.pos", "must be a number or a list of 3 numbers, each ≥ 0"),
    ("plant.mocap_noise.seed=4294967296", "plant.mocap_noise.seed", "must be an integer in [0, 2**32)"),
    ('plant.mocap_noise.enabled="yes"', "plant.mocap_noise.enabled", "must be true or false"),
    ("plant.mass=0.03", "plant.mass", "cannot be given with [plant.rotors]"),
    ("limits.thrust_max=1.0", "limits", "the rotor plant's limits are its rotor speed range"),
    ("governor.sigma_max=1.0", "governor", "the guaranteed mode certifies the rigid-body plant's [limits]"),
    ("disturbance.constant.force=[0.0, 0.0, 0.0]", "disturbance", "takes a constant wind (plant.rotors.wind)"),
    ("simulation.control_rate=500.0", "simulation.control_rate", "must be absent or equal plant.rotors.sample_rate"),
    ("vehicle.thrust_axis=[1.0, 0.0, 0.0]", "vehicle.thrust_axis", "must be [0, 0, 1] with [plant.rotors]"),
    ("forces.gravity=9.8", "forces.gravity", "must be 9.81 m/s² with [plant.rotors]"),
    ("plant.rotors={sample_rate = 100.0}", "plant.rotors.mass", "is required without plant.rotors.params"),
    (EXPLICIT.replace("rotor_dir = [1, -1, 1, -1]", "rotor_dir = [1, -1, 1, 2]"), "plant.rotors.rotor_dir",
     "must hold +1 or -1 per rotor"),
    (EXPLICIT.replace("rotor_dir = [1, -1, 1, -1]", "rotor_dir = [1, -1, 1]"), "plant.rotors.rotor_dir",
     "must have one entry per row of plant.rotors.rotor_pos (4)"),
    (EXPLICIT.replace("speed_min = 0.0", "speed_min = 2500.0"), "plant.rotors.speed_min",
     "must be < plant.rotors.speed_max = 2500 rad/s"),
    ("vehicle.mass=0.031", None, None),            # against params: at build (below)
]


@pytest.mark.parametrize("override,key,message", [b for b in BAD if b[1] is not None], ids=lambda x: str(x)[:40])
def test_bad_rotor_key_names_the_key(override, key, message):
    with pytest.raises(ScenarioError) as err:
        loads(TEXT, name="crazyflie-rotors", source="crazyflie-rotors.toml", overrides=[override], build=False)
    assert err.value.field == key, str(err.value)
    assert message in str(err.value), str(err.value)
    assert str(err.value).startswith(f"crazyflie-rotors.toml (--set {override}): {key}: ")


def test_mocap_noise_needs_the_rotor_plant():
    with pytest.raises(ScenarioError, match=r"plant\.mocap_noise: needs \[plant\.rotors\]"):
        load("quadrotor", ["plant.mocap_noise.enabled=true"], build=False)


# refused when the objects are built (RotorPy's values are known only then)
BUILD_BAD = [
    ("vehicle.mass=0.031", "vehicle.mass", "must equal the rotor vehicle's mass = 0.03 (plant.rotors.params"),
    ("vehicle.inertia=[1.4e-05, 1.43e-05, 2.89e-05]", "vehicle.inertia",
     "must equal the rotor vehicle's inertia = [1.43e-05, 1.43e-05, 2.89e-05]"),
    ("plant.rotors.speed_min=3000.0", "plant.rotors.speed_min", "must be < speed_max = 2500 rad/s"),
    (EXPLICIT.replace("[-0.030405591590739998, 0.030405591590739998, 0.0]], rotor_dir = [1, -1, 1, -1]", "[-0.030405591590739998, 0.030405591590739998, 0.0], "
                      "[0.0, 0.04, 0.0]], rotor_dir = [1, -1, 1, -1, 1]"),
     "plant.rotors.rotor_pos", "the mixer supports 4 rotors"),
]


@pytest.mark.parametrize("override,key,message", BUILD_BAD, ids=lambda x: str(x)[:40])
def test_bad_rotor_values_at_build_name_the_key(override, key, message):
    if not HAVE_ROTORPY and not override.startswith("plant.rotors={"):
        pytest.skip("RotorPy is not installed (the built-in's params = \"crazyflie\")")
    with pytest.raises(ScenarioError) as err:
        loads(TEXT, name="crazyflie-rotors", source="crazyflie-rotors.toml", overrides=[override], build=True)
    assert err.value.field == key, str(err.value)
    assert message in str(err.value), str(err.value)


def test_rotorpy_vehicle_without_rotorpy_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rotorpy", None)            # as if it were not installed
    monkeypatch.setitem(sys.modules, "rotorpy.vehicles", None)
    monkeypatch.setitem(sys.modules, "rotorpy.vehicles.crazyflie_params", None)
    with pytest.raises(ScenarioError) as err:
        loads(TEXT, name="crazyflie-rotors", source="crazyflie-rotors.toml", build=True)
    assert err.value.field == "plant.rotors.params"
    assert "RotorPy is not installed (pip install thrusttrack[rotorpy]); give the parameters explicitly" in str(err.value)


def test_explicit_vehicle_builds_without_rotorpy_and_is_rotorpys_crazyflie(monkeypatch):
    """The key-by-key Crazyflie builds with RotorPy absent (the scenario's controller and the
    adapter's step are in the core), and its plant and controller constants are those of
    params = "crazyflie" to the bit."""
    import jax

    with monkeypatch.context() as m:
        m.setitem(sys.modules, "rotorpy", None)
        m.setitem(sys.modules, "rotorpy.vehicles", None)
        explicit = loads(TEXT, name="x", overrides=[EXPLICIT], build=True).setup
    if not HAVE_ROTORPY:
        return
    named = load("crazyflie-rotors").build()
    for a, b in ((explicit.plant.params, named.plant.params), (explicit.rotors.control.consts, named.rotors.control.consts)):
        la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
        assert len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb))


@needs_rotorpy
def test_builtin_is_rotorpy_controllers_design_and_constants():
    """crazyflie-rotors' gains are RotorPyController(crazyflie_params, sample_rate=100)'s design,
    its known drag the adapter's, and its controller step's constants the adapter's, bit for bit."""
    import warnings

    import jax
    from rotorpy.vehicles.crazyflie_params import quad_params as CF

    from thrusttrack.integrations.rotorpy import RotorPyController, known_forces

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rpc = RotorPyController(CF, sample_rate=100.0, backend="jax")
    cfg = load("crazyflie-rotors", build=False).config
    g, ctl = rpc.design.gains(), cfg["controller"]
    assert ctl["kp"] == float(g["kp"][0]) and ctl["kd"] == float(g["kd"][0])
    assert (ctl["k1"], ctl["k2"]) == (float(g["k1"]), float(g["k2"]))
    assert ctl["Q"] == [float(x) for x in np.diag(np.asarray(g["Q"]))]
    assert ctl["observer"]["gain"] == 2.0 * rpc.design.bandwidth
    assert cfg["forces"]["linear_drag"] == [float(x) for x in known_forces(CF)[1].c]
    setup = load("crazyflie-rotors").build()
    mine, theirs = setup.rotors.control, rpc.rotor_control()
    assert mine.layout == theirs.layout and mine.sample_rate == theirs.sample_rate
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(mine.consts), jax.tree.leaves(theirs.consts)))


def _run_cli(args, capsys):
    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.parametrize("override,key", [("plant.rotors.k_eta=-1", "plant.rotors.k_eta"),
                                          ("limits.thrust_max=1.0", "limits"),
                                          ("vehicle.mass=0.031", "vehicle.mass")])
def test_cli_bad_rotor_key_exit_2_one_line_nothing_written(tmp_path, capsys, override, key):
    if key == "vehicle.mass" and not HAVE_ROTORPY:
        pytest.skip("RotorPy is not installed")
    for cmd in (["run", "crazyflie-rotors"], ["sweep", "crazyflie-rotors", "--n", "4"]):
        out = tmp_path / cmd[0]
        rc, stdout, err = _run_cli(cmd + ["--set", override, "--out", str(out), "--quiet"], capsys)
        assert rc == 2, err
        lines = err.strip().splitlines()
        assert lines[-1].startswith(f"thrusttrack: error: crazyflie-rotors.toml (built-in) (--set {override}): {key}: ")
        assert "Traceback" not in err and stdout == ""
        assert not out.exists() or not any(out.rglob("*"))


def test_cli_refuses_what_the_rotor_plant_cannot_fly(tmp_path, capsys):
    rc, _, err = _run_cli(["sweep", "crazyflie-rotors", "--n", "4", "--disturbance", "0.1", "--out", str(tmp_path / "s")],
                          capsys)
    assert rc == 2 and "--disturbance: crazyflie-rotors.toml (built-in) has [plant.rotors]" in err
    assert not (tmp_path / "s").exists()
    rc, _, err = _run_cli(["run", "crazyflie-rotors", "--plant", "basilisk", "--out", str(tmp_path / "b")], capsys)
    assert rc == 2 and "--plant: basilisk flies the rigid-body plant" in err
    assert not (tmp_path / "b").exists()
    for cmd in ("compare", "codegen"):
        rc, _, err = _run_cli([cmd, "crazyflie-rotors", "--out", str(tmp_path / cmd)], capsys)
        assert rc == 2 and err.strip() == (f"thrusttrack: error: scenario: crazyflie-rotors.toml (built-in) has "
                                           f"[plant.rotors]: `thrusttrack {cmd}` works on the rigid-body plant (its "
                                           "[limits] and plant); run or sweep the rotor plant, or remove [plant.rotors] "
                                           "(got 'crazyflie-rotors')"), err
        assert not (tmp_path / cmd).exists()


@needs_rotorpy
def test_cli_run_is_simulate_rotors_of_the_same_objects(tmp_path, capsys):
    """`thrusttrack run crazyflie-rotors` (1 s) is bit for bit simulate_rotors on RotorPy's
    Crazyflie with RotorPy's default mocap noise (seed 0) and the scenario's controller: the
    same program in the same process, the same inputs. The rotor speeds and the mixer's
    saturation are in the outputs."""
    import thrusttrack as tt
    from thrusttrack.rotors import MocapNoise, RotorParams, RotorPlant, simulate_rotors

    out = tmp_path / "run"
    rc, _, err = _run_cli(["run", "crazyflie-rotors", "--set", SHORT[0], "--out", str(out), "--quiet"], capsys)
    assert rc == 0, err
    setup = load("crazyflie-rotors", SHORT).build()
    plant = RotorPlant(RotorParams.from_rotorpy("crazyflie"), wind=[0.0, 0.0, 0.0], noise=MocapNoise())
    s0 = tt.State([0.3, 0.0, 1.0], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])
    res = simulate_rotors(setup.rotors.control, setup.controller.trajectory, plant, s0, t_final=1.0, dt=0.0005, seed=0)
    with np.load(out / "timeseries.npz") as z:
        for k in ("t", "p", "v", "R", "w", "u", "torque"):
            np.testing.assert_array_equal(z[k], getattr(res, k), err_msg=k)
        np.testing.assert_array_equal(z["rotor_speeds"], res.meta["rotor_speeds"])
        np.testing.assert_array_equal(z["rotor_cmd"], res.meta["rotor_cmd"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == "rotors"
    assert summary["rotors"]["saturation_fraction"] == res.meta["rotor_saturation"] > 0.0   # the noise saturates it
    assert summary["final_position_error_m"] == res.summary()["final_position_error_m"]
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[-8:] == [f"rotor_speeds_{i} [rad/s]" for i in range(1, 5)] + [f"rotor_cmd_{i} [rad/s]" for i in range(1, 5)]
    from thrusttrack import runsize
    assert len(header) <= runsize.CSV_COLUMNS + 8        # the disk check's bound on the rotor plant (cli._ran)
    # the noise is what moves it: without, another flight
    quiet = simulate_rotors(setup.rotors.control, setup.controller.trajectory, RotorPlant(plant.params), s0, t_final=1.0,
                            dt=0.0005)
    assert np.max(np.abs(quiet.p - res.p)) > 1e-4


@needs_rotorpy
def test_cli_sweep_seeds_each_case_and_case_0_is_one_run(tmp_path, capsys):
    """A 4-case sweep: each case its own noise seed (and so its own noise: case 0 flown with
    case 1's seed is another flight), and case 0's row is simulate_rotors of case 0's state with
    its seed. Densities a tenth of RotorPy's position/velocity defaults, as
    test_rotors.py::test_batch_noise_is_seeded_per_case_and_matches_one_run: at the defaults the
    saturated mixer amplifies the last-bit differences between XLA's batch lanes and one run."""
    from thrusttrack.rotors import simulate_rotors
    from thrusttrack.sweep import SweepSpec, noise_seed, sample_case

    sets = SHORT + ["plant.mocap_noise.pos=5e-05", "plant.mocap_noise.vel=0.0005"]
    out = tmp_path / "sweep"
    args = ["sweep", "crazyflie-rotors", "--n", "4", "--seed", "3", "--position-error", "0.5", "--max-attitude-deg", "30",
            "--tol", "0.05", "--quiet"]
    for s in sets:
        args += ["--set", s]
    rc, _, err = _run_cli(args + ["--out", str(out)], capsys)
    assert rc == 0, err
    spec = SweepSpec(n=4, seed=3, position_error=0.5, max_attitude_deg=30.0, tol=0.05)
    with np.load(out / "results.npz") as z:
        rows = {k: z[k] for k in z.files}
    seeds = [noise_seed(spec, i) for i in range(4)]
    assert rows["noise_seed"].tolist() == seeds and len(set(seeds)) == 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rotors"]["saturation_fraction"]["count"] == 4
    scn = load("crazyflie-rotors", sets)
    setup = scn.build()
    s0, _ = sample_case(setup, spec, 0)
    fly = lambda seed: simulate_rotors(setup.rotors.control, setup.controller.trajectory, setup.plant, s0,  # noqa: E731
                                       t_final=1.0, dt=0.0005, seed=seed)
    one = fly(seeds[0])
    err0 = float(np.linalg.norm(one.p[-1] - one.p_d[-1]))
    assert abs(rows["final_error"][0] - err0) <= 1e-9, (rows["final_error"][0], err0)
    assert rows["rotor_saturation"][0] == one.meta["rotor_saturation"]
    other = fly(seeds[1])
    assert abs(float(np.linalg.norm(other.p[-1] - other.p_d[-1])) - err0) > 1e-6
    # the replay writes the case's own seed, and flies case 0 again
    rep = tmp_path / "replay"
    rc, _, err = _run_cli(args + ["--out", str(rep), "--replay", "0"], capsys)
    assert rc == 0, err
    case = load(str(rep / "scenario.toml"))
    assert case.config["plant"]["mocap_noise"]["seed"] == seeds[0]
    with np.load(rep / "timeseries.npz") as z:
        np.testing.assert_array_equal(z["p"], one.p)

"""Scenario files: the built-ins are the paper's vehicles, the loader builds what the
file says (shapes, initial state, plant truth, disturbances, limits), overrides and
the resolved TOML round-trip, and every key of the schema is documented."""

from __future__ import annotations

import math
import pathlib
import tomllib

import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack import so3
from thrusttrack.scenarios import (SCHEMA, ScenarioError, builtin_names, builtin_text, load, loads, schema_rows,
                                   validate)
from thrusttrack.scenarios.tomlio import apply_overrides, dumps, parse_override

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"

MINIMAL = """
[vehicle]
mass = 2.0
inertia = [0.02, 0.02, 0.01]
thrust_axis = [0, 0, 1]

[forces]
gravity = 9.81

[reference]
shape = "setpoint"
point = [1, 2, 3]

[controller]
kp = 2
kd = 3
k1 = 1
k2 = 1

[simulation]
t_final = 1
dt = 0.01
"""


def scn(extra_toml: str = "", overrides=()):
    return loads(MINIMAL + extra_toml, name="t", source="t.toml", overrides=overrides)


# ----------------------------------------------------------------------------
# the built-ins are the paper's §V vehicles
# ----------------------------------------------------------------------------

def test_builtins_are_the_papers_vehicles():
    q = load("quadrotor").build()
    assert float(q.controller.body.mass) == 0.5
    np.testing.assert_array_equal(np.diag(np.asarray(q.controller.body.inertia)), [0.003, 0.003, 0.005])
    np.testing.assert_array_equal(np.asarray(q.controller.body.thrust_axis), [0, 0, 1])
    assert [type(f).__name__ for f in q.controller.forces] == ["Gravity"] and float(q.controller.forces[0].g) == 9.81
    for name in ("nanosat", "nanosat-bounded"):
        s = load(name).build()
        np.testing.assert_array_equal(np.diag(np.asarray(s.controller.body.inertia)), [0.03, 0.03, 0.015])
        np.testing.assert_array_equal(np.asarray(s.controller.body.thrust_axis), [1, 0, 0])
        assert s.controller.forces == () and s.plant.forces == ()
    lim = load("nanosat-bounded").build().plant.limits
    np.testing.assert_array_equal(np.asarray(lim.torque_max), [0.01] * 3)
    assert float(lim.thrust_min) == 0.01 and float(lim.thrust_max) == 1.0
    # the paper's "exact same controller": bounded and unbounded differ only in [limits]
    a, b = load("nanosat").config, load("nanosat-bounded").config
    assert {k: v for k, v in a.items() if k not in ("description", "limits")} == \
           {k: v for k, v in b.items() if k not in ("description", "limits")}


def test_builtin_initial_states():
    q = load("quadrotor").build()
    np.testing.assert_allclose(np.asarray(q.state0.p), [0.5, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(np.asarray(q.state0.R), np.asarray(so3.rot_x(math.radians(30))), atol=1e-15)
    s = load("nanosat").build()
    np.testing.assert_allclose(np.asarray(s.state0.p), [5.0, 3.0, 0.0], atol=1e-14)
    # the thruster points at the helix centre, i.e. along the desired acceleration at t = 0
    Re = np.asarray(s.state0.R) @ np.array([1.0, 0.0, 0.0])
    acc = np.asarray(s.controller.trajectory.reference(0.0).p[2])
    assert Re @ acc / np.linalg.norm(acc) == pytest.approx(1.0, abs=1e-12)


def test_every_builtin_has_a_description_and_comments():
    import importlib.util

    for name in builtin_names():
        text = builtin_text(name)
        assert text.count("#") > 10  # the chosen values are explained in the file
        # crazyflie-rotors is RotorPy's vehicle (plant.rotors.params): it builds with the rotorpy extra
        build = name != "crazyflie-rotors" or importlib.util.find_spec("rotorpy") is not None
        assert load(name, build=build).description


@pytest.mark.parametrize("name", ["quadrotor", "nanosat", "nanosat-bounded"])
def test_resolved_toml_round_trips(name):
    s = load(name, overrides=["controller.kp=0.5", "reference.center=[0, 0, 2]"])
    again = loads(s.to_toml(), name=name)
    assert again.config == s.config
    assert again.config["controller"]["kp"] == 0.5
    assert s.to_toml().startswith("# thrusttrack scenario")


# ----------------------------------------------------------------------------
# what the loader builds
# ----------------------------------------------------------------------------

SHAPES = [
    ('shape = "setpoint"\npoint = [1, 2, 3]', tt.trajectories.Setpoint((1, 2, 3))),
    ('shape = "circle"\nradius = 2\nperiod = 5\ncenter = [0, 0, 1]', tt.trajectories.Circle(2.0, 5.0, (0, 0, 1))),
    ('shape = "helix"\nradius = 2\nperiod = 5\nclimb = 0.3', tt.trajectories.Helix(2.0, 5.0, 0.3)),
    ('shape = "figure_eight"\na = 1\nb = 0.5\nc = 0.2\nperiod = 8',
     tt.trajectories.FigureEight(a=1.0, b=0.5, period=8.0, c=0.2)),
    ('shape = "lissajous"\namplitude = [1, 2, 0.5]\nomega = [1, 2, 3]\nphase = [0, 1, 0]\nvelocity = [0, 0, 0.1]',
     tt.trajectories.Lissajous((1, 2, 0.5), (1, 2, 3), (0, 1, 0), (0, 0, 0), (0, 0, 0.1))),
    ('shape = "waypoints"\nwaypoints = [[0, 0, 0], [1, 0, 1], [2, 1, 1]]\ntimes = [0, 2, 5]',
     tt.trajectories.MinimumSnap([[0, 0, 0], [1, 0, 1], [2, 1, 1]], [0, 2, 5])),
]


@pytest.mark.parametrize("body, expected", SHAPES, ids=[s[0].split('"')[1] for s in SHAPES])
def test_each_reference_shape_builds_the_library_trajectory(body, expected):
    text = MINIMAL.replace('shape = "setpoint"\npoint = [1, 2, 3]', body)
    traj = loads(text, name="t").build().controller.trajectory
    assert type(traj) is type(expected)
    ts = np.array([0.0, 0.7, 3.1])
    np.testing.assert_allclose(np.asarray(traj.sample(ts)), np.asarray(expected.sample(ts)), rtol=1e-14, atol=1e-14)


def test_heading_and_yaw():
    s = scn('\n[controller.heading]\nkphi = 3\n', overrides=["reference.yaw_deg=90"]).build()
    h = np.asarray(s.controller.trajectory.reference(0.0).h[0])
    np.testing.assert_allclose(h, [0.0, 1.0, 0.0], atol=1e-15)
    assert float(s.controller.params.heading.kphi) == 3.0 and float(s.controller.params.heading.ks) == 4.0
    d = scn(overrides=["reference.heading=[0, 2, 0]"]).build()
    np.testing.assert_allclose(np.asarray(d.controller.trajectory.reference(0.0).h[0]), [0, 1, 0])


def test_initial_state_forms():
    # absolute, offset, velocity offset; axis-angle equals the same single-axis rpy
    a = scn("\n[initial]\nposition = [4, 5, 6]\nvelocity_offset = [1, 0, 0]\naxis = [0, 1, 0]\nangle_deg = 40\n"
            "angular_velocity = [0.1, 0.2, 0.3]\n").build().state0
    b = scn("\n[initial]\nposition_offset = [1, 0, 0]\nrpy_deg = [0, 40, 0]\n").build().state0
    np.testing.assert_allclose(np.asarray(a.p), [4, 5, 6])
    np.testing.assert_allclose(np.asarray(a.v), [1, 0, 0])  # the setpoint's velocity is 0
    np.testing.assert_allclose(np.asarray(a.w), [0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.asarray(b.p), [2, 2, 3])
    np.testing.assert_allclose(np.asarray(a.R), np.asarray(b.R), atol=1e-15)
    # roll, pitch, yaw compose as R = Rz(yaw) Ry(pitch) Rx(roll)
    c = scn("\n[initial]\nrpy_deg = [10, 20, 30]\n").build().state0
    r = np.radians([10, 20, 30])
    expected = np.asarray(so3.rot_z(r[2])) @ np.asarray(so3.rot_y(r[1])) @ np.asarray(so3.rot_x(r[0]))
    np.testing.assert_allclose(np.asarray(c.R), expected, atol=1e-15)


def test_plant_truth_overrides_only_the_plant():
    s = scn("\n[plant]\nmass = 2.5\ngravity = 9.7\nlinear_drag = [0.1, 0.1, 0.2]\n").build()
    assert float(s.controller.body.mass) == 2.0 and float(s.plant.body.mass) == 2.5
    assert [type(f).__name__ for f in s.controller.forces] == ["Gravity"]
    assert [type(f).__name__ for f in s.plant.forces] == ["Gravity", "LinearDrag"]
    assert float(s.plant.forces[0].g) == 9.7
    np.testing.assert_array_equal(np.asarray(s.plant.forces[1].c), [0.1, 0.1, 0.2])
    same = scn().build()
    assert float(same.plant.body.mass) == 2.0 and len(same.plant.forces) == 1


def test_disturbances_and_redesign_bound():
    s = scn("""
[disturbance.constant]
force = [0.3, 0, 0]
[disturbance.sinusoids]
amplitudes = [[0, 0.4, 0], [0, 0, 0.1]]
frequencies = [0.5, 1.0]
[controller.redesign]
eta = "bound"
eps = [0.1, 0.1, 0.1, 0.01]
""").build()
    d = s.plant.disturbance
    assert isinstance(d, tt.disturbances.Sum) and len(d.parts) == 2
    assert d.rho == pytest.approx(0.3 + 0.4 + 0.1)
    np.testing.assert_allclose(np.asarray(s.controller.params.redesign.eta), [0.8, 0.8, 0.8, 0.0])
    w = scn("\n[disturbance.wind]\nsteady = [2, 0, 0]\n",
            overrides=["forces.quadratic_drag=0.05", "controller.redesign.eta=\"bound\"",
                       "controller.redesign.eps=[1, 1, 1, 1]"]).build()
    assert isinstance(w.plant.disturbance, tt.disturbances.Wind)
    assert float(w.plant.disturbance.c) == 0.05
    assert [type(f).__name__ for f in w.plant.forces] == ["Gravity", "QuadraticDrag"]
    eta0 = w.controller.params.redesign.eta_at(0, np.zeros(3), np.array([1.0, 0, 0]))
    assert float(eta0) == pytest.approx(0.05 * 2.0 * (2 * 1.0 + 2.0))  # c·W·(2‖v‖ + W)
    b = scn("\n[disturbance.band_limited]\nbound = 0.2\nseed = 3\n").build().plant.disturbance
    assert isinstance(b, tt.disturbances.BandLimited) and b.seed == 3 and b.rho == 0.2


def test_no_limits_is_unbounded_and_limits_are_applied():
    free = scn().build().plant.limits
    assert np.all(np.isinf(np.asarray(free.torque_max))) and not free.thrust_bounded
    lim = scn(overrides=["limits.torque_max=[0.1, 0.2, 0.3]", "limits.thrust_min=1"]).build().plant.limits
    np.testing.assert_array_equal(np.asarray(lim.torque_max), [0.1, 0.2, 0.3])
    assert float(lim.thrust_min) == 1.0 and np.isinf(float(lim.thrust_max))


def test_simulation_options_reach_simulate():
    s = scn(overrides=["simulation.control_rate=50", "simulation.record_every=2"]).build()
    assert s.sim == {"t_final": 1.0, "dt": 0.01, "record_every": 2, "control_rate": 50.0}


# ----------------------------------------------------------------------------
# errors, overrides, TOML text
# ----------------------------------------------------------------------------

def test_scenario_error_is_a_parameter_error_naming_source_and_key():
    with pytest.raises(ScenarioError) as info:
        scn(overrides=["vehicle.mass=-2"])
    err = info.value
    assert isinstance(err, tt.ParameterError)
    assert err.field == "vehicle.mass" and "t.toml" in err.source and "--set vehicle.mass=-2" in err.source
    assert str(err).count("\n") == 0 and "> 0" in str(err) and "kg" in str(err)


@pytest.mark.parametrize("text, expected", [
    ("controller.kp=5", ("controller.kp", 5)),
    ("controller.kp = 5.5", ("controller.kp", 5.5)),
    ("reference.center=[0,0,2]", ("reference.center", [0, 0, 2])),
    ('reference.shape="circle"', ("reference.shape", "circle")),
    ("reference.shape=circle", ("reference.shape", "circle")),   # a bare word is a string
    ("a.b=true", ("a.b", True)),
    ("a=1e-3", ("a", 0.001)),
    ('r={shape = "circle", radius = 1}', ("r", {"shape": "circle", "radius": 1})),
])
def test_parse_override(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["kp", "=5", "a..b=1", "a.b=", "a=[1,", "a=1 2", "a=1\nb=2", ".a=1"])
def test_parse_override_rejects(text):
    with pytest.raises(ScenarioError):
        parse_override(text)


def test_apply_overrides_creates_tables_and_copies():
    raw = {"a": {"b": 1}}
    out = apply_overrides(raw, [("a.c", 2), ("x.y.z", 3)])
    assert out == {"a": {"b": 1, "c": 2}, "x": {"y": {"z": 3}}} and raw == {"a": {"b": 1}}
    with pytest.raises(ScenarioError, match="not a table"):
        apply_overrides(raw, [("a.b.c", 1)])


def test_set_of_one_alternative_replaces_the_files_other():
    s = load("nanosat", overrides=["initial.position=[1, 2, 3]", "initial.axis=[0, 0, 1]", "initial.angle_deg=90"])
    ini = s.config["initial"]
    assert "position_offset" not in ini and "rpy_deg" not in ini and ini["position"] == [1.0, 2.0, 3.0]


def test_dumps_reads_back():
    doc = {"s": "a \"quoted\" ü", "n": 1, "x": 0.1, "big": 1e300, "tiny": 5e-324, "l": [[1.0, 2.0], [3.0, 4.0]],
           "t": {"b": True, "u": {"v": -0.0}}}
    assert tomllib.loads(dumps(doc, header="h1\nh2")) == doc


def test_validate_fills_defaults_in_schema_order():
    cfg = validate(tomllib.loads(MINIMAL))
    assert list(cfg) == [k for k in SCHEMA.fields if k in cfg]
    assert cfg["controller"]["rate_damping"] == 2.0 and cfg["initial"]["angular_velocity"] == [0.0, 0.0, 0.0]
    assert "limits" not in cfg and "plant" not in cfg
    assert all(isinstance(x, float) for x in cfg["vehicle"]["inertia"])


def test_every_schema_key_is_documented():
    text = DOCS.read_text(encoding="utf-8")
    missing = []
    for key, _allowed, _default, _doc in schema_rows():
        name = key.split(" (")[0].strip("[]")
        if f"`{name}`" not in text and f"`[{name}]`" not in text:
            missing.append(name)
    assert not missing, f"docs/scenarios.md does not document: {missing}"

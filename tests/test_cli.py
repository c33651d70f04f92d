"""The ``thrusttrack`` command end to end: the three built-in scenarios of §V at their
real horizons, the inverted start with and without thrust limits, and bad input
(exit code 2, one line naming the file and key, nothing written)."""

from __future__ import annotations

import csv
import json
import os
import struct
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from thrusttrack import cli
from thrusttrack.scenarios import builtin_text, load, loads

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def run_cli(args, capsys):
    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def builtin_runs(tmp_path_factory):
    """Each built-in scenario run once through the CLI (in-process), at its own horizon."""
    base = tmp_path_factory.mktemp("builtin")
    runs = {}
    for name in ("quadrotor", "nanosat", "nanosat-bounded"):
        out = base / name
        rc = cli.main(["run", name, "--out", str(out), "--no-cache", "--quiet"])
        runs[name] = (rc, out)
    return runs


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return len(data), width, height


# ----------------------------------------------------------------------------
# the three built-in scenarios
# ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["quadrotor", "nanosat", "nanosat-bounded"])
def test_builtin_writes_figures_data_and_summary(builtin_runs, name):
    rc, out = builtin_runs[name]
    assert rc == 0
    assert sorted(os.listdir(out)) == sorted(cli.OUTPUT_FILES)
    for png in ("path3d.png", "histories.png"):
        nbytes, w, h = png_size(out / png)
        assert nbytes > 20_000 and w >= 500 and h >= 500, (png, nbytes, w, h)

    npz = np.load(out / "timeseries.npz")
    t, p, p_d = npz["t"], npz["p"], npz["p_d"]
    assert t.ndim == 1 and p.shape == (t.size, 3) and p_d.shape == (t.size, 3)
    assert np.all(np.diff(t) > 0)

    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert len(rows) == t.size + 1
    for col in ("t [s]", "p_x [m]", "p_d_z [m]", "u [N]", "thrust [N]", "torque_x [N*m]", "V [N^2]"):
        assert col in header
    i_px = header.index("p_x [m]")
    np.testing.assert_array_equal([float(r[i_px]) for r in rows[1:]], p[:, 0])

    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == name
    assert summary["status"] == "OK" and summary["ok"] is True
    err = np.linalg.norm(p - p_d, axis=1)
    assert summary["final_position_error_m"] == pytest.approx(err[-1], rel=1e-12, abs=1e-300)
    assert summary["rms_position_error_m"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-12)
    assert summary["t_final"] == pytest.approx(t[-1])

    # the copy of the resolved scenario reads back to the built-in itself
    copy = loads((out / "scenario.toml").read_text(), name=name)
    assert copy.config == load(name).config
    horizon = tomllib.loads(builtin_text(name))["simulation"]["t_final"]
    assert t[-1] == pytest.approx(horizon)


@pytest.mark.parametrize("name", ["quadrotor", "nanosat"])
def test_unbounded_builtins_converge_with_V_non_increasing(builtin_runs, name):
    rc, out = builtin_runs[name]
    summary = json.loads((out / "summary.json").read_text())
    npz = np.load(out / "timeseries.npz")
    V = npz["V"]
    assert summary["V_monotone"] is True
    # independently of the summary: no rise beyond rounding anywhere
    assert np.max(np.diff(V) - 1e-9 * V[:-1]) <= 1e-12 * V[0]
    assert V[-1] < 1e-12 * V[0]
    err = np.linalg.norm(npz["p"] - npz["p_d"], axis=1)
    assert err[-1] < 1e-3
    assert err[0] > 0.4  # it starts off the path (0.5 m, 3 m)
    assert summary["saturation"] == {}


def test_nanosat_bounded_respects_limits_and_converges(builtin_runs):
    rc, out = builtin_runs["nanosat-bounded"]
    cfg = tomllib.loads((out / "scenario.toml").read_text())
    assert cfg["limits"] == {"torque_max": 0.01, "thrust_min": 0.01, "thrust_max": 1.0}
    npz = np.load(out / "timeseries.npz")
    torque, thrust, u = npz["torque"], npz["thrust"], npz["u"]
    assert np.max(np.abs(torque)) <= 0.01
    assert np.all((thrust >= 0.01) & (thrust <= 1.0))
    assert np.all((u >= 0.01) & (u <= 1.0))
    # the bound is active: the law asks for more than 10 mN·m
    assert np.max(np.abs(npz["torque_cmd"])) > 0.05

    summary = json.loads((out / "summary.json").read_text())
    err = np.linalg.norm(npz["p"] - npz["p_d"], axis=1)
    assert npz["t"][-1] == pytest.approx(cfg["simulation"]["t_final"])
    assert err[-1] < 0.01 and summary["final_position_error_m"] < 0.01
    sat = summary["saturation"]
    assert set(sat) == {"torque", "torque_any", "thrust_min", "thrust_max"}
    assert len(sat["torque"]) == 3 and all(0.0 <= f <= 1.0 for f in sat["torque"])
    assert 0.0 < sat["torque_any"] < 1.0
    assert sat["torque_any"] == pytest.approx(
        np.mean(np.any(np.abs(npz["torque_cmd"]) > 0.01 * (1 + 1e-12), axis=1)))
    assert summary["peak_torque_Nm"] == pytest.approx([0.01, 0.01, 0.01])


# ----------------------------------------------------------------------------
# inverted start (errata item 18)
# ----------------------------------------------------------------------------

# the built-in horizon, so that these runs reuse the quadrotor's compiled program
INVERTED = ["--set", "initial.rpy_deg=[180, 0, 0]"]


def test_inverted_start_without_limits_is_a_reported_failure(tmp_path, capsys):
    out = tmp_path / "inv"
    rc, stdout, stderr = run_cli(["run", "quadrotor", "--out", str(out), "--no-cache", *INVERTED], capsys)
    assert rc == 1
    assert "THRUST_REVERSED" in stderr and "Traceback" not in stderr
    assert "THRUST_REVERSED" in stdout  # the summary table says it too
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "THRUST_REVERSED" and summary["ok"] is False
    u = np.load(out / "timeseries.npz")["u"]
    assert u.min() < 0 and summary["min_thrust_N"] == pytest.approx(u.min())
    assert sorted(os.listdir(out)) == sorted(cli.OUTPUT_FILES)


def test_inverted_start_with_thrust_limits_keeps_u_positive(tmp_path, capsys):
    out = tmp_path / "inv-limited"
    rc, _, stderr = run_cli(["run", "quadrotor", "--out", str(out), "--no-cache", "--quiet", *INVERTED,
                             "--set", "limits.thrust_min=0.1", "--set", "limits.thrust_max=10"], capsys)
    assert rc == 0, stderr
    npz = np.load(out / "timeseries.npz")
    assert np.all(npz["u"] >= 0.1) and np.all(npz["thrust"] >= 0.1)
    assert npz["u"].min() == pytest.approx(0.1)  # the bound was reached: the start asks for u < 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "OK"
    assert summary["saturation"]["thrust_min"] > 0
    assert summary["final_position_error_m"] < 1e-3


def test_diverging_run_is_a_reported_failure_with_outputs(tmp_path, capsys):
    # far too stiff for the step: the state blows up within a few steps. (20 000 steps of
    # 10 ms in records of 10: the built-in quadrotor's compiled program, reused.)
    out = tmp_path / "nf"
    stiff = ["--set", "controller.kp=4000", "--set", "controller.kd=100", "--set", "controller.k1=300",
             "--set", "controller.k2=300", "--set", "simulation.dt=0.01", "--set", "simulation.t_final=200"]
    rc, stdout, stderr = run_cli(["run", "quadrotor", "--out", str(out), "--no-cache", *stiff], capsys)
    assert rc == 1
    lines = [ln for ln in stderr.strip().splitlines() if not ln.startswith("thrusttrack: warning:")]
    assert "fastest closed-loop mode" in stderr  # the step-size check warned, with the numbers
    assert "NONFINITE" in stderr and "Traceback" not in stderr and len(lines) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "NONFINITE" and summary["ok"] is False
    assert summary["t_fail"] is not None and summary["t_fail"] < 1.0
    npz = np.load(out / "timeseries.npz")
    assert npz["t"][-1] <= summary["t_fail"] + 0.01
    assert sorted(os.listdir(out)) == sorted(cli.OUTPUT_FILES)
    assert png_size(out / "histories.png")[0] > 10_000


# ----------------------------------------------------------------------------
# bad input: exit code 2, one line naming the file and the key, nothing written
# ----------------------------------------------------------------------------

GOOD = builtin_text("nanosat")


def _file(tmp_path, text, name="my-sat.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _edit(old, new):
    assert old in GOOD
    return GOOD.replace(old, new)


# (id, argv after "run" given the scenario file path, text of the file or None, words the message must contain)
BAD = [
    ("malformed-toml", None, "[vehicle\nmass = 4", ["my-sat.toml", "line"]),
    ("unknown-top-level", None, GOOD + "\nbogus = 1\n", ["my-sat.toml", "bogus", "unknown key"]),
    ("unknown-key-in-table", None, _edit("k2 = 1.0", "k2 = 1.0\nk3 = 2.0"), ["my-sat.toml", "controller.k3", "allowed"]),
    ("mass-negative", None, _edit("mass = 4.0", "mass = -4.0"), ["my-sat.toml", "vehicle.mass", "> 0"]),
    ("mass-string", None, _edit("mass = 4.0", 'mass = "heavy"'), ["vehicle.mass", "number"]),
    ("inertia-shape", None, _edit("inertia = [0.03, 0.03, 0.015]", "inertia = [0.03, 0.03]"),
     ["vehicle.inertia", "3 numbers"]),
    ("inertia-not-spd", None, _edit("inertia = [0.03, 0.03, 0.015]", "inertia = [[1, 2, 0], [2, 1, 0], [0, 0, 1]]"),
     ["vehicle.inertia", "positive-definite"]),
    ("thrust-axis-zero", None, _edit("thrust_axis = [1.0, 0.0, 0.0]", "thrust_axis = [0, 0, 0]"),
     ["vehicle.thrust_axis", "not all zero"]),
    ("missing-gain", None, _edit("kp = 0.8", ""), ["controller.kp", "required"]),
    ("unknown-shape", None, _edit('shape = "helix"', 'shape = "spiral"'), ["reference.shape", "figure_eight"]),
    ("key-of-other-shape", None, _edit("climb = 0.05", "climb = 0.05\na = 1.0"), ["reference.a", 'shape = "helix"']),
    ("dt-above-horizon", None, _edit("dt = 0.01", "dt = 500.0"), ["simulation.dt", "t_final"]),
    ("record-every-float", None, _edit("record_every = 10", "record_every = 2.5"), ["simulation.record_every", "integer"]),
    ("nan-horizon", None, _edit("t_final = 200.0", "t_final = nan"), ["simulation.t_final", "finite"]),
    ("set-out-of-range", ["--set", "controller.k1=0"], GOOD, ["my-sat.toml", "--set controller.k1=0", "controller.k1", "> 0"]),
    ("set-unknown-key", ["--set", "controller.kpp=1"], GOOD, ["controller.kpp", "unknown key"]),
    ("set-no-equals", ["--set", "controller.kp"], GOOD, ["--set", "KEY=VALUE"]),
    ("set-bad-key", ["--set", "controller..kp=1"], GOOD, ["--set", "controller..kp", "dotted"]),
    ("set-bad-value", ["--set", "reference.center=[0, 0,"], GOOD, ["--set", "reference.center", "TOML"]),
    ("set-wrong-shape", ["--set", "reference.center=[0, 2]"], GOOD, ["reference.center", "3 numbers"]),
    ("set-into-value", ["--set", "vehicle.mass.x=1"], GOOD, ["vehicle.mass", "not a table"]),
    ("thrust-interval", ["--set", "limits.thrust_min=2", "--set", "limits.thrust_max=1"], GOOD,
     ["limits.thrust_max", "limits.thrust_min"]),
    ("thrust-min-zero", ["--set", "limits.thrust_min=0"], GOOD, ["limits.thrust_min", "> 0"]),
    ("control-rate", ["--set", "simulation.control_rate=30"], GOOD, ["simulation.control_rate", "whole number"]),
    ("two-alternatives", ["--set", "initial.position=[1, 2, 3]", "--set", "initial.position_offset=[0, 0, 0]"], GOOD,
     ["initial.position", "only one"]),
    ("wind-without-drag", ["--set", "disturbance.wind.steady=[1, 0, 0]"], GOOD,
     ["disturbance.wind", "quadratic_drag"]),
    ("redesign-eta", ["--set", "controller.redesign.eta=[1, 2]", "--set", "controller.redesign.eps=[1, 1, 1, 1]"], GOOD,
     ["controller.redesign.eta", "4 numbers"]),
    ("waypoint-times", ["--set", 'reference={shape = "waypoints", waypoints = [[0, 0, 0], [1, 1, 1]], times = [0]}'],
     GOOD, ["reference.times"]),
]


@pytest.mark.parametrize("case_id, extra, text, words", BAD, ids=[b[0] for b in BAD])
@pytest.mark.parametrize("out_state", ["absent", "empty"])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys, case_id, extra, text, words, out_state):
    work = tmp_path / "work"
    work.mkdir()
    scenario = _file(work, text)
    out = tmp_path / "dest" / "out"
    if out_state == "empty":
        out.mkdir(parents=True)
    rc, stdout, stderr = run_cli(["run", scenario, "--out", str(out), "--no-cache", *(extra or [])], capsys)
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    if out_state == "absent":
        assert not out.exists() and not out.parent.exists()
    else:
        assert os.listdir(out) == [] and os.listdir(out.parent) == ["out"]
    assert sorted(os.listdir(work)) == ["my-sat.toml"]
    assert stdout == ""


@pytest.mark.parametrize("argv, words", [
    (["run", "no-such-scenario"], ["no-such-scenario", "quadrotor", "nanosat-bounded"]),
    (["run", "missing/file.toml"], ["missing/file.toml", "cannot read"]),
    (["show", "nanosat", "--set", "vehicle.mass=0"], ["vehicle.mass"]),
    (["run", "quadrotor", "--frobnicate"], ["--frobnicate"]),
    ([], ["choose a command: run, scenarios, show, sweep, compare, codegen or crazyflie"]),
])
def test_bad_command_line(tmp_path, capsys, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    rc, stdout, stderr = run_cli(argv, capsys)
    assert rc == 2
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    for w in words:
        assert w in stderr
    assert os.listdir(tmp_path) == []  # not even ./thrusttrack-out


def test_out_that_is_a_file_or_a_foreign_folder_is_refused(tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("keep me")
    rc, _, stderr = run_cli(["run", "quadrotor", "--out", str(target), "--no-cache"], capsys)
    assert rc == 2 and "--out" in stderr and target.read_text() == "keep me"
    folder = tmp_path / "home"
    folder.mkdir()
    (folder / "thesis.tex").write_text("keep me")
    rc, _, stderr = run_cli(["run", "quadrotor", "--out", str(folder), "--no-cache"], capsys)
    assert rc == 2 and "thesis.tex" in stderr
    assert os.listdir(folder) == ["thesis.tex"]


def test_rerun_replaces_previous_output(tmp_path, capsys):
    out = tmp_path / "out"
    opts = ["--no-cache", "--quiet"]
    assert run_cli(["run", "quadrotor", "--out", str(out), *opts, "--set", "controller.kd=3"], capsys)[0] == 0
    first = json.loads((out / "summary.json").read_text())
    assert run_cli(["run", "quadrotor", "--out", str(out), *opts, "--set", "controller.kp=5"], capsys)[0] == 0
    second = json.loads((out / "summary.json").read_text())
    assert first["overrides"] == ["controller.kd=3"]
    assert second["overrides"] == ["controller.kp=5"]
    assert second["final_position_error_m"] != first["final_position_error_m"]
    assert sorted(os.listdir(tmp_path)) == ["out"]  # no temporary or old folders left
    assert "kp = 5.0" in (out / "scenario.toml").read_text()


def test_subprocess_bad_input_exit_code_and_no_traceback(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "thrusttrack.cli", "run", "quadrotor", "--out", str(out),
                           "--set", "vehicle.mass=-1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert "quadrotor.toml" in proc.stderr and "vehicle.mass" in proc.stderr
    assert not out.exists() and proc.stdout == ""


# ----------------------------------------------------------------------------
# listing, showing, progress, cache
# ----------------------------------------------------------------------------

def test_scenarios_lists_the_builtins_one_line_each(capsys):
    rc, stdout, _ = run_cli(["scenarios"], capsys)
    assert rc == 0
    lines = stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == ["quadrotor", "nanosat", "nanosat-bounded", "nanosat-guaranteed", "quadrotor-hover",
                                                   "quadrotor-guaranteed", "crazyflie", "crazyflie-rotors", "quadrotor-erg"]
    assert all(len(ln.split(maxsplit=1)) == 2 for ln in lines)


def test_show_prints_the_resolved_scenario_with_overrides(capsys):
    rc, stdout, _ = run_cli(["show", "quadrotor", "--set", "reference.center=[0, 0, 2]", "--set", "controller.kp=5"],
                            capsys)
    assert rc == 0
    doc = tomllib.loads(stdout)
    assert doc["reference"]["center"] == [0.0, 0.0, 2.0] and doc["reference"]["shape"] == "figure_eight"
    assert doc["controller"]["kp"] == 5.0 and doc["controller"]["rate_damping"] == 2.0  # a default, filled in
    assert doc["forces"]["gravity"] == 9.81
    # another shape: replace the whole table with an inline table
    rc, stdout, _ = run_cli(["show", "quadrotor", "--set", 'reference={shape = "circle", radius = 2, period = 6}'], capsys)
    assert rc == 0
    assert tomllib.loads(stdout)["reference"] == {"shape": "circle", "radius": 2.0, "period": 6.0,
                                                  "center": [0.0, 0.0, 0.0]}


def test_progress_to_a_terminal_draws_a_bar_and_to_a_log_writes_plain_lines():
    import io

    from thrusttrack.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    bar = Progress(tty, True, "x")
    for f in (0.5, 1.0):
        bar(f)
    bar.close()
    assert "100%" in tty.getvalue() and "\r" in tty.getvalue()
    log = io.StringIO()  # not a terminal: no carriage returns, one line per tenth at most
    bar = Progress(log, True, "x")
    for k in range(1, 21):
        bar(k / 20)
    bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and lines[-1].startswith("x: 100%")
    assert 10 <= len(lines) <= 12
    quiet = io.StringIO()
    bar = Progress(quiet, False, "x")
    bar(1.0)
    bar.close()
    assert quiet.getvalue() == ""


def test_cache_dir_precedence(monkeypatch, tmp_path):
    from thrusttrack.cache import cache_dir

    monkeypatch.delenv("THRUSTTRACK_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == str(tmp_path / "xdg" / "thrusttrack" / "jax")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == str(tmp_path / "home" / ".cache" / "thrusttrack" / "jax")
    monkeypatch.setenv("THRUSTTRACK_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv("THRUSTTRACK_CACHE_DIR", "~/tt-cache")  # expanded the same way for every user of the folder
    assert cache_dir() == str(tmp_path / "home" / "tt-cache")
    from thrusttrack import dask_sweep

    assert dask_sweep.default_cache_dir() in (cache_dir(), __import__("thrusttrack.cache").cache.current())


def test_subprocess_run_fills_the_persistent_cache(tmp_path):
    cache = tmp_path / "cache"
    env = dict(os.environ, THRUSTTRACK_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-m", "thrusttrack.cli", "run", "quadrotor", "--out", str(tmp_path / "o"),
                           "--set", "simulation.t_final=0.1", "--progress", "always"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "100%" in proc.stderr and "Traceback" not in proc.stderr
    assert "final" in proc.stdout and "status" in proc.stdout
    assert cache.is_dir() and len(os.listdir(cache)) > 0

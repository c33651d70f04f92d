"""Robustness sweeps: reproducible, replayable, crash-safe (SIGKILL and resume)."""

import contextlib
import dataclasses
import io
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack import sweep
from thrusttrack.cli import main
from thrusttrack.scenarios import load

SHORT = ["simulation.t_final=4"]   # converged well before 4 s at these gains (settle ≈ 3 s)


def _scn(*extra):
    return load("quadrotor-hover", SHORT + list(extra))


def test_same_seed_same_result_and_chunking_does_not_change_the_cases(tmp_path):
    scn = _scn()
    a = sweep.run_sweep(scn, sweep.SweepSpec(n=60, seed=5, chunk=30), str(tmp_path / "a"))
    b = sweep.run_sweep(scn, sweep.SweepSpec(n=60, seed=5, chunk=30), str(tmp_path / "b"))
    for k in a.rows:
        np.testing.assert_array_equal(a.rows[k], b.rows[k])
    c = sweep.run_sweep(scn, sweep.SweepSpec(n=60, seed=6, chunk=30), str(tmp_path / "c"))
    assert not np.array_equal(a.rows["pos0_error"], c.rows["pos0_error"])
    # case i depends on (seed, i) only
    s1, _ = sweep.sample_case(scn.setup, sweep.SweepSpec(n=60, seed=5, chunk=30), 37)
    s2, _ = sweep.sample_case(scn.setup, sweep.SweepSpec(n=1000, seed=5, chunk=7), 37)
    np.testing.assert_array_equal(s1.R, s2.R)
    np.testing.assert_array_equal(s1.p, s2.p)
    # the sweep's judgement: no non-finite run, all converge with thrust limits on
    s = a.summary()
    assert s["nonfinite_count"] == 0
    assert a.rows["min_u"].min() >= 0.2 - 1e-12  # thrust never below u_min (anti-windup)
    # every file of the report exists
    for f in ("manifest.json", "results.npz", "summary.json", "worst.csv", "basin.png"):
        assert os.path.getsize(tmp_path / "a" / f) > 0
    assert (tmp_path / "a" / "basin.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_reproduces_a_case_alone(tmp_path):
    scn = _scn()
    spec = sweep.SweepSpec(n=30, seed=2, chunk=30)
    res = sweep.run_sweep(scn, spec, str(tmp_path / "s"))
    worst = res.summary()["worst"][0]["case"]
    alone = sweep.replay(scn, spec, worst)
    row = int(np.nonzero(res.rows["index"] == worst)[0][0])
    # the batched and the single run are the same computation up to vectorised rounding
    assert alone.position_error[-1] == pytest.approx(res.rows["final_error"][row], rel=1e-6, abs=1e-12)
    assert np.min(alone.u) == pytest.approx(res.rows["min_u"][row], rel=1e-9)


def test_without_thrust_limits_reversal_is_counted():
    """Errata 18: from large attitude errors the unlimited law can converge with u < 0."""
    scn = load("quadrotor-hover", SHORT + ["limits={}"])
    spec = sweep.SweepSpec(n=40, seed=1, chunk=40)
    rows = sweep.run_chunk(scn.setup, spec, 0)
    res = sweep.SweepResult(spec=spec, rows=rows)
    s = res.summary()
    assert s["thrust_reversed_fraction"] > 0.0
    assert s["converged_fraction"] < 1.0  # a reversed thrust is not convergence
    assert s["nonfinite_count"] == 0


def test_disturbed_sweep_draws_per_case_and_replays(tmp_path):
    """--disturbance > 0: every case gets its own seeded band-limited force, the chunking does
    not change the draws, the force really acts (from small starts that settle to < 1 mm in
    4 s without it, it leaves errors of centimetres), and a case replayed alone meets the
    same force."""
    scn = _scn()
    small = dict(max_attitude_deg=5.0, position_error=0.05, velocity_error=0.05)
    spec = sweep.SweepSpec(n=8, seed=3, chunk=4, disturbance=0.5, **small)
    a = sweep.run_sweep(scn, spec, str(tmp_path / "a"))
    b = sweep.run_sweep(scn, dataclasses.replace(spec, chunk=8), str(tmp_path / "b"))
    for k in a.rows:
        np.testing.assert_allclose(a.rows[k], b.rows[k], rtol=1e-12, atol=1e-15)
    seeds = {int(sweep.sample_case(scn.setup, spec, i)[1].seed) for i in range(spec.n)}
    assert len(seeds) == spec.n
    calm = sweep.run_sweep(scn, dataclasses.replace(spec, disturbance=0.0), str(tmp_path / "c"))
    assert a.summary()["nonfinite_count"] == 0
    # the same initial states: the force is drawn after the state of each case
    np.testing.assert_array_equal(a.rows["pos0_error"], calm.rows["pos0_error"])
    assert np.all(calm.rows["final_error"] < 1e-3)
    assert np.all(a.rows["final_error"] > 20 * calm.rows["final_error"])
    assert np.all(a.rows["final_error"] > 0.01)
    i = int(np.argmax(a.rows["final_error"]))
    alone = sweep.replay(scn, spec, int(a.rows["index"][i]))
    assert alone.position_error[-1] == pytest.approx(a.rows["final_error"][i], rel=1e-6)


def test_a_different_sweep_in_the_same_store_is_refused(tmp_path):
    scn = _scn()
    sweep.run_sweep(scn, sweep.SweepSpec(n=10, seed=1, chunk=10), str(tmp_path / "s"))
    with pytest.raises(tt.ParameterError, match="different sweep"):
        sweep.run_sweep(scn, sweep.SweepSpec(n=10, seed=2, chunk=10), str(tmp_path / "s"))


@pytest.mark.parametrize("args,key", [
    (["--n", "0"], "--n"), (["--chunk", "-1"], "--chunk"), (["--max-attitude-deg", "200"], "--max-attitude-deg"),
    (["--tol", "0"], "--tol"), (["--replay", "99", "--n", "10"], "--replay"),
    (["--body-rate", "-0.01"], "--body-rate"), (["--body-rate", "nan"], "--body-rate"), (["--body-rate", "inf"], "--body-rate"),
])
def test_cli_sweep_bad_arguments(tmp_path, args, key):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["sweep", "quadrotor-hover", "--out", str(tmp_path / "o"), "--quiet", "--set", SHORT[0], *args])
    assert code == 2 and key in err.getvalue() and "Traceback" not in err.getvalue()
    assert not (tmp_path / "o").exists()   # nothing half-written


def test_body_rate_draw_is_uniform_in_its_ball_and_drawn_last():
    """--body-rate r: ω − ω_scenario uniform in the ball of radius r. For a uniform ball,
    (|ω|/r)³ is U(0, 1) and the direction is uniform on the sphere. With N = 1000 cases of an
    explicit seed: the Kolmogorov–Smirnov distance of (|ω|/r)³ to U(0, 1) is below 1.63/√N
    (its 1 % critical value), and each component of the mean direction is within 4/√(3N)
    of 0 (the component of a uniform direction has variance 1/3; 4 standard deviations).
    The draw comes after the others: attitudes, positions and velocities are those of the
    same sweep without body rates."""
    scn = _scn()
    setup = scn.setup
    n, r = 1000, 0.05
    spec = sweep.SweepSpec(n=n, seed=2026, position_error=3.0, velocity_error=0.1, body_rate=r)
    plain = dataclasses.replace(spec, body_rate=0.0)
    w0 = np.asarray(setup.state0.w)
    d = np.empty((n, 3))
    for i in range(n):
        a, _ = sweep.sample_case(setup, spec, i)
        d[i] = np.asarray(a.w) - w0
        if i < 50:
            b, _ = sweep.sample_case(setup, plain, i)
            for x, y in ((a.R, b.R), (a.p, b.p), (a.v, b.v)):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(b.w, w0)
    rad = np.linalg.norm(d, axis=1)
    assert rad.max() <= r * (1 + 1e-15) and rad.min() > 0
    x = np.sort((rad / r) ** 3)
    ks = max(np.max(np.arange(1, n + 1) / n - x), np.max(x - np.arange(n) / n))
    assert ks < 1.63 / np.sqrt(n), ks
    mean_dir = np.mean(d / rad[:, None], axis=0)
    assert np.all(np.abs(mean_dir) < 4.0 / np.sqrt(3 * n)), mean_dir


def _cmd(out):
    return [sys.executable, "-m", "thrusttrack", "sweep", "quadrotor-hover", "--n", "120", "--seed", "9",
            "--chunk", "20", "--out", str(out), "--quiet", "--set", SHORT[0]]


def test_kill_and_resume_equals_an_uninterrupted_sweep(tmp_path):
    env = dict(os.environ, THRUSTTRACK_CACHE_DIR=str(tmp_path / "cache"))
    killed = tmp_path / "killed"
    chunks = killed / "chunks"
    proc = subprocess.Popen(_cmd(killed), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            done = sorted(chunks.glob("chunk_*.npz")) if chunks.exists() else []
            if len(done) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    before = {p.name: p.stat().st_mtime_ns for p in chunks.glob("chunk_*.npz")}
    assert 2 <= len(before) < 6
    # restart with the same command: resumes
    r = subprocess.run(_cmd(killed), env=env, capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-500:]
    after = {p.name: p.stat().st_mtime_ns for p in chunks.glob("chunk_*.npz")}
    assert len(after) == 6
    for name, mtime in before.items():
        assert after[name] == mtime, f"{name} was run twice"
    # an uninterrupted run of the same sweep
    full = tmp_path / "full"
    r = subprocess.run(_cmd(full), env=env, capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-500:]
    a, b = np.load(killed / "results.npz"), np.load(full / "results.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(a["index"], np.arange(120))

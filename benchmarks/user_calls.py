"""Section (e) of benchmarks/run.py: the calls a user makes, with their defaults.

Exactly the calls of issue 14's table, side by side with RotorPy in the same process:

  ctrl.evaluate(t, state, (u, u_dot))              one host state, nominal and full robust law
  RotorPyController(quad_params).update(t, s, flat) against SE3Control(quad_params).update
  tt.simulate(ctrl, s0, t_final=10, dt=1e-3)        simulate's defaults, whole call, warm
      (analytic reference and the same reference as tt.trajectories.FromFunction),
      against Environment.run at RotorPy's 100 Hz
  TrackingModule per control step                  Python time of one UpdateState (Basilisk)
  thrusttrack --help / scenarios / show / run      wall time of the command (run: warm cache)

Every time is the wall time of the public call (host arrays in, host arrays out), the
median of repeats; the internal rows of sections (a)-(d) time the best internal paths.
The one-state calls run with their default back end (Backend.AUTO: the generated C when a
compiler is found) and again with ``backend=tt.Backend.JAX`` (XLA), both reported.
``--user-rows evaluate,rotorpy,basilisk`` (benchmarks/run.py) runs only the one-state rows.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

import thrusttrack as tt

SECTION = "e user"


def _per_call(fn, calls, repeats, timed):
    """Seconds per call of ``fn`` (median, min over repeats of ``calls`` calls), the results
    dropped as a control loop drops them: a list that keeps 1,000 results made the garbage
    collector run inside the timing (+3 to +5 µs per call on a 7 µs call, measured), on
    either side of a ratio."""
    def loop():
        for _ in range(calls):
            fn()
    med, mn, _ = timed(loop, repeats)
    return med / calls, mn / calls


def _rotorpy():
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.environments import Environment
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    return dict(SE3Control=SE3Control, Environment=Environment, Circle=ThreeDCircularTraj,
                quad_params=quad_params, Multirotor=Multirotor)


def bench_evaluate(robust_ctrl, nominal_ctrl, repeats, quick, row, timed):
    out = {}
    calls = 200 if quick else 1000
    rng = np.random.default_rng(7)
    for name, ctrl in (("nominal", nominal_ctrl), ("robust (drag, redesign, heading)", robust_ctrl)):
        ref0 = np.asarray(ctrl.trajectory.derivatives(0.37))
        s = tt.State(p=ref0[0] + rng.normal(scale=0.1, size=3), v=ref0[1] + rng.normal(scale=0.1, size=3),
                     R=tt.so3.random_rotation(rng, max_angle=0.2), w=rng.normal(scale=0.1, size=3))
        e0 = ctrl.initial_ext(0.37, s)
        ext = (float(e0.u), 0.0)  # what a user writes: a (u, u̇) pair of floats
        tic = time.perf_counter()
        ctrl.evaluate(0.37, s, ext)   # the first call generates and builds the C (or loads it)
        first = time.perf_counter() - tic
        med, mn = _per_call(lambda: ctrl.evaluate(0.37, s, ext), calls, repeats, timed)
        row(SECTION, f"ctrl.evaluate, {name}", "one call (host state, (u, u_dot))", med * 1e6, "µs",
            minimum=mn * 1e6, repeats=repeats, note=f"default backend (AUTO); first call {first:.2f} s")
        out[name.split()[0]] = med
        jax_b = tt.Backend.JAX
        ctrl.evaluate(0.37, s, ext, backend=jax_b)
        med, mn = _per_call(lambda: ctrl.evaluate(0.37, s, ext, backend=jax_b), calls, repeats, timed)
        row(SECTION, f"ctrl.evaluate, {name}, JAX", "one call, backend=Backend.JAX", med * 1e6, "µs",
            minimum=mn * 1e6, repeats=repeats)
        out[name.split()[0] + "_jax"] = med
    return out


def bench_rotorpy_calls(repeats, quick, row, timed):
    rp = _rotorpy()
    if rp is None:
        row(SECTION, "RotorPyController.update", "one call", "skipped", "", note="RotorPy is not installed")
        return None
    from thrusttrack.integrations.rotorpy import RotorPyController
    qp = rp["quad_params"]
    traj = rp["Circle"](radius=np.array([1.0, 1.0, 0.0]))
    state = {"x": np.array([1.05, 0.02, 0.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, 1788.53)}
    calls = 200 if quick else 1000
    se3 = rp["SE3Control"](qp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = RotorPyController(qp)
    # Successive calls one period apart, as RotorPy's Environment makes them.
    h = ours.h
    clock = {"k": 0}

    def ours_call():
        t = 0.37 + clock["k"] * h
        clock["k"] += 1
        ours.update(t, state, traj.update(t))

    flat = traj.update(0.37)
    tic = time.perf_counter()
    ours_call()   # the flight's first call: its C generated and built (or loaded)
    ours_call()   # the next: the step's C
    first = time.perf_counter() - tic
    m_se3, n_se3 = _per_call(lambda: se3.update(0.37, state, flat), calls, repeats, timed)
    m_ours, n_ours = _per_call(ours_call, calls, repeats, timed)
    m_traj, _ = _per_call(lambda: traj.update(0.37), calls, repeats, timed)
    jx = RotorPyController(qp, controller=ours.controller, backend=tt.Backend.JAX)   # the same law, under XLA
    clock_j = {"k": 0}

    def jax_call():
        t = 0.37 + clock_j["k"] * h
        clock_j["k"] += 1
        jx.update(t, state, traj.update(t))

    jax_call()
    m_jax, n_jax = _per_call(jax_call, calls, repeats, timed)
    row(SECTION, "SE3Control(quad_params).update", "one call (RotorPy baseline)", m_se3 * 1e6, "µs",
        minimum=n_se3 * 1e6, repeats=repeats)
    row(SECTION, "RotorPyController(quad_params).update", "one call (incl. traj.update)", m_ours * 1e6, "µs",
        minimum=n_ours * 1e6, repeats=repeats, note=f"default backend (AUTO); RotorPy's traj.update alone "
                                                    f"{m_traj * 1e6:.1f} µs; first two calls {first:.2f} s")
    row(SECTION, "RotorPyController(..., backend=JAX).update", "one call (incl. traj.update)", m_jax * 1e6, "µs",
        minimum=n_jax * 1e6, repeats=repeats)
    return dict(se3_update_s=m_se3, rotorpy_controller_update_s=m_ours - m_traj, traj_update_s=m_traj,
                rotorpy_controller_jax_update_s=m_jax - m_traj)


def bench_simulate_defaults(nominal_factory, repeats, quick, row, timed):
    """tt.simulate(ctrl, s0, t_final=10, dt=1e-3) with nothing else: the whole call, warm;
    the default backend (AUTO: the generated C when a compiler is found) and Backend.JAX."""
    out = {}
    t_final = 2.0 if quick else 10.0
    fe = tt.trajectories.FigureEight(a=1.0, b=0.5, period=8.0, center=(0, 0, 1))
    s0 = tt.State(p=np.array([1.5, 0.0, 1.0]), v=np.zeros(3), R=np.eye(3), w=np.zeros(3))
    for name, traj in (("analytic FigureEight", fe), ("FromFunction(FigureEight.position)",
                                                       tt.trajectories.FromFunction(fe.position))):
        ctrl = nominal_factory(traj)
        for label, kw in (("", {}), ("backend=Backend.JAX, ", {"backend": tt.Backend.JAX})):
            tic = time.perf_counter()
            ran = tt.simulate(ctrl, s0, t_final=t_final, dt=1e-3, **kw).backend
            first = time.perf_counter() - tic
            med, mn, _ = timed(lambda: tt.simulate(ctrl, s0, t_final=t_final, dt=1e-3, **kw), max(2, repeats - 2), warmup=0)
            row(SECTION, f"tt.simulate defaults, {label}{name}", "simulated s per wall s (warm)", t_final / med, "s/s",
                minimum=t_final / mn, repeats=max(2, repeats - 2),
                note=f"ran {ran}; whole call {med * 1e3:.1f} ms for {t_final:g} s at 1 kHz; first call in this "
                     f"process {first:.2f} s (build or load)")
            out[("jax " if kw else "") + name.split()[0]] = t_final / med
    return out


def bench_environment_run(repeats, quick, row):
    rp = _rotorpy()
    if rp is None:
        return None
    qp = rp["quad_params"]
    x0 = {"x": np.array([1.0, 0.0, 0.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": np.zeros(3), "rotor_speeds": np.full(4, 1788.53)}
    t_final = 2.0 if quick else 10.0
    ts = []
    for _ in range(1 if quick else 2):
        env = rp["Environment"](vehicle=rp["Multirotor"](qp, initial_state=x0), controller=rp["SE3Control"](qp),
                                trajectory=rp["Circle"](radius=np.array([1.0, 1.0, 0.0])), sim_rate=100)
        tic = time.perf_counter()
        env.run(t_final=t_final, plot=False, animate_bool=False, verbose=False)
        ts.append(time.perf_counter() - tic)
    wall = float(np.median(ts))
    row(SECTION, "RotorPy Environment.run, circle @ 100 Hz", "simulated s per wall s", t_final / wall, "s/s",
        repeats=len(ts), note=f"{t_final:g} s in {wall:.2f} s")
    return t_final / wall


def bench_basilisk_step(repeats, quick, row):
    """Python time of TrackingModule.UpdateState per control step, in a real Basilisk run."""
    try:
        from thrusttrack.integrations import basilisk as bsk
    except ImportError as exc:
        row(SECTION, "Basilisk TrackingModule", "per control step", "skipped", "", note=str(exc)[:80])
        return None
    scenario = tt.scenarios.load("nanosat", overrides=[f"simulation.t_final={20.0 if quick else 60.0}"])
    cls = bsk.TrackingModule
    orig = cls.UpdateState
    acc = {"n": 0, "s": 0.0}

    def timed_update(self, *a, **k):
        tic = time.perf_counter()
        try:
            return orig(self, *a, **k)
        finally:
            acc["s"] += time.perf_counter() - tic
            acc["n"] += 1

    init = cls.__init__

    def jax_init(self, *a, **k):   # run_scenario builds the module with its default backend
        init(self, *a, **dict(k, backend=tt.Backend.JAX))

    cls.UpdateState = timed_update
    out = {}
    try:
        for label in ("default", "jax"):
            cls.__init__ = init if label == "default" else jax_init
            per = []
            for _ in range(1 if quick else 2):
                acc.update(n=0, s=0.0)
                bsk.run_scenario(scenario)
                per.append(acc["s"] / max(acc["n"], 1))
            out[label] = float(np.median(per))
            case = "Basilisk TrackingModule.UpdateState" + ("" if label == "default" else ", JAX")
            row(SECTION, case, "Python per control step", out[label] * 1e6, "µs",
                minimum=float(np.min(per)) * 1e6, repeats=len(per),
                note=f"{acc['n']} calls in the last run (nanosat); "
                     + ("default backend (AUTO)" if label == "default" else "backend=Backend.JAX"))
    finally:
        cls.UpdateState = orig
        cls.__init__ = init
    return out["default"]


def bench_cli_commands(repeats, quick, row):
    exe = shutil.which("thrusttrack") or os.path.join(os.path.dirname(sys.executable), "thrusttrack")
    if not os.path.exists(exe):
        row(SECTION, "thrusttrack commands", "wall time", "skipped", "", note="no `thrusttrack` on PATH")
        return None
    out = {}
    n = 2 if quick else max(3, repeats)
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, THRUSTTRACK_CACHE_DIR=os.path.join(tmp, "cache"))
        cmds = {"thrusttrack --help": [exe, "--help"], "thrusttrack scenarios": [exe, "scenarios"],
                "thrusttrack show": [exe, "show", "quadrotor"],
                "thrusttrack run (warm cache)": [exe, "run", "quadrotor", "--quiet"]}
        for name, cmd in cmds.items():
            ts = []
            for k in range(n + (1 if "run" in name else 0)):  # the first run fills the cache
                args = cmd + (["--out", os.path.join(tmp, f"out{k}")] if "run" in name else [])
                tic = time.perf_counter()
                p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=900)
                ts.append(time.perf_counter() - tic)
                if p.returncode != 0:
                    raise RuntimeError(f"{name} failed ({p.returncode}): {p.stderr[-400:]}")
            if "run" in name:
                ts = ts[1:]
            med = float(np.median(ts))
            row(SECTION, name, "wall time", med, "s", minimum=float(np.min(ts)), repeats=len(ts))
            out[name] = med
    return out


ROWS = ("evaluate", "rotorpy", "simulate", "environment", "basilisk", "cli")


def run(nominal_factory, robust_ctrl, repeats, quick, row, timed, rows=ROWS):
    """Section (e) (``rows``: a subset of :data:`ROWS`); returns the numbers the targets are computed from."""
    res = {}
    if "evaluate" in rows:
        res["evaluate"] = bench_evaluate(robust_ctrl, nominal_factory(None), repeats, quick, row, timed)
    if "rotorpy" in rows or "evaluate" in rows:
        res["rotorpy"] = bench_rotorpy_calls(repeats, quick, row, timed)
    if "simulate" in rows:
        res["simulate"] = bench_simulate_defaults(nominal_factory, repeats, quick, row, timed)
    if "environment" in rows or "simulate" in rows:
        res["environment_run"] = bench_environment_run(repeats, quick, row)
    if "basilisk" in rows:
        res["basilisk_step_s"] = bench_basilisk_step(repeats, quick, row)
    if "cli" in rows:
        res["cli"] = bench_cli_commands(repeats, quick, row)
    return res


def ratios(res) -> dict:
    """The targets of issue 14, as ratios within this run."""
    r = {}
    rp = res.get("rotorpy")
    if rp and res.get("evaluate"):
        r["evaluate_nominal_vs_se3control"] = rp["se3_update_s"] / res["evaluate"]["nominal"]
        r["evaluate_robust_vs_se3control"] = rp["se3_update_s"] / res["evaluate"]["robust"]
    if rp:
        r["rotorpy_controller_vs_se3control"] = rp["se3_update_s"] / rp["rotorpy_controller_update_s"]
    if rp and res.get("evaluate"):
        # the same calls under backend=Backend.JAX (reported, no target)
        r["evaluate_nominal_jax_vs_se3control"] = rp["se3_update_s"] / res["evaluate"]["nominal_jax"]
        r["evaluate_robust_jax_vs_se3control"] = rp["se3_update_s"] / res["evaluate"]["robust_jax"]
    if rp:
        r["rotorpy_controller_jax_vs_se3control"] = rp["se3_update_s"] / rp["rotorpy_controller_jax_update_s"]
    if res.get("environment_run") and res.get("simulate"):
        for k, v in res["simulate"].items():
            r[f"simulate_defaults_{k}_vs_environment_run"] = v / res["environment_run"]
    if res.get("basilisk_step_s") is not None:
        r["basilisk_python_per_step_us"] = res["basilisk_step_s"] * 1e6
    for k, v in (res.get("cli") or {}).items():
        r[k.replace("thrusttrack ", "cli_").replace(" (warm cache)", "_warm").replace(" ", "_").replace("-", "") + "_s"] = v
    return r


TARGETS = {  # issue 14; "≤" for the times, "≥" for the ratios
    "evaluate_nominal_vs_se3control": (">=", 20.0),
    "evaluate_robust_vs_se3control": (">=", 5.0),
    "rotorpy_controller_vs_se3control": (">=", 5.0),
    "simulate_defaults_analytic_vs_environment_run": (">=", 100.0),
    "simulate_defaults_FromFunction(FigureEight.position)_vs_environment_run": (">=", 100.0),
    "basilisk_python_per_step_us": ("<=", 50.0),
    "cli_help_s": ("<=", 0.5),
    "cli_scenarios_s": ("<=", 0.5),
    "cli_run_warm_s": ("<=", 3.0),
}

"""thrusttrack benchmark suite, side by side with RotorPy.

    python benchmarks/run.py [--quick] [--json out.json] [--profile]

Sections (docs/benchmarks.md):
  machine  CPU, versions, CPU pressure, the peak FLOP rate (a large f64 matmul)
  (a) law  one jitted call; batches of 1, 100, 1 000, 10 000 states; FLOPs per evaluation
  (b) sim  closed loop, quadrotor, RK4 at 1 kHz (the law at every stage), 10 s:
           1 vehicle, batches of 100 and 1 000; compile time apart from run time
  (c) rotorpy  SE3Control.update per call, Environment.run on a 10 s circle at 100 Hz
           (Crazyflie), and the ratios against thrusttrack (needs thrusttrack[rotorpy])
  (d) cli  time to first result of `thrusttrack run quadrotor`, cold and warm cache
  (e) user the calls a user makes, with their defaults (benchmarks/user_calls.py):
           ctrl.evaluate on one host state, RotorPyController.update, tt.simulate's
           defaults (analytic and FromFunction references), Basilisk's module per step,
           `thrusttrack --help/scenarios/show/run`, side by side with RotorPy
  (f) batch simulate_batch at N = 100, 1 000, 10 000 on the generated C and on XLA, the
           FLOPs of one step, the fraction of the peak, crazyflow side by side
           (benchmarks/batch_perf.py; --crazyflow-python, --plant)
  profile  (--profile) where one closed-loop step's time goes

Every time is the median of repeats (the minimum is printed too); the machine is
shared, so the CPU pressure (/proc/pressure/cpu) before and after is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # noqa: E402  (thrusttrack computes in float64)
import jax.numpy as jnp  # noqa: E402

import thrusttrack as tt  # noqa: E402
from thrusttrack import so3  # noqa: E402
from thrusttrack.batch import simulate_batch  # noqa: E402

ROWS: list[dict] = []

# The targets of issue 5 (2-core CPU, ratios measured in one run).
TARGETS = {
    "law_call_vs_se3control": 20.0,            # one controller call ≥ 20× faster than SE3Control.update
    "one_vehicle_vs_environment_run": 100.0,   # ≥ 100× more simulated s per wall s than Environment.run
    "batch1000_nominal_vehicle_steps_per_s": 1e6,
    "batch1000_robust_vehicle_steps_per_s": 3e5,
    "cli_cold_s": 15.0,
    "cli_warm_s": 5.0,
}


# -- helpers ---------------------------------------------------------------------------

def timed(fn, repeats: int, warmup: int = 1):
    """(median, min, all) seconds of ``fn()`` (which must block until its result is ready)."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - tic)
    return float(np.median(ts)), float(np.min(ts)), ts


def row(section, case, metric, median, unit, *, minimum=None, repeats=None, note=""):
    ROWS.append(dict(section=section, case=case, metric=metric, median=median, min=minimum,
                     unit=unit, repeats=repeats, note=note))
    m = "" if minimum is None else f"(min {_fmt(minimum)})"
    print(f"  {section:8s} {case:34s} {metric:30s} {_fmt(median):>11s} {m:16s} {unit}  {note}", flush=True)


def _fmt(x):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if x == 0 or not np.isfinite(x):
        return f"{x}"
    a = abs(x)
    return f"{x:.3g}" if 1e-3 <= a < 1e5 else f"{x:.3e}"


def cpu_pressure():
    try:
        with open("/proc/pressure/cpu") as fh:
            line = fh.readline().split()
        return {k: float(v) for k, v in (kv.split("=") for kv in line[1:4])}
    except OSError:
        return None


def machine_info():
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "jax": jax.__version__, "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else None,
            "numpy": np.__version__, "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(), "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}
    try:
        import jaxlib
        info["jaxlib"] = jaxlib.__version__
    except ImportError:
        pass
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        keep = ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket", "Socket(s)",
                "Hypervisor vendor", "L2 cache", "L3 cache")
        for line in out.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in keep:
                info[k.strip()] = v.strip()
            if k.strip() == "Flags":
                fl = v.split()
                info["simd"] = [f for f in ("avx2", "fma", "avx512f") if f in fl]
    except (OSError, subprocess.SubprocessError):
        pass
    info["loadavg"] = os.getloadavg()
    info["cpu_pressure_some"] = cpu_pressure()
    return info


def peak_flops(repeats):
    """Measured f64 peak: a 2048² matmul (Eigen, all cores)."""
    n = 2048
    a = jax.random.normal(jax.random.key(0), (n, n), dtype=jnp.float64)
    b = jax.random.normal(jax.random.key(1), (n, n), dtype=jnp.float64)
    mm = jax.jit(lambda x, y: x @ y)
    med, mn, _ = timed(lambda: mm(a, b).block_until_ready(), repeats)
    return 2.0 * n ** 3 / med, 2.0 * n ** 3 / mn


# -- the vehicles and laws ----------------------------------------------------------------

CRAZYFLIE = dict(mass=0.03, inertia=(1.43e-5, 1.43e-5, 2.89e-5))  # rotorpy.vehicles.crazyflie_params
QUAD = dict(mass=0.5, inertia=(0.003, 0.003, 0.005))              # the paper's quadrotor (scenario "quadrotor")
CIRCLE = dict(radius=1.0, period=5.0, center=(0.0, 0.0, 0.0))       # RotorPy's ThreeDCircularTraj default


def crazyflie_params():
    try:
        from rotorpy.vehicles.crazyflie_params import quad_params
        return dict(mass=quad_params["mass"], inertia=(quad_params["Ixx"], quad_params["Iyy"], quad_params["Izz"]))
    except ImportError:
        return CRAZYFLIE


def body(v):
    with warnings.catch_warnings():  # the Crazyflie's moments violate J1 + J2 ≥ J3 by 1 %
        warnings.simplefilter("ignore")
        return tt.RigidBody(mass=v["mass"], inertia=v["inertia"], thrust_axis=(0.0, 0.0, 1.0))


def nominal(vehicle=QUAD, gains=None):
    gains = gains or dict(kp=4.0, kd=2.8, k1=3.0, k2=3.0)
    return tt.Backstepping(body(vehicle), tt.trajectories.Circle(**CIRCLE), forces=[tt.Gravity(9.81)], **gains)


def robust(vehicle=QUAD):
    return tt.Backstepping(body(vehicle), tt.trajectories.Circle(**CIRCLE),
                           forces=[tt.Gravity(9.81), tt.QuadraticDrag(0.15)],
                           kp=4.0, kd=2.8, k1=3.0, k2=3.0,
                           redesign=tt.Redesign(eta=(0.3, 0.3, 0.3, 1e-3), eps=(0.05, 0.05, 0.05, 0.05)),
                           heading=tt.Heading(kphi=4.0, ks=4.0))


def crazyflie_nominal():
    """The nominal law on the Crazyflie with RotorPy SE3Control's position gains
    (kp = m·6.5, kd = m·4.0: the same ω ≈ 2.55 rad/s, ζ ≈ 0.78), k1 = k2 = 3ω."""
    v = crazyflie_params()
    m = v["mass"]
    return nominal(v, dict(kp=m * 6.5, kd=m * 4.0, k1=7.65, k2=7.65))


def start_states(ctrl, n, seed=0):
    """n initial states near the reference at t = 0 (seeded): 0.1 m, 0.1 m/s, ≤ 0.2 rad, 0.1 rad/s."""
    rng = np.random.default_rng(seed)
    ref0 = np.asarray(ctrl.trajectory.derivatives(0.0))
    p = ref0[0] + rng.normal(scale=0.1, size=(n, 3))
    v = ref0[1] + rng.normal(scale=0.1, size=(n, 3))
    R = np.stack([so3.random_rotation(rng, max_angle=0.2) for _ in range(n)])
    w = rng.normal(scale=0.1, size=(n, 3))
    return tt.State(p, v, R, w)


def one(states, i=0):
    return tt.State(*(np.asarray(x)[i] for x in states))


# -- (a) the law ---------------------------------------------------------------------------

def bench_law(name, ctrl, repeats, quick):
    params, traj = ctrl.params, ctrl.trajectory
    t = jnp.asarray(0.37)
    ref = traj.reference(t)
    S = start_states(ctrl, 10_000, seed=1)
    from thrusttrack.laws.extension import start_ext
    E = jax.vmap(lambda s: start_ext(ctrl.desired_force, params, traj, jnp.asarray(0.0), s))(
        tt.State(*(jnp.asarray(x) for x in S)))
    s1 = jax.tree.map(lambda x: jnp.asarray(x)[0], tt.State(*(jnp.asarray(x) for x in S)))
    e1 = jax.tree.map(lambda x: x[0], E)

    # one call: the command (τ, ü, ext rates) of the jitted law, the reference given
    # (RotorPy's SE3Control.update also takes the flat outputs as an argument)
    law_cmd = jax.jit(lambda p, s, e, r: ctrl.law(p, s, e, r)[0])
    jax.block_until_ready(law_cmd(params, s1, e1, ref))
    calls = 300 if quick else 2000

    def many(f, *a):
        def go():
            for _ in range(calls):
                out = f(*a)
            jax.block_until_ready(out)
        return go

    med, mn, _ = timed(many(law_cmd, params, s1, e1, ref), repeats)
    row("a law", name, "one call (params as args)", med / calls * 1e6, "µs", minimum=mn / calls * 1e6, repeats=repeats)
    lat = med / calls
    # the same with the parameters compiled in (what an adapter holding them would do)
    law_fixed = jax.jit(lambda s, e, r: ctrl.law(params, s, e, r)[0])
    jax.block_until_ready(law_fixed(s1, e1, ref))
    med2, mn2, _ = timed(many(law_fixed, s1, e1, ref), repeats)
    row("a law", name, "one call (params compiled in)", med2 / calls * 1e6, "µs", minimum=mn2 / calls * 1e6, repeats=repeats)
    lat = min(lat, med2 / calls)
    # and with the state, (u, u̇), t and the reference packed into one vector, the command
    # returned as one vector: the fewest arguments to dispatch (an adapter's fast path)
    Ref = type(ref)

    def packed(x):
        s = tt.State(x[0:3], x[3:6], x[6:15].reshape(3, 3), x[15:18])
        e = tt.Ext(x[18], x[19], None)
        r = Ref(x[21:36].reshape(5, 3), x[36:45].reshape(3, 3))
        c = ctrl.law(params, s, e, r)[0]   # x[20] = t: packed as an adapter would, unused by the law
        return jnp.concatenate([c.torque, c.thrust_ddot[None]])
    if getattr(e1, "obs", None) is None:
        law_packed = jax.jit(packed)
        x = jnp.concatenate([s1.p, s1.v, s1.R.ravel(), s1.w, jnp.stack([e1.u, e1.u_dot, t]), ref.p.ravel(), ref.h.ravel()])
        jax.block_until_ready(law_packed(x))
        med3, mn3, _ = timed(many(law_packed, x), repeats)
        row("a law", name, "one call (one packed vector)", med3 / calls * 1e6, "µs", minimum=mn3 / calls * 1e6, repeats=repeats)
        lat = min(lat, med3 / calls)
    empty = jax.jit(lambda x: x)
    jax.block_until_ready(empty(t))
    med4, mn4, _ = timed(many(empty, t), repeats)
    row("a law", "jax.jit(lambda x: x)", "one call (the dispatch floor)", med4 / calls * 1e6, "µs", minimum=mn4 / calls * 1e6, repeats=repeats)
    # cost analysis: FLOPs of one evaluation (the command)
    ca = law_cmd.lower(params, t, s1, e1, ref).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    flops = float(ca.get("flops", float("nan")))
    row("a law", name, "FLOPs per evaluation", flops, "flop", note=f"transcendentals {ca.get('transcendentals', 0):.0f} (XLA cost analysis)")
    # batches
    vlaw = jax.jit(lambda p, t, s, e, r: jax.vmap(lambda si, ei: ctrl.law(p, si, ei, r)[0])(s, e))
    thr = {}
    for B in (1, 100, 1000, 10_000):
        sb = tt.State(*(jnp.asarray(np.asarray(x)[:B]) for x in S))
        eb = jax.tree.map(lambda x: x[:B], E)
        f = lambda sb=sb, eb=eb: jax.block_until_ready(vlaw(params, t, sb, eb, ref))  # noqa: E731
        reps = max(3, int(repeats * (3 if B <= 100 else 1)))
        inner = max(1, 2000 // B) if not quick else max(1, 200 // B)

        def go(f=f, inner=inner):
            for _ in range(inner):
                f()
        med, mn, _ = timed(go, reps)
        per = med / inner
        thr[B] = B / per
        row("a law", name, f"batch of {B}: evaluations/s", B / per, "1/s", minimum=B / (mn / inner), repeats=reps,
            note=f"{per / B * 1e9:.0f} ns per state")
    return dict(latency_s=lat, flops=flops, throughput=thr)


# -- (b) the closed loop -------------------------------------------------------------------

def bench_sim(name, ctrl, repeats, quick, sizes=(1, 100, 1000)):
    T = 10.0
    dt = 1e-3
    out = {}
    for B in sizes:
        if B == 1:
            s0 = one(start_states(ctrl, 1, seed=2))
            res = tt.simulate(ctrl, s0, t_final=T, dt=dt, record_every=10)
            compile_t = res.compile_time
            runs = [res.run_time]
            for _ in range(repeats - 1 if not quick else 1):
                runs.append(tt.simulate(ctrl, s0, t_final=T, dt=dt, record_every=10).run_time)
            run_t, run_min = float(np.median(runs)), float(np.min(runs))
            steps = int(round(T / dt))
            ok = res.status.name
            case = f"{name}, 1 vehicle (records 100 Hz)"
            # the same with RK4's stages 2–4 compiled as a loop (less to compile)
            rf = tt.simulate(ctrl, s0, t_final=T, dt=dt, record_every=10, fold_stages=True)
            rf_runs = [rf.run_time] + [tt.simulate(ctrl, s0, t_final=T, dt=dt, record_every=10, fold_stages=True).run_time
                                       for _ in range(1 if quick else repeats - 1)]
            fcase = f"{name}, 1 vehicle, fold_stages=True"
            row("b sim", fcase, "µs per vehicle-step", float(np.median(rf_runs)) / steps * 1e6, "µs",
                minimum=float(np.min(rf_runs)) / steps * 1e6, repeats=len(rf_runs))
            row("b sim", fcase, "compile time", rf.compile_time, "s", repeats=1)
            out["1_folded"] = dict(us_per_vehicle_step=float(np.median(rf_runs)) / steps * 1e6, compile_s=rf.compile_time)
        else:
            Tb = 1.0 if quick else T
            states = start_states(ctrl, B, seed=3)
            res = simulate_batch(ctrl, states, t_final=Tb, dt=dt, summary_only=True, record_every=100)
            compile_t = res.compile_time
            runs = [res.run_time]
            for _ in range((repeats - 1) if B <= 100 else max(1, repeats // 2)):
                runs.append(simulate_batch(ctrl, states, t_final=Tb, dt=dt, summary_only=True, record_every=100).run_time)
            run_t, run_min = float(np.median(runs)), float(np.min(runs))
            steps = int(round(Tb / dt)) * B
            ok = f"{int(np.sum(res.ok))}/{B} OK"
            case = f"{name}, batch of {B} (summary only)"
        row("b sim", case, "vehicle-steps/s", steps / run_t, "1/s", minimum=steps / run_min, repeats=len(runs), note=ok)
        row("b sim", case, "simulated s per wall s", steps * dt / run_t, "s/s", repeats=len(runs))
        row("b sim", case, "µs per vehicle-step", run_t / steps * 1e6, "µs", minimum=run_min / steps * 1e6, repeats=len(runs))
        row("b sim", case, "compile time", compile_t, "s", repeats=1)
        out[B] = dict(vehicle_steps_per_s=steps / run_t, sim_s_per_wall_s=steps * dt / run_t, compile_s=compile_t,
                      us_per_vehicle_step=run_t / steps * 1e6)
    return out


# -- (c) RotorPy --------------------------------------------------------------------------

def bench_rotorpy(repeats, quick):
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.environments import Environment
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        print("\n  (c) RotorPy is not installed: the baseline rows are skipped.\n"
              "      Install it with:  pip install thrusttrack[rotorpy]\n", flush=True)
        return None
    traj = ThreeDCircularTraj(radius=np.array([1.0, 1.0, 0.0]))
    ctl = SE3Control(quad_params)
    state = {"x": np.array([1.05, 0.02, 0.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3)}
    flat = traj.update(0.37)
    calls = 300 if quick else 2000

    def go():
        for _ in range(calls):
            ctl.update(0.37, state, flat)
    med, mn, _ = timed(go, repeats)
    row("c rotorpy", "SE3Control.update", "one call", med / calls * 1e6, "µs", minimum=mn / calls * 1e6, repeats=repeats)
    x0 = {"x": np.array([1.0, 0.0, 0.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": np.zeros(3), "rotor_speeds": np.full(4, 1788.53)}
    ts = []
    n_env = 1 if quick else max(2, repeats // 2)
    for _ in range(n_env):
        env = Environment(vehicle=Multirotor(quad_params, initial_state=x0), controller=SE3Control(quad_params),
                          trajectory=traj, sim_rate=100)
        tic = time.perf_counter()
        res = env.run(t_final=10, plot=False, animate_bool=False, verbose=False)
        ts.append(time.perf_counter() - tic)
    wall, wmin = float(np.median(ts)), float(np.min(ts))
    err = float(np.linalg.norm(res["state"]["x"][-1] - res["flat"]["x"][-1]))
    row("c rotorpy", "Environment.run, circle 10 s @ 100 Hz", "simulated s per wall s", 10.0 / wall, "s/s",
        minimum=None, repeats=n_env, note=f"wall {wall:.2f} s (min {wmin:.2f}); final error {err * 100:.2f} cm")
    row("c rotorpy", "Environment.run, circle 10 s @ 100 Hz", "µs per step", wall / 1000 * 1e6, "µs", repeats=n_env)
    return dict(se3_update_s=med / calls, env_sim_s_per_wall_s=10.0 / wall, env_wall_s=wall)


def bench_one_vehicle_vs_rotorpy(repeats, quick):
    """thrusttrack on RotorPy's case: the Crazyflie on the 10 s circle, nominal law, 1 kHz RK4."""
    ctrl = crazyflie_nominal()
    s0 = tt.State(np.array([1.0, 0.0, 0.0]), np.zeros(3), np.eye(3), np.zeros(3))
    res = tt.simulate(ctrl, s0, t_final=10.0, dt=1e-3, record_every=10)
    runs = [res.run_time] + [tt.simulate(ctrl, s0, t_final=10.0, dt=1e-3, record_every=10).run_time
                             for _ in range(max(2, repeats - 1))]
    med, mn = float(np.median(runs)), float(np.min(runs))
    note = f"{res.status.name}; final error {res.position_error[-1] * 100:.2g} cm; compile {res.compile_time:.1f} s"
    row("b sim", "Crazyflie circle 10 s, nominal, 1 vehicle", "simulated s per wall s", 10.0 / med, "s/s",
        minimum=10.0 / mn, repeats=len(runs), note=note)
    row("b sim", "Crazyflie circle 10 s, nominal, 1 vehicle", "µs per step (4 law evals + plant)", med / 1e4 * 1e6, "µs",
        minimum=mn / 1e4 * 1e6, repeats=len(runs))
    return dict(sim_s_per_wall_s=10.0 / med, us_per_step=med / 1e4 * 1e6, compile_s=res.compile_time)


# -- (d) the CLI ----------------------------------------------------------------------------

def bench_cli(repeats, quick):
    exe = shutil.which("thrusttrack") or os.path.join(os.path.dirname(sys.executable), "thrusttrack")
    if not os.path.exists(exe):
        row("d cli", "thrusttrack run quadrotor", "time to first result", "TODO", "s",
            note="no `thrusttrack` command on PATH (the CLI is not installed)")
        return None
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        def once(cache_dir, out_dir):
            env = dict(os.environ, THRUSTTRACK_CACHE_DIR=cache_dir)
            tic = time.perf_counter()
            p = subprocess.run([exe, "run", "quadrotor", "--out", out_dir, "--quiet"], env=env,
                               capture_output=True, text=True, timeout=900)
            wall = time.perf_counter() - tic
            if p.returncode != 0:
                raise RuntimeError(f"thrusttrack run failed ({p.returncode}): {p.stderr[-500:]}")
            figs = sorted(f for f in os.listdir(out_dir) if f.endswith(".png"))
            return wall, figs

        colds, warms = [], []
        for k in range(1 if quick else 2):
            cache = os.path.join(tmp, f"cache{k}")
            w, figs = once(cache, os.path.join(tmp, f"cold{k}"))
            colds.append(w)
            for j in range(1 if quick else max(2, repeats // 2)):
                w2, _ = once(cache, os.path.join(tmp, f"warm{k}_{j}"))
                warms.append(w2)
        env = dict(os.environ)
        tic = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import thrusttrack"], env=env, check=True, timeout=300)
        imp = time.perf_counter() - tic
        note = f"figures: {', '.join(figs)}"
        row("d cli", "thrusttrack run quadrotor, cold cache", "time to first result", float(np.median(colds)), "s",
            minimum=float(np.min(colds)), repeats=len(colds), note=note)
        row("d cli", "thrusttrack run quadrotor, warm cache", "time to first result", float(np.median(warms)), "s",
            minimum=float(np.min(warms)), repeats=len(warms))
        row("d cli", "python -c 'import thrusttrack'", "wall time (floor of the above)", imp, "s", repeats=1)
        out = dict(cold_s=float(np.median(colds)), warm_s=float(np.median(warms)), import_s=imp)
    return out


# -- main -------------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, 1 s horizons for the batches (a smoke run)")
    ap.add_argument("--json", metavar="PATH", help="write all rows, ratios and the machine info as JSON")
    ap.add_argument("--repeats", type=int, default=None, help="repeats per measurement (default 5, quick 2)")
    ap.add_argument("--sections", default="a,b,c,d,e,f", help="comma list of a,b,c,d,e,f (default all)")
    ap.add_argument("--user-rows", default=None, help="section (e) only: comma list of evaluate,rotorpy,simulate,"
                    "environment,basilisk,cli (default all; simulate brings environment, its baseline)")
    ap.add_argument("--profile", action="store_true", help="also break one closed-loop step into its parts")
    ap.add_argument("--crazyflow-python", default=None, help="section (f): a Python with crazyflow 0.4.0 "
                    "(default: this one, if it has crazyflow; else the crazyflow rows are skipped)")
    ap.add_argument("--plant", default="rigid", help="section (f): the batch's plant (batch_perf.PLANTS), or "
                    "'rotors': the rotor-level plant (simulate_rotors_batch) and RotorPy's Environment.run")
    args = ap.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 5)
    sections = set(args.sections.split(","))

    info = machine_info()
    print("thrusttrack benchmarks" + (" (quick)" if args.quick else ""))
    for k in ("Model name", "CPU(s)", "Thread(s) per core", "Hypervisor vendor", "simd", "jax", "jaxlib", "numpy",
              "python", "loadavg", "cpu_pressure_some"):
        print(f"  {k:20s} {info.get(k)}")
    pk, pk_max = peak_flops(repeats)
    info["peak_flops_matmul"] = pk
    row("machine", "f64 matmul 2048² (Eigen, all cores)", "peak FLOP rate", pk, "flop/s", minimum=None, repeats=repeats,
        note=f"best {pk_max:.3g}")

    res = {}
    if "a" in sections:
        print("\n(a) controller evaluation")
        res["law_nominal"] = bench_law("nominal (quadrotor, gravity)", nominal(), repeats, args.quick)
        res["law_robust"] = bench_law("robust (drag, redesign, heading)", robust(), repeats, args.quick)
        for key in ("law_nominal", "law_robust"):
            r = res[key]
            frac = r["flops"] * r["throughput"][10_000] / pk
            row("a law", key.replace("law_", ""), "fraction of peak (B = 10 000)", frac, "",
                note=f"{r['flops']:.0f} flop × {r['throughput'][10_000]:.3g}/s ÷ {pk:.3g} flop/s")
    if "b" in sections:
        print("\n(b) closed-loop simulation (RK4, dt = 1 ms, the law at every stage, 10 s)")
        res["sim_nominal"] = bench_sim("nominal", nominal(), repeats, args.quick)
        res["sim_robust"] = bench_sim("robust", robust(), repeats, args.quick)
        res["sim_crazyflie"] = bench_one_vehicle_vs_rotorpy(repeats, args.quick)
        if "a" in sections:
            for key, law_key in (("sim_nominal", "law_nominal"), ("sim_robust", "law_robust")):
                flop_step = 4 * res[law_key]["flops"]
                frac = flop_step * res[key][1000]["vehicle_steps_per_s"] / pk
                row("b sim", key.replace("sim_", "") + ", batch of 1000", "fraction of peak (law only)", frac, "",
                    note=f"4 × {res[law_key]['flops']:.0f} flop per vehicle-step")
    if "c" in sections:
        print("\n(c) the baseline: RotorPy")
        res["rotorpy"] = bench_rotorpy(repeats, args.quick)
    if "d" in sections:
        print("\n(d) time to first result of the CLI")
        res["cli"] = bench_cli(repeats, args.quick)

    if "e" in sections:
        import user_calls
        print("\n(e) the calls a user makes, with their defaults")
        factory = lambda traj: tt.Backstepping(body(QUAD), traj if traj is not None else tt.trajectories.Circle(**CIRCLE),
                                               forces=[tt.Gravity(9.81)], kp=4.0, kd=2.8, k1=3.0, k2=3.0)
        rows = tuple(args.user_rows.split(",")) if args.user_rows else user_calls.ROWS
        res["user"] = user_calls.run(factory, robust(), repeats, args.quick, row, timed, rows=rows)

    if "f" in sections:
        import batch_perf
        print("\n(f) batches that use the machine (issue 24), side by side with crazyflow")
        res["batch"] = batch_perf.run(repeats, args.quick, row, pk, args.crazyflow_python, args.plant)

    ratios = {}
    rp = res.get("rotorpy")
    if rp and "law_nominal" in res:
        ratios["law_call_vs_se3control"] = rp["se3_update_s"] / res["law_nominal"]["latency_s"]
        ratios["law_call_vs_se3control (robust law)"] = rp["se3_update_s"] / res["law_robust"]["latency_s"]
    if rp and "sim_crazyflie" in res:
        ratios["one_vehicle_vs_environment_run"] = res["sim_crazyflie"]["sim_s_per_wall_s"] / rp["env_sim_s_per_wall_s"]
    if "sim_nominal" in res:
        ratios["batch1000_nominal_vehicle_steps_per_s"] = res["sim_nominal"][1000]["vehicle_steps_per_s"]
        ratios["batch1000_robust_vehicle_steps_per_s"] = res["sim_robust"][1000]["vehicle_steps_per_s"]
    if res.get("cli"):
        ratios["cli_cold_s"] = res["cli"]["cold_s"]
        ratios["cli_warm_s"] = res["cli"]["warm_s"]
    print("\nagainst the targets")
    verdict = {}
    for k, v in ratios.items():
        tk = k.split(" (")[0]
        target = TARGETS.get(tk)
        if target is None:
            print(f"  {k:44s} {_fmt(v):>10s}")
            continue
        met = v <= target if tk.startswith("cli") else v >= target
        verdict[k] = met
        print(f"  {k:44s} {_fmt(v):>10s}   target {'≤' if tk.startswith('cli') else '≥'} {_fmt(target):8s} {'met' if met else 'MISSED'}")
    if res.get("user"):
        import user_calls
        for k, v in user_calls.ratios(res["user"]).items():
            op, target = user_calls.TARGETS.get(k, (None, None))
            if target is None:
                print(f"  {k:44s} {_fmt(v):>10s}")
                continue
            met = v <= target if op == "<=" else v >= target
            verdict[k] = met
            print(f"  {k:44s} {_fmt(v):>10s}   target {'≤' if op == '<=' else '≥'} {_fmt(target):8s} {'met' if met else 'MISSED'}")
        ratios.update(user_calls.ratios(res["user"]))
    info["cpu_pressure_some_after"] = cpu_pressure()
    info["loadavg_after"] = os.getloadavg()
    print(f"\n  CPU pressure before {info['cpu_pressure_some']}, after {info['cpu_pressure_some_after']}")

    if args.profile:
        import profile_step
        print("\nprofile: one closed-loop step, parts timed alone (interleaved rounds, min and median)")
        info["profile"] = profile_step.run(repeats=max(5, repeats), quick=args.quick, row=row)

    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": info, "rows": ROWS, "ratios": ratios, "targets": TARGETS, "met": verdict,
                       "quick": args.quick, "repeats": repeats, "results": _jsonable(res)}, fh, indent=2)
        print(f"\nwrote {args.json}")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


if __name__ == "__main__":
    main()

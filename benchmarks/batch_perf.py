"""Section (f) of run.py: batches that use the machine (issue 24), side by side with crazyflow.

* the machine's float64 peak (run.peak_flops: a 2048² matmul in XLA, median of repeats);
* the FLOPs of one closed-loop step of today's program (XLA's cost analysis of one RK4
  step and its summary fold, for one vehicle: the unit every batch repeats);
* ``simulate_batch(summary_only=True)``, nominal law on the rigid-body plant (the
  quadrotor scenario's law on RotorPy's circle), RK4 at 1 kHz, float64, N = 100, 1 000,
  10 000, with ``backend="c"`` (the generated C over lanes, every core) and ``"jax"`` (XLA);
* crazyflow 0.4.0 in the same run (benchmarks/crazyflow_bench.py), in the interpreter given
  by ``--crazyflow-python`` (crazyflow pins its own jax), or skipped with the reason;
* the ratios of issue 24 item 4.

``plant``: the plant of the batch, a name in :data:`PLANTS` ("rigid" is the controller's own
model), or ``"rotors"``: the rotor-level plant (:func:`rotor_run`, issue 24 items 4 and 6),
``simulate_rotors_batch`` on RotorPy's Crazyflie under RotorPyController's design (100 Hz,
RK4 at 2 kHz: 20 substeps per control sample), C and XLA at N = 100, 1 000, 10 000, the FLOPs
of one control sample, the fraction of the peak, and RotorPy's own ``Environment.run`` on
the same physics and controller (one vehicle) side by side.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

import jax
import jax.numpy as jnp

HERE = os.path.dirname(os.path.abspath(__file__))

# plant name -> (controller, N) -> the ``plants=`` argument of simulate_batch (None: the model)
PLANTS = {"rigid": lambda ctrl, n: None}

TARGETS = {"fraction_of_peak": 0.25, "vs_crazyflow_equal_numerics": 3.0, "vs_crazyflow_default_per_vehicle_s": 1.0}


def step_flops(ctrl):
    """XLA's cost analysis of one closed-loop step (RK4, 4 law evaluations, the fold) of one vehicle."""
    from thrusttrack import summary as sm
    from thrusttrack.laws.extension import project
    from thrusttrack.simulate import RunSpec
    from thrusttrack.simulate.driver import default_plant
    from thrusttrack.simulate.integrator import loop_body, record_dict, reference_at
    import run as R

    plant = default_plant(ctrl)
    s0 = R.one(R.start_states(ctrl, 1))
    s0 = jax.tree.map(jnp.asarray, s0)
    e0 = ctrl.initial_ext(0.0, s0)
    spec = RunSpec(n_records=1, record_every=1, n_sub=0)
    J_inv = jnp.linalg.inv(plant.body.inertia)

    def one(params, traj, carry, acc, fold):
        _, adv, _ = loop_body(ctrl.law, params, traj, plant, J_inv, jnp.asarray(0.0), jnp.asarray(1e-3), spec)
        X, alive = carry[0], carry[1]
        carry, (t, ref, cmd, diag, applied) = adv(carry, jnp.asarray(7, jnp.int32))
        if not fold:
            return carry
        return carry, sm.fold(acc, record_dict(t, X, ref, cmd, diag, applied, traj), alive, 0.01, jnp)

    carry = ((s0, project(e0, plant.limits)), jnp.asarray(True), jnp.asarray(jnp.nan), reference_at(ctrl.trajectory, 0.0))
    acc = sm.fold_init(jnp, jnp.float64)
    out = []
    for fold in (False, True):
        ca = jax.jit(one, static_argnums=4).lower(ctrl.params, ctrl.trajectory, carry, acc, fold).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        out.append((float(ca.get("flops", float("nan"))), float(ca.get("transcendentals", 0.0))))
    return out   # [(flops, transcendentals) of the step alone, of the step with the summary fold]


def thrusttrack_batch(ctrl, n, T, backend, repeats, plant="rigid"):
    import run as R
    from thrusttrack.batch import simulate_batch
    states = R.start_states(ctrl, n, seed=3)
    plants = PLANTS[plant](ctrl, n)
    kw = dict(t_final=T, dt=1e-3, summary_only=True, backend=backend, plants=plants)
    first = simulate_batch(ctrl, states, **kw)
    runs = [simulate_batch(ctrl, states, **kw).run_time for _ in range(repeats)]
    med = float(np.median(runs))
    steps = int(round(T / 1e-3)) * n
    return dict(vehicle_steps_per_s=steps / med, best=steps / float(np.min(runs)), sim_s_per_wall_s=steps * 1e-3 / med,
                first_call_s=first.compile_time + first.run_time, compile_s=first.compile_time,
                ok=int(np.sum(first.ok)), repeats=len(runs))


def crazyflow(python, n, steps, repeats, config):
    """crazyflow_bench.py's JSON, or a dict with ``skipped``: the reason."""
    if not python:
        try:
            import crazyflow  # noqa: F401
            python = sys.executable
        except ImportError:
            return {"skipped": "crazyflow is not installed here (pip install 'thrusttrack[bench]', or give "
                               "--crazyflow-python: an interpreter with crazyflow 0.4.0)"}
    cmd = [python, os.path.join(HERE, "crazyflow_bench.py"), str(n), str(steps), str(repeats), config]
    with tempfile.TemporaryDirectory() as tmp:   # MuJoCo writes MUJOCO_LOG.TXT into the working directory
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, cwd=tmp)
    if p.returncode != 0:
        return {"skipped": f"crazyflow_bench.py failed ({p.returncode}): {p.stderr.strip().splitlines()[-1:]}"}
    return json.loads(p.stdout.strip().splitlines()[-1])


def run(repeats, quick, row, peak, crazyflow_python=None, plant="rigid"):
    if plant == "rotors":
        return rotor_run(repeats, quick, row, peak)
    import run as R
    ctrl = R.nominal()
    (flops, trans), (flops_fold, _) = step_flops(ctrl)
    # the fraction of the peak counts the step alone (the count), not the summary's fold
    row("f batch", "nominal, one RK4 step", "FLOPs per vehicle-step", flops, "flop",
        note=f"XLA cost analysis; transcendentals {trans:.0f}; with the summary fold {flops_fold:.0f}")
    out = {"flops_per_step": flops, "flops_per_step_with_fold": flops_fold, "peak": peak, "plant": plant, "thrusttrack": {}, "crazyflow": {}}
    sizes = ((100, 1.0), (1000, 1.0), (10_000, 0.5 if quick else 1.0))
    for n, T in sizes:
        for backend in ("c", "jax"):
            if quick and backend == "jax" and n == 10_000:
                continue
            r = thrusttrack_batch(ctrl, n, T, backend, max(2, repeats // 2 if n == 10_000 else repeats), plant)
            out["thrusttrack"][f"{backend}_{n}"] = r
            case = f"thrusttrack {backend.upper()}, N = {n} ({plant})"
            row("f batch", case, "vehicle-steps/s", r["vehicle_steps_per_s"], "1/s", minimum=r["best"],
                repeats=r["repeats"], note=f"{r['ok']}/{n} OK; first call {r['first_call_s']:.2f} s")
            row("f batch", case, "fraction of peak", flops * r["vehicle_steps_per_s"] / peak, "",
                note=f"{flops:.0f} flop × steps/s ÷ {peak:.3g} flop/s")
    cf_steps = {"default": 250 if quick else 500, "f64-rk4-1k": 500 if quick else 1000}
    for n, configs in ((100, ("default",)), (1000, ("default",)), (10_000, ("default", "f64-rk4-1k"))):
        for cfg in configs:
            r = crazyflow(crazyflow_python, n, cf_steps[cfg], max(2, repeats // 2), cfg)
            out["crazyflow"][f"{cfg}_{n}"] = r
            if "skipped" in r:
                row("f batch", f"crazyflow {cfg}, N = {n}", "skipped", r["skipped"], "")
                print(f"  (crazyflow skipped: {r['skipped']})")
                break
            row("f batch", f"crazyflow {cfg}, N = {n}", "vehicle-steps/s", r["vehicle_steps_per_s"], "1/s",
                repeats=max(2, repeats // 2), note=f"{r['dtype']}, {r['integrator']}, {r['freq']} Hz; "
                f"{r['sim_s_per_wall_s']:.3g} vehicle-s per s; jax {r['jax']}")
        else:
            continue
        break
    c10 = out["thrusttrack"]["c_10000"]
    ratios = {"fraction_of_peak": flops * c10["vehicle_steps_per_s"] / peak}
    cf = out["crazyflow"]
    if "f64-rk4-1k_10000" in cf and "skipped" not in cf["f64-rk4-1k_10000"]:
        ratios["vs_crazyflow_equal_numerics"] = c10["vehicle_steps_per_s"] / cf["f64-rk4-1k_10000"]["vehicle_steps_per_s"]
    if "default_10000" in cf and "skipped" not in cf["default_10000"]:
        ratios["vs_crazyflow_default_per_vehicle_s"] = c10["sim_s_per_wall_s"] / cf["default_10000"]["sim_s_per_wall_s"]
    if "jax_10000" in out["thrusttrack"]:
        ratios["c_vs_xla_10000"] = c10["vehicle_steps_per_s"] / out["thrusttrack"]["jax_10000"]["vehicle_steps_per_s"]
    out["ratios"] = ratios
    for k, v in ratios.items():
        t = TARGETS.get(k)
        print(f"  {k:44s} {v:10.3g}" + ("" if t is None else f"   target ≥ {t:g} {'met' if v >= t else 'MISSED'}"))
    return out


# -- the rotor-level plant (``--plant rotors``) ------------------------------------------

def rotor_setup():
    """(RotorControl, plant, Hover trajectory, start states factory, RotorPyController, CF params)."""
    import warnings
    import thrusttrack as tt
    from thrusttrack import so3
    from thrusttrack.integrations.rotorpy import RotorPyController
    from thrusttrack.rotors import RotorParams
    from thrusttrack.rotors.loop import RotorPlant
    from rotorpy.vehicles.crazyflie_params import quad_params as CF

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rpc = RotorPyController(CF, backend="jax", sample_rate=100.0)
    ctrl = rpc.rotor_control()
    plant = RotorPlant(RotorParams.from_rotorpy(CF))
    target = np.array([0.0, 0.0, 1.0])

    def states(n, seed=3):
        out = []
        for i in range(n):
            rng = np.random.default_rng([seed, i])
            d = rng.normal(size=3)
            p = target + d / np.linalg.norm(d) * 0.5 * rng.uniform() ** (1 / 3)
            out.append(tt.State(p, np.zeros(3), so3.random_rotation(rng, max_angle=np.radians(30.0)), np.zeros(3)))
        return out

    return ctrl, plant, tt.trajectories.Hover(target), states, rpc, CF


def rotor_sample_flops(ctrl, plant, traj, s0):
    """XLA's cost analysis of one control sample of one vehicle (the controller, the mixer, the
    record, its fold and the 20 RK4 substeps written out: XLA counts a loop's body once), and
    of one RK4 substep alone."""
    from thrusttrack import summary as sm
    from thrusttrack.rotors.dynamics import rotor_rk4
    from thrusttrack.rotors import RotorState
    from thrusttrack.rotors.sample import initial_inner, sample_fn

    dt, n_sub = 1.0 / (20.0 * ctrl.sample_rate), 20
    rp = plant.params
    hover = np.sqrt(float(rp.mass) * float(rp.gravity) / (rp.n_rotors * float(rp.k_eta)))
    x0 = RotorState(*(jnp.asarray(x) for x in s0), jnp.full(rp.n_rotors, hover))
    J_inv = jnp.linalg.inv(plant.params.inertia)

    def one(params, consts, traj, plant, inner, acc):
        step = sample_fn(ctrl.law, ctrl.desired_force, ctrl.layout, params, consts, traj, plant, J_inv,
                         jnp.asarray(0.0), jnp.asarray(dt), n_sub, unroll=n_sub)
        alive = inner[1]
        inner, rec = step(inner, jnp.asarray(7, jnp.int32), None, jnp.asarray(True))
        return inner, sm.fold(acc, rec, alive, 0.01, jnp)

    def cost(fn, *args):
        ca = jax.jit(fn).lower(*args).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return float(ca.get("flops", float("nan"))), float(ca.get("transcendentals", 0.0))

    inner = initial_inner(ctrl.layout, x0)
    sample = cost(one, ctrl.params, ctrl.consts, traj, plant, inner, sm.fold_init(jnp, jnp.float64))
    sub = cost(lambda pl, x: rotor_rk4(pl.params, x, x.speeds, pl.wind, dt, J_inv), plant, x0)
    return sample, sub


def rotor_batch(ctrl, plant, traj, states, n, T, backend, repeats):
    from thrusttrack.rotors.loop import simulate_rotors_batch
    s = states(n)
    kw = dict(t_final=T, summary_only=True, backend=backend)
    _, alive, _, ct, rt = simulate_rotors_batch(ctrl, traj, plant, s, **kw)
    runs = [simulate_rotors_batch(ctrl, traj, plant, s, **kw)[4] for _ in range(repeats)]
    med = float(np.median(runs))
    samples = int(round(T * ctrl.sample_rate)) * n
    return dict(vehicle_samples_per_s=samples / med, best=samples / float(np.min(runs)),
                vehicle_substeps_per_s=20 * samples / med, sim_s_per_wall_s=n * T / med,
                first_call_s=ct + rt, compile_s=ct, ok=int(np.sum(alive)), repeats=len(runs))


def rotorpy_environment(rpc, CF, T, repeats):
    """RotorPy's Environment.run (its Multirotor, solve_ivp at its defaults, 100 Hz) flying
    the same controller (RotorPyController, its default back end) on the same vehicle."""
    import time
    import warnings
    import thrusttrack as tt
    from rotorpy.environments import Environment
    from rotorpy.vehicles.multirotor import Multirotor
    from thrusttrack.integrations.rotorpy import RotorPyController, RotorPyTrajectory, initial_state

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctl = RotorPyController(CF, sample_rate=100.0)
    s0 = tt.State([0.2, -0.1, 0.8], np.zeros(3), np.eye(3), np.zeros(3))
    ts = []
    for _ in range(repeats):
        ctl.reset()
        env = Environment(vehicle=Multirotor(CF, initial_state=initial_state(s0, CF), control_abstraction="cmd_motor_speeds"),
                          controller=ctl, trajectory=RotorPyTrajectory(tt.trajectories.Hover([0.0, 0.0, 1.0])),
                          sim_rate=100.0)
        tic = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            env.run(t_final=T, terminate=False, plot=False, animate_bool=False, verbose=False)
        ts.append(time.perf_counter() - tic)
    wall = float(np.median(ts))
    return dict(sim_s_per_wall_s=T / wall, wall_s=wall, min_wall_s=float(np.min(ts)), repeats=repeats,
                controller_backend=str(ctl.backend))


def rotor_run(repeats, quick, row, peak):
    """Section (f) on the rotor plant (``--plant rotors``)."""
    import os
    ctrl, plant, traj, states, rpc, CF = rotor_setup()
    (flops, trans), (sub_flops, _) = rotor_sample_flops(ctrl, plant, traj, states(1)[0])
    row("f rotors", "one control sample (20 RK4 substeps)", "FLOPs per vehicle-sample", flops, "flop",
        note=f"XLA cost analysis, substeps written out; transcendentals {trans:.0f}; one substep {sub_flops:.0f}")
    out = {"plant": "rotors", "flops_per_sample": flops, "flops_per_substep": sub_flops, "peak": peak,
           "thrusttrack": {}, "loadavg_before": os.getloadavg()}
    sizes = ((100, 1.0), (1000, 1.0), (10_000, 0.5 if quick else 1.0))
    for n, T in sizes:
        for backend in ("c", "jax"):
            r = rotor_batch(ctrl, plant, traj, states, n, T, backend, max(2, repeats // 2 if n == 10_000 else repeats))
            out["thrusttrack"][f"{backend}_{n}"] = r
            case = f"rotors {backend.upper()}, N = {n}"
            row("f rotors", case, "vehicle-samples/s", r["vehicle_samples_per_s"], "1/s", minimum=r["best"],
                repeats=r["repeats"], note=f"{r['ok']}/{n} alive; ×20 substeps = {r['vehicle_substeps_per_s']:.3g} "
                f"RK4 steps/s; {r['sim_s_per_wall_s']:.3g} vehicle-s per s; first call {r['first_call_s']:.2f} s")
            row("f rotors", case, "fraction of peak", flops * r["vehicle_samples_per_s"] / peak, "",
                note=f"{flops:.0f} flop × samples/s ÷ {peak:.3g} flop/s")
    env = rotorpy_environment(rpc, CF, 2.0 if quick else 5.0, 2 if quick else 3)
    out["rotorpy_environment"] = env
    row("f rotors", "RotorPy Environment.run, 1 vehicle", "vehicle-s per wall s", env["sim_s_per_wall_s"], "s/s",
        repeats=env["repeats"], note=f"RotorPyController ({env['controller_backend']}), Multirotor, solve_ivp defaults")
    th = out["thrusttrack"]
    ratios = {f"c_vs_xla_{n}": th[f"c_{n}"]["vehicle_samples_per_s"] / th[f"jax_{n}"]["vehicle_samples_per_s"]
              for n, _ in sizes}
    ratios["fraction_of_peak_c_10000"] = flops * th["c_10000"]["vehicle_samples_per_s"] / peak
    ratios["fraction_of_peak_xla_10000"] = flops * th["jax_10000"]["vehicle_samples_per_s"] / peak
    ratios["c_10000_vs_environment_run_per_vehicle_s"] = th["c_10000"]["sim_s_per_wall_s"] / env["sim_s_per_wall_s"]
    out["ratios"] = ratios
    out["loadavg_after"] = os.getloadavg()
    for k, v in ratios.items():
        print(f"  {k:44s} {v:10.3g}")
    return out

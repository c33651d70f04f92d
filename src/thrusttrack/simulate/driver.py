"""The driver: :func:`simulate` validates on the host, runs the compiled loop (in
chunks when progress is reported) and returns a :class:`thrusttrack.SimResult`."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import summary as sm
from ..backend import Backend, build_or_fallback, coerce_backend
from ..body import State, check_state
from ..checks import check_reference, check_step
from ..compile_cache import PROGRAMS
from ..errors import ParameterError
from ..laws.erg import erg_records
from ..laws.extension import ERG_HELD, Ext, coerce_ext
from ..laws.observer import ObserverState, estimate
from ..plant import Limits, Plant
from ..result import SimResult
from ..runsize import check_spec as check_run_size
from .integrator import run_folded_jit, run_jit
from .spec import RunSpec

__all__ = ["simulate", "default_plant", "observer_estimates", "default_record_every", "RECORD_DT"]

RECORD_DT = 0.01     # s: simulate's default record spacing
SETTLE_TOL = 0.01    # m: the settle tolerance of the summary folded in the loop (SimResult.summary's default)


def default_record_every(dt, control_rate=None) -> int:
    """Steps (continuous) or samples (``control_rate``) per record for records every
    :data:`RECORD_DT`: round(RECORD_DT / period), at least 1 (every step when the
    period is RECORD_DT or longer). Invalid dt / control_rate give 1 (RunSpec.make names them)."""
    try:
        period = float(dt) if control_rate is None else 1.0 / float(control_rate)
    except (TypeError, ValueError, ZeroDivisionError):
        return 1
    if not (np.isfinite(period) and period > 0.0) or period >= RECORD_DT:
        return 1
    return max(1, int(round(RECORD_DT / period)))


def default_plant(controller, disturbance=None, limits=None) -> Plant:
    """The plant that matches the controller's model exactly."""
    return Plant(body=controller.body, forces=controller.forces, torques=controller.torques,
                 disturbance=disturbance, limits=limits)


def _same_limits(a, b) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
               for k in ("torque_max", "thrust_min", "thrust_max"))


def _plant_with(plant, disturbance, limits):
    """``simulate(plant=..., limits=...)``: the limits are the plant's. Given on a plant
    without limits, the plant gets them; equal to the plant's own, nothing changes;
    different: a ParameterError naming ``limits``. A ``disturbance`` with a plant is refused
    (it is the plant's: give it in the Plant)."""
    if disturbance is not None:
        raise ParameterError("disturbance", "with plant= the disturbance is the plant's: give "
                             "tt.Plant(..., disturbance=...), or omit plant")
    if limits is None:
        return plant
    if not isinstance(limits, Limits):
        raise ParameterError("limits", "must be a tt.Limits(...) or None", limits)
    if plant.limits is None:
        return dataclasses.replace(plant, limits=limits)
    if not _same_limits(plant.limits, limits):
        raise ParameterError("limits", "differ from the plant's own limits (plant.limits); the limits are the "
                             "plant's: give them once, in the Plant or as limits=", limits)
    return plant


def simulate(controller, state0, *, t_final, dt, t0=0.0, ext0=None, plant: Plant | None = None,
             disturbance=None, limits=None, control_rate=None, record_every: int | None = None,
             progress=None, fold_stages: bool = False, backend=Backend.AUTO) -> SimResult:
    """Simulate the closed loop of ``controller`` and a plant.

    Parameters
    ----------
    controller : a thrusttrack controller (``Backstepping`` or a baseline)
    state0 : State, the initial vehicle state
    t_final, dt : s. The horizon is rounded up to whole records.
    ext0 : (u, u̇) initial thrust states, or an Ext (with the observer state); default
        ((Re)ᵀ g_d, 0) at t0. With an observer and a pair, the observer starts with d̂ = 0.
    plant : the truth; default the controller's own model with ``disturbance`` and ``limits``.
        With a plant, ``limits`` are the plant's: given on a plant without limits they are
        applied to it, equal to the plant's they change nothing, different ones are a
        ParameterError on ``limits``; a ``disturbance`` goes inside the Plant.
    control_rate : Hz, sampled-data mode with the command held between samples
    record_every : record every k-th step (continuous) or sample (sampled); None (default):
        every 10 ms (:data:`RECORD_DT`), or every step (sample) if that is 10 ms or longer;
        ``record_every=1`` records every step. With the default the summary (errors,
        thrust and torque peaks, V monotone, settle time, status) is still over every
        step: it is folded in the loop. With an explicit ``record_every`` it is over the
        records, as the series are.
    progress : optional callable(fraction); the run is then split into up to ~20
        chunks of one compiled shape, and ``progress`` is called after each
    fold_stages : compile RK4's stages 2–4 as a loop (the law is compiled twice instead
        of five times: about half the compile time, ~20 % more run time per step;
        docs/benchmarks.md). Use it when the first result matters more than throughput.
        (XLA only: the generated C always has the four stages written out.)
    backend : :class:`thrusttrack.Backend`. ``AUTO`` (default): the loop as generated C
        (float64, docs/codegen.md "The closed loop in C") when a C compiler is found and
        the run's program translates, else XLA with a :class:`thrusttrack.BackendWarning`
        saying why; ``JAX``: XLA; ``C``: the generated C, a ParameterError naming
        ``backend`` if it cannot be built. The two agree to rounding
        (tests/test_simulate_c.py); ``SimResult.backend`` says which ran.

    Returns
    -------
    SimResult
    """
    defaulted = record_every is None
    if defaulted:
        record_every = default_record_every(dt, control_rate)
    spec = RunSpec.make(t0, t_final, dt, control_rate, record_every, fold_stages=bool(fold_stages))
    # the default records skip steps: the summary is folded at every step in the loop
    skip = defaulted and spec.record_every > 1
    spec = spec._replace(summary=skip, fold_every=skip)
    dt = float(dt)
    check_run_size(spec, t0, t_final, dt)  # records that cannot fit in memory: refused before compiling
    state0 = check_state(state0, "state0")   # NumPy; the JAX loop gets JAX arrays (validate_state)
    check_reference(controller.trajectory, float(t0), float(t_final))
    check_step(controller.params, dt, control_rate)
    if control_rate is not None and getattr(controller.params, "erg", None) is not None:
        raise ParameterError("control_rate", ERG_HELD, control_rate)
    if plant is None:
        plant = default_plant(controller, disturbance, limits)
    else:
        plant = _plant_with(plant, disturbance, limits)
    if ext0 is None:
        ext0 = controller.initial_ext(t0, state0)
    else:  # a pair: the observer starts with d̂ = 0, the feedback governor on the vehicle
        started = None
        if getattr(controller.params, "observer", None) is not None or getattr(controller.params, "erg", None) is not None:
            started = controller.initial_ext(t0, state0)
        ext0 = coerce_ext(ext0, controller.params, field="ext0", obs0=None if started is None else started.obs,
                          erg0=None if started is None else started.erg)
    backend = coerce_backend(backend)
    if backend is Backend.C_FLOAT32:
        raise ParameterError("backend", "simulate computes in float64: Backend.AUTO, Backend.JAX or Backend.C", backend)
    if backend is not Backend.JAX:
        ran = _simulate_c(controller, plant, state0, ext0, float(t0), dt, spec, progress, backend)
        if ran is not None:
            return _result(controller.params, plant, spec, float(t0), dt, control_rate, skip, *ran, backend="c")
    state0 = State(*(jnp.asarray(x) for x in state0))
    n_chunks = spec.n_chunks() if progress is not None else 1
    cspec = spec._replace(n_records=spec.n_records // n_chunks)
    per_chunk = cspec.n_records * spec.record_every * (spec.n_sub if spec.n_sub else 1) * dt
    params, traj = controller.params, controller.trajectory
    X = (state0, ext0)
    parts, alive, t_fail = [], True, float("nan")
    compile_time = run_time = 0.0
    acc = sm.fold_init(jnp, jnp.float64) if skip else None
    for c in range(n_chunks):
        args = (params, traj, plant, X[0], X[1], jnp.asarray(float(t0) + c * per_chunk), jnp.asarray(dt))
        if skip:
            args += (jnp.asarray(SETTLE_TOL), acc)
        compiled, ct = PROGRAMS.get(run_folded_jit if skip else run_jit, controller.law, cspec, args)
        compile_time += ct
        tic = time.perf_counter()
        recs, ok, tf = compiled(*args)
        jax.block_until_ready(recs)
        run_time += time.perf_counter() - tic
        if skip:
            recs = dict(recs)
            recs.pop("summary")
            acc = recs.pop("fold")
        parts.append(recs if c == n_chunks - 1 else jax.tree.map(lambda a: a[:-1], recs))
        if progress is not None:
            progress((c + 1) / n_chunks)
        if not bool(ok):
            alive, t_fail = False, float(tf)
            parts[-1] = recs
            break
        obs = jax.tree.map(lambda a: a[-1], recs["obs"]) if "obs" in recs else None
        erg = jax.tree.map(lambda a: a[-1], recs["erg"]) if "erg" in recs else None
        X = (State(recs["p"][-1], recs["v"][-1], recs["R"][-1], recs["w"][-1]),
             Ext(recs["u"][-1], recs["u_dot"][-1], obs, erg))
    recs = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a], axis=0), *parts)
    acc = jax.tree.map(np.asarray, acc) if skip else None
    return _result(params, plant, spec, float(t0), dt, control_rate, skip, recs, alive, t_fail, acc,
                   compile_time, run_time, backend="jax")


def _result(params, plant, spec, t0, dt, control_rate, skip, recs, alive, t_fail, acc, compile_time, run_time,
            backend):
    """The SimResult of a run's records (host arrays; the loop's accumulator when ``skip``)."""
    if "obs" in recs and getattr(params, "observer", None) is not None:
        recs["d_hat"], recs["dw_hat"] = observer_estimates(params, recs)
    if "erg" in recs and getattr(params, "erg", None) is not None:
        recs.update(erg_records(params.erg, recs["V"], recs.pop("erg")))
    loop_summary = None
    if skip:   # the last record closes the fold, on the host; times from the run's t0
        last = {k: np.asarray(v)[-1] for k, v in recs.items() if k not in ("obs", "d_hat", "dw_hat")}
        acc = sm.fold(acc, last, alive, SETTLE_TOL, np)
        unit = (spec.n_sub if spec.n_sub else 1) * dt
        loop_summary = dict(sm.fold_finish(acc, float(t0), unit, np), settle_tol_m=SETTLE_TOL,
                            u_min=float(acc["u_min"]), steps=int(acc["n"]),
                            t_reversed=float(t0) + int(acc["first_reversed"]) * unit
                            if int(acc["first_reversed"]) >= 0 else float("nan"))
    return SimResult.from_records(recs, alive=alive, t_fail=t_fail, plant=plant,
                                  compile_time=compile_time, run_time=run_time,
                                  dt=dt, control_rate=control_rate, loop_summary=loop_summary, backend=backend,
                                  meta={"thrust_axis": np.asarray(plant.body.thrust_axis).tolist()})


def _simulate_c(controller, plant, state0, ext0, t0, dt, spec, progress, backend):
    """The run as generated C (:mod:`.c_loop`): (recs, alive, t_fail, acc, compile_time,
    run_time), or None after a BackendWarning when AUTO cannot build it (Backend.C: a
    ParameterError naming ``backend``): the one policy, :func:`thrusttrack.backend.build_or_fallback`."""
    from . import c_loop   # the generator is imported when a run first uses it

    P = jax.tree.map(np.asarray, (controller.params, controller.trajectory, plant,
                                  np.linalg.inv(np.asarray(plant.body.inertia, dtype=np.float64)), t0, dt, SETTLE_TOL))
    state0, ext0 = jax.tree.map(np.asarray, (state0, ext0))
    tic = time.perf_counter()
    loop = build_or_fallback(backend, "simulate", lambda: c_loop.loop_for(controller.law, P, state0, ext0, spec))
    if loop is None:
        return None
    compile_time = time.perf_counter() - tic
    tic = time.perf_counter()
    prm = loop.params(P)
    carry = loop.start(prm, state0, ext0)
    per, n_rec = spec.record_every, spec.n_records
    rows = loop.run(prm, carry, n_rec, per, chunk=n_rec // spec.n_chunks() if progress is not None else None,
                    progress=progress)
    (_, alive_c, t_fail, _), acc = loop.carry_tree(carry)
    recs = loop.records(rows)
    run_time = time.perf_counter() - tic
    return recs, bool(alive_c), float(t_fail), acc, compile_time, run_time


def observer_estimates(params, recs):
    """The observer's (d̂, d̂_ω) along the records, (N, 3) each, from its recorded state
    ``recs["obs"]`` and ``recs["v"]``, ``recs["w"]`` (a law with ``params.observer``)."""
    obs = recs["obs"]
    obs = obs if isinstance(obs, ObserverState) else ObserverState(*obs)
    f = jax.vmap(lambda v, w, o: estimate(params.observer, params.mass, params.inertia, v, w, o))
    d, dw = f(jnp.asarray(recs["v"]), jnp.asarray(recs["w"]), jax.tree.map(jnp.asarray, obs))
    return np.asarray(d), np.asarray(dw)

"""Closed-loop simulation: the plant and the law in one compiled loop.

* **continuous** (default): classical RK4 on (p, v, R, ω, u, u̇); the law is
  evaluated at every RK stage, so the closed loop is integrated to 4th order. R is
  integrated in ℝ³ˣ³ and pulled back onto SO(3) after every step by one Newton step
  of the polar decomposition (the drift it removes is at the truncation level).
* **sampled-data** (``control_rate=`` Hz): the law runs once per control period,
  its (τ, ü) is held, and the plant is integrated with RK4 substeps of ``dt``;
  (u, u̇) integrate the held ü exactly (RK4 is exact on the quadratic).

The whole run is one ``jax.lax.scan``. :func:`run` is the pure core that
:func:`simulate` jits and :func:`simulate_batch` ``vmap``s.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import so3
from ._validate import finite_scalar
from .body import State, validate_state
from .checks import check_reference, check_step
from .errors import ParameterError, Status
from .laws.backstepping import Ext
from .plant import Plant, apply_limits, disturbance_at, plant_derivative
from .result import SimResult

__all__ = ["simulate", "run", "default_plant", "RunSpec"]


class RunSpec(NamedTuple):
    """Static options of a run (a change recompiles)."""

    n_records: int       # number of recorded intervals
    record_every: int    # steps (continuous) or control samples (sampled) per record
    n_sub: int           # plant substeps per control sample (0: continuous mode)


def default_plant(controller, disturbance=None, limits=None) -> Plant:
    """The plant that matches the controller's model exactly."""
    return Plant(body=controller.body, forces=controller.forces, torques=controller.torques,
                 disturbance=disturbance, limits=limits)


def _project_ext(limits, ext: Ext) -> Ext:
    """Anti-windup: u projected onto [u_min, u_max]; u̇ may not push past a bound."""
    if limits is None:
        return ext
    u = jnp.clip(ext.u, limits.thrust_min, limits.thrust_max)
    at_max = ext.u >= limits.thrust_max
    at_min = ext.u <= limits.thrust_min
    ud = jnp.where(at_max, jnp.minimum(ext.u_dot, 0.0), jnp.where(at_min, jnp.maximum(ext.u_dot, 0.0), ext.u_dot))
    return ext._replace(u=u, u_dot=ud)


def _rhs(plant, state, ext, t, cmd):
    thrust, tau = apply_limits(plant.limits, ext.u, cmd.torque)
    ds = plant_derivative(plant, t, state, thrust, tau)
    return ds, Ext(ext.u_dot, cmd.thrust_ddot, cmd.ext_rate.obs)


def _axpy(a, dx, x):
    return jax.tree.map(lambda xi, di: xi + a * di, x, dx)


def _rk4(f, t, X, dt):
    k1, out = f(t, X)
    k2, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k1, X))
    k3, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k2, X))
    k4, _ = f(t + dt, _axpy(dt, k3, X))
    Xn = jax.tree.map(lambda x, a, b, c, d: x + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d), X, k1, k2, k3, k4)
    return Xn, out


def _finish_step(plant, X, Xn):
    state, ext = Xn
    state = state._replace(R=so3.reorthonormalize(state.R))
    ext = _project_ext(plant.limits, ext)
    Xn = (state, ext)
    ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(Xn)]))
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), Xn, X), ok


def _record(law_fn, params, traj, plant, t, X):
    """Everything stored at one record time (the law evaluated at (t, X))."""
    state, ext = X
    ref = traj.reference(t)
    cmd, diag = law_fn(params, t, state, ext, ref)
    thrust, tau = apply_limits(plant.limits, ext.u, cmd.torque)
    delta, delta_w = disturbance_at(plant, t, state)
    return dict(t=t, p=state.p, v=state.v, R=state.R, w=state.w, u=ext.u, u_dot=ext.u_dot,
                thrust=thrust, torque=tau, torque_cmd=cmd.torque, thrust_ddot=cmd.thrust_ddot,
                V=diag.V, W=diag.W, heading_error=diag.heading_error, V_heading=diag.V_heading,
                p_d=ref.p[0], v_d=ref.p[1], delta=delta, delta_w=delta_w,
                **({} if ext.obs is None else {"obs": ext.obs})), cmd


def run(law_fn, params, traj, plant, state0: State, ext0: Ext, t0, dt, spec: RunSpec):
    """Pure closed-loop run; returns (records dict with a leading time axis, alive, t_fail).

    ``law_fn`` and ``spec`` are static; everything else may be traced or batched.
    """
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    dt = jnp.asarray(dt, dtype=jnp.float64)
    X0 = (state0, _project_ext(plant.limits, ext0))
    sampled = spec.n_sub > 0
    steps_per_record = spec.record_every * (spec.n_sub if sampled else 1)

    def closed(t, X):
        state, ext = X
        ref = traj.reference(t)
        cmd, _ = law_fn(params, t, state, ext, ref)
        return _rhs(plant, state, ext, t, cmd), None

    def held(cmd):
        def f(t, X):
            state, ext = X
            return _rhs(plant, state, ext, t, cmd), None
        return f

    def step_continuous(carry, k):
        X, alive, t_fail = carry
        t = t0 + k * dt
        Xn, _ = _rk4(closed, t, X, dt)
        Xn, ok = _finish_step(plant, X, Xn)
        alive_n = alive & ok
        t_fail = jnp.where(alive & ~ok, t, t_fail)
        Xn = jax.tree.map(lambda a, b: jnp.where(alive_n, a, b), Xn, X)
        return (Xn, alive_n, t_fail)

    def sample_period(carry, j, cmd):
        """Hold ``cmd`` over n_sub plant steps starting at sample index j."""
        f = held(cmd)

        def sub(i, c):
            X, alive, t_fail = c
            t = t0 + (j * spec.n_sub + i) * dt
            Xn, _ = _rk4(f, t, X, dt)
            Xn, ok = _finish_step(plant, X, Xn)
            alive_n = alive & ok
            t_fail = jnp.where(alive & ~ok, t, t_fail)
            return (jax.tree.map(lambda a, b: jnp.where(alive_n, a, b), Xn, X), alive_n, t_fail)

        return jax.lax.fori_loop(0, spec.n_sub, sub, carry)

    def block(carry, r):
        X, alive, t_fail = carry
        k0 = r * steps_per_record
        t = t0 + k0 * dt
        rec, cmd = _record(law_fn, params, traj, plant, t, X)
        if sampled:
            j0 = r * spec.record_every
            carry = sample_period(carry, j0, cmd)

            def more(i, c):
                Xi = c[0]
                ti = t0 + (j0 + i) * spec.n_sub * dt
                _, cmd_i = _record(law_fn, params, traj, plant, ti, Xi)
                return sample_period(c, j0 + i, cmd_i)

            carry = jax.lax.fori_loop(1, spec.record_every, more, carry)
        else:
            carry = jax.lax.fori_loop(0, spec.record_every, lambda i, c: step_continuous(c, k0 + i), carry)
        return carry, rec

    carry0 = (X0, jnp.asarray(True), jnp.asarray(jnp.nan))
    (Xf, alive, t_fail), recs = jax.lax.scan(block, carry0, jnp.arange(spec.n_records))
    t_end = t0 + spec.n_records * steps_per_record * dt
    last, _ = _record(law_fn, params, traj, plant, t_end, Xf)
    recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), recs, last)
    return recs, alive, t_fail


_run_jit = jax.jit(run, static_argnames=("law_fn", "spec"))
_COMPILED: dict = {}


def _signature(args):
    leaves, treedef = jax.tree.flatten(args)
    return treedef, tuple((np.shape(x), jnp.result_type(x)) for x in leaves)


def compiled_run(law_fn, spec, args, fn=_run_jit, cache=_COMPILED):
    """The compiled run for these static options and argument shapes, and the seconds
    spent compiling it now (0 when it was cached). Values never trigger a recompile."""
    key = (fn, law_fn, spec, _signature(args))
    if key in cache:
        return cache[key], 0.0
    tic = time.perf_counter()
    compiled = fn.lower(law_fn, *args, spec=spec).compile()
    cache[key] = compiled
    return compiled, time.perf_counter() - tic


def _spec(t0, t_final, dt, control_rate, record_every) -> tuple[RunSpec, float]:
    t0 = finite_scalar("t0", t0)
    t_final = finite_scalar("t_final", t_final)
    dt = finite_scalar("dt", dt, positive=True)
    if not t_final > t0:
        raise ParameterError("t_final", f"must be > t0 = {t0:g}", t_final)
    if not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise ParameterError("record_every", "must be an integer ≥ 1", record_every)
    n_steps = int(round((t_final - t0) / dt))
    if n_steps < 1:
        raise ParameterError("dt", f"must be ≤ the horizon t_final − t0 = {t_final - t0:g} s", dt)
    if control_rate is None:
        n_sub = 0
        units = n_steps
    else:
        rate = finite_scalar("control_rate", control_rate, positive=True)
        ratio = 1.0 / (rate * dt)
        n_sub = int(round(ratio))
        if n_sub < 1 or abs(ratio - n_sub) > 1e-6 * ratio:
            raise ParameterError("control_rate", f"the control period 1/rate must be a whole number of steps dt = {dt:g} s (1/(rate·dt) = {ratio:.6g})", control_rate)
        units = max(1, int(round(n_steps / n_sub)))
    n_records = -(-units // int(record_every))
    return RunSpec(n_records=n_records, record_every=int(record_every), n_sub=n_sub), dt


def simulate(controller, state0, *, t_final, dt, t0=0.0, ext0=None, plant: Plant | None = None,
             disturbance=None, limits=None, control_rate=None, record_every: int = 1,
             progress=None) -> SimResult:
    """Simulate the closed loop of ``controller`` and a plant.

    Parameters
    ----------
    controller : a thrusttrack controller (``Backstepping`` or a baseline)
    state0 : State, the initial vehicle state
    t_final, dt : s. The horizon is rounded up to whole records.
    ext0 : (u, u̇) initial thrust states; default ((Re)ᵀ g_d, 0) at t0
    plant : the truth; default the controller's own model with ``disturbance`` and ``limits``
    control_rate : Hz, sampled-data mode with the command held between samples
    record_every : record every k-th step (continuous) or sample (sampled)
    progress : optional callable(fraction); the run is then split into up to ~20
        chunks of one compiled shape, and ``progress`` is called after each

    Returns
    -------
    SimResult
    """
    spec, dt = _spec(t0, t_final, dt, control_rate, record_every)
    state0 = validate_state(state0, "state0")
    check_reference(controller.trajectory, float(t0), float(t_final))
    check_step(controller.params, dt, control_rate)
    if plant is None:
        plant = default_plant(controller, disturbance, limits)
    elif disturbance is not None or limits is not None:
        raise ParameterError("plant", "give disturbance/limits inside the Plant, or omit plant")
    if ext0 is None:
        ext0 = controller.initial_ext(t0, state0)
    else:
        try:
            u, ud = ext0
        except (TypeError, ValueError):
            raise ParameterError("ext0", "must be the pair (u, u_dot)", ext0) from None
        ext0 = Ext(jnp.asarray(finite_scalar("ext0.u", u)), jnp.asarray(finite_scalar("ext0.u_dot", ud)))
    n_chunks = _chunks(spec.n_records) if progress is not None else 1
    cspec = spec._replace(n_records=spec.n_records // n_chunks)
    per_chunk = cspec.n_records * spec.record_every * (spec.n_sub if spec.n_sub else 1) * dt
    params, traj = controller.params, controller.trajectory
    X = (state0, ext0)
    parts, alive, t_fail = [], True, float("nan")
    compile_time = run_time = 0.0
    for c in range(n_chunks):
        args = (params, traj, plant, X[0], X[1], jnp.asarray(float(t0) + c * per_chunk), jnp.asarray(dt))
        compiled, ct = compiled_run(controller.law, cspec, args)
        compile_time += ct
        tic = time.perf_counter()
        recs, ok, tf = compiled(*args)
        jax.block_until_ready(recs)
        run_time += time.perf_counter() - tic
        parts.append(recs if c == n_chunks - 1 else jax.tree.map(lambda a: a[:-1], recs))
        if progress is not None:
            progress((c + 1) / n_chunks)
        if not bool(ok):
            alive, t_fail = False, float(tf)
            parts[-1] = recs
            break
        obs = jax.tree.map(lambda a: a[-1], recs["obs"]) if "obs" in recs else None
        X = (State(recs["p"][-1], recs["v"][-1], recs["R"][-1], recs["w"][-1]), Ext(recs["u"][-1], recs["u_dot"][-1], obs))
    recs = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a], axis=0), *parts)
    return SimResult.from_records(recs, alive=alive, t_fail=t_fail, plant=plant,
                                  compile_time=compile_time, run_time=run_time,
                                  dt=dt, control_rate=control_rate,
                                  meta={"thrust_axis": np.asarray(plant.body.thrust_axis).tolist()})


def _chunks(n_records: int, target: int = 20) -> int:
    """A divisor of n_records near ``target`` (chunks of one compiled shape)."""
    best = 1
    for d in range(1, min(n_records, 4 * target) + 1):
        if n_records % d == 0 and abs(d - target) < abs(best - target):
            best = d
    return best

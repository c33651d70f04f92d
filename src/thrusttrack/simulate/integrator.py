"""The integrator: the plant and the law in one compiled loop (:func:`run`).

* **continuous** (default): classical RK4 on (p, v, R, ω, u, u̇); the law is
  evaluated at every RK stage, so the closed loop is integrated to 4th order. R is
  integrated in ℝ³ˣ³ and pulled back onto SO(3) after every step by one Newton step
  of the polar decomposition (the drift it removes is at the truncation level).
* **sampled-data** (``control_rate=`` Hz): the law runs once per control period,
  its (τ, ü) is held, and the plant is integrated with RK4 substeps of ``dt``;
  (u, u̇) integrate the held ü exactly (RK4 is exact on the quadratic).

The whole run is one ``jax.lax.scan``. :func:`run` is the pure core that
:func:`thrusttrack.simulate` jits (:data:`run_jit`) and
:func:`thrusttrack.batch.simulate_batch` ``vmap``s.

What the loop does not do again (docs/benchmarks.md, "profile"):

* a record is taken from the first RK stage of the step that starts at the record
  time (the law is evaluated there anyway), not by a fifth evaluation;
* the reference is evaluated once per distinct stage time (t, t + dt/2, t + dt), the
  one at t + dt is carried into the next step, and each is materialised
  (``optimization_barrier``) so that XLA cannot re-evaluate its sines inside the
  law's wide, batched fusions;
* the plant uses J⁻¹ computed once per run instead of a 3×3 solve per stage;
* a record is packed into one vector inside the loop over the steps of its interval,
  so the loop that writes the series holds two operations (XLA's CPU runtime runs a
  loop body with many operations and any large buffer concurrently, at ~40 µs per
  record); record_every ≥ 2 is therefore much cheaper than 1;
* with ``RunSpec(records=False, summary=True)`` nothing with a time axis is kept:
  the summary (errors, thrust, V monotone, settle time) is accumulated in the carry.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import so3
from .. import summary as sm
from ..body import State
from ..laws.extension import Ext, ExtRate, ThrustHold, advance_held, apply_rate, project
from ..plant import apply_limits, disturbance_at, plant_derivative
from .spec import RunSpec

__all__ = ["run", "run_jit", "run_folded", "run_folded_jit", "loop_body", "record_dict", "reference_at"]


def _plant_rate(plant, J_inv, t, state, thrust, torque):
    """(ṡ, (applied thrust, torque, δ, δ_ω)) of the plant at (t, state) for the
    commanded thrust and torque (the actuator limits are applied here)."""
    thrust, tau = apply_limits(plant.limits, thrust, torque)
    delta, delta_w = disturbance_at(plant, t, state)
    ds = plant_derivative(plant, t, state, thrust, tau, disturbance=(delta, delta_w), J_inv=J_inv)
    return ds, (thrust, tau, delta, delta_w)


def reference_at(traj, t):
    """The reference at t, materialised once (XLA may not recompute it inside consumers)."""
    return jax.lax.optimization_barrier(traj.reference(t))


def _axpy_state(a, ds, state):
    return jax.tree.map(lambda xi, di: xi + a * di, state, ds)


def _axpy(a, dX, X):
    """X + a·Ẋ for X = (state, ext), Ẋ = (ṡ, ExtRate)."""
    return _axpy_state(a, dX[0], X[0]), apply_rate(X[1], dX[1], a)


def _rk4_sum(k1, k2, k3, k4):
    return jax.tree.map(lambda a, b, c, d: a + 2.0 * b + 2.0 * c + d, k1, k2, k3, k4)


def _rk4_combine(X, dt, k1, k2, k3, k4):
    ds, de = _rk4_sum(k1, k2, k3, k4)
    return _axpy_state(dt / 6.0, ds, X[0]), apply_rate(X[1], de, dt / 6.0)


def _finish_step(plant, X, Xn, projected=False):
    """Xn with R back on SO(3) and (u, u̇) projected onto the thrust range (unless already
    ``projected``); X instead where Xn is not finite. Returns (X', finite)."""
    state, ext = Xn
    state = state._replace(R=so3.reorthonormalize(state.R))
    Xn = (state, ext if projected else project(ext, plant.limits))
    ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(Xn)]))
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), Xn, X), ok


def record_dict(t, X, ref, cmd, diag, applied, traj):
    """Everything stored at one record time, from the law's evaluation at (t, X). p_d, v_d
    are the path the user asked for (``traj.tracked``: for a governed reference, its desired
    path, not the applied one the law tracks)."""
    state, ext = X
    thrust, tau, delta, delta_w = applied
    p_d, v_d = traj.tracked(t, ref)
    return dict(t=t, p=state.p, v=state.v, R=state.R, w=state.w, u=ext.u, u_dot=ext.u_dot,
                thrust=thrust, torque=tau, torque_cmd=cmd.torque, thrust_ddot=cmd.thrust_ddot,
                V=diag.V, W=diag.W, heading_error=diag.heading_error, V_heading=diag.V_heading,
                p_d=p_d, v_d=v_d, delta=delta, delta_w=delta_w, g_d=diag.g_d,
                **({} if ext.obs is None else {"obs": ext.obs}), **({} if ext.erg is None else {"erg": ext.erg}))

def loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec: RunSpec):
    """The loop's one-step functions for these arguments: (``stage``, ``advance_one``,
    (``sample_head``, ``sample_sub``)).

    ``stage(t, X, ref)`` is the closed loop's rate at (t, X) (the law once) and what a record
    keeps of it; ``advance_one(carry, k)`` is one RK4 step k (continuous) or one control
    sample k (``spec.n_sub`` > 0) of the carry (X, alive, t_fail, ref), returning the new
    carry and the record terms of (t_k, X_k); a sample is ``sample_head(carry, j)`` (the law,
    the terms) and ``n_sub`` times ``sample_sub((X, alive, t_fail), i, t_j, cmd)``. :func:`run`
    scans them; the generated-C loop
    (:mod:`thrusttrack.simulate.c_loop`) translates the same functions."""
    sampled = spec.n_sub > 0

    def stage(t, X, ref):
        state, ext = X
        cmd, diag = law_fn(params, state, ext, ref)
        ds, applied = _plant_rate(plant, J_inv, t, state, ext.u, cmd.torque)
        return (ds, ExtRate(ext.u_dot, cmd.thrust_ddot, cmd.ext_rate.obs, cmd.ext_rate.erg)), (cmd, diag, applied)

    def advance(X, alive, t_fail, Xn, ok, t):
        alive_n = alive & ok
        t_fail = jnp.where(alive & ~ok, t, t_fail)
        return jax.tree.map(lambda a, b: jnp.where(alive_n, a, b), Xn, X), alive_n, t_fail

    def step(carry, k):
        """One RK4 step from t_k = t0 + k dt; returns the record of (t_k, X_k)."""
        X, alive, t_fail, ref0 = carry
        t = sm.grid_time(t0, k, dt, jnp)     # (the same rounding in XLA and the C: sm.grid_time)
        t_h = t + 0.5 * dt
        t_n = sm.grid_time(t0, k + 1, dt, jnp)
        ref_h, ref_n = reference_at(traj, t_h), reference_at(traj, t_n)
        k1, (cmd, diag, applied) = stage(t, X, ref0)
        if spec.fold_stages:
            # stages 2–4 in a loop of 3: the law appears once more in the program, not
            # three times (compile time), for a few selects per stage (run time)
            def later(i, c):
                k_prev, acc = c
                last = i == 3
                ti = jnp.where(last, t_n, t_h)
                ref_i = jax.tree.map(lambda h, n: jnp.where(last, n, h), ref_h, ref_n)
                ki, _ = stage(ti, _axpy(jnp.where(last, 1.0, 0.5) * dt, k_prev, X), ref_i)
                return ki, jax.tree.map(lambda a, d: a + jnp.where(last, 1.0, 2.0) * d, acc, ki)

            _, acc = jax.lax.fori_loop(1, 4, later, (k1, k1))
            Xn = _axpy_state(dt / 6.0, acc[0], X[0]), apply_rate(X[1], acc[1], dt / 6.0)
        else:
            k2, _ = stage(t_h, _axpy(0.5 * dt, k1, X), ref_h)
            k3, _ = stage(t_h, _axpy(0.5 * dt, k2, X), ref_h)
            k4, _ = stage(t_n, _axpy(dt, k3, X), ref_n)
            Xn = _rk4_combine(X, dt, k1, k2, k3, k4)
        Xn, ok = _finish_step(plant, X, Xn)
        X, alive, t_fail = advance(X, alive, t_fail, Xn, ok, t)
        return (X, alive, t_fail, ref_n), (t, ref0, cmd, diag, applied)

    def sample_head(carry, j):
        """The law at sample j: (t_j, ref, cmd, diag, applied); the command is then held."""
        X = carry[0]
        t = sm.grid_time(t0, j * spec.n_sub, dt, jnp)
        ref = reference_at(traj, t)
        state, ext = X
        cmd, diag = law_fn(params, state, ext, ref)
        _, applied = _plant_rate(plant, J_inv, t, state, ext.u, cmd.torque)
        return t, ref, cmd, diag, applied

    def sample_sub(c, i, t, cmd):
        """Plant substep i of the sample at t under the held ``cmd``: (X, alive, t_fail)."""
        obs_rate = cmd.ext_rate.obs
        X, alive, t_fail = c
        ti = sm.grid_time(t, i, dt, jnp)
        state, ext = X
        # (u, u̇, obs) under the held ü, through the one extension function; the
        # plant's RK4 stages get u where the stages are
        held = advance_held(ext, cmd.thrust_ddot, obs_rate, dt, hold=ThrustHold.RK4, limits=plant.limits)
        u1, u2, u3, u4 = held.thrust
        f = lambda tk, sk, uk: _plant_rate(plant, J_inv, tk, sk, uk, cmd.torque)[0]  # noqa: E731
        k1 = f(ti, state, u1)
        k2 = f(ti + 0.5 * dt, _axpy_state(0.5 * dt, k1, state), u2)
        k3 = f(ti + 0.5 * dt, _axpy_state(0.5 * dt, k2, state), u3)
        k4 = f(ti + dt, _axpy_state(dt, k3, state), u4)
        state_n = _axpy_state(dt / 6.0, _rk4_sum(k1, k2, k3, k4), state)
        Xn, ok = _finish_step(plant, X, (state_n, held.ext), projected=True)
        return advance(X, alive, t_fail, Xn, ok, ti)

    def sample(carry, j):
        """One control period from sample j: the law once, its command held over n_sub steps."""
        X, alive, t_fail, _ = carry
        t, ref, cmd, diag, applied = sample_head(carry, j)
        X1, alive, t_fail = jax.lax.fori_loop(0, spec.n_sub, lambda i, c: sample_sub(c, i, t, cmd), (X, alive, t_fail),
                                              unroll=spec.unroll)
        return (X1, alive, t_fail, ref), (t, ref, cmd, diag, applied)

    return stage, (sample if sampled else step), (sample_head, sample_sub)


# -- the run ------------------------------------------------------------------------

def run(law_fn, params, traj, plant, state0: State, ext0: Ext, t0, dt, spec: RunSpec, settle_tol=0.01, acc0=None):
    """Pure closed-loop run; returns (records, alive, t_fail).

    ``records`` is the dict of series with a leading time axis (n_records + 1) when
    ``spec.records``, plus the entries ``"summary"`` (the dict of
    :data:`thrusttrack.summary.SUMMARY_FIELDS`, no time axis) and ``"fold"`` (the
    accumulator of :func:`thrusttrack.summary.fold` before the final record, to continue
    in a next run as ``acc0``) when ``spec.summary`` and ``spec.fold_every`` (the summary
    then folds every step, or sample, recorded or not; with ``spec.records``).
    ``law_fn`` and ``spec`` are static; everything else may be traced or batched
    (``settle_tol``, m, only enters the summary).
    """
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    dt = jnp.asarray(dt, dtype=jnp.float64)
    X0 = (state0, project(ext0, plant.limits))
    steps_per_record = spec.steps_per_record
    J_inv = jnp.linalg.inv(plant.body.inertia)

    stage, advance_one, _ = loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec)
    per_record = spec.record_every
    carry0 = ((X0, jnp.asarray(True), jnp.asarray(jnp.nan, dtype=jnp.float64), reference_at(traj, t0)),
              (acc0 if acc0 is not None else sm.fold_init(jnp, jnp.float64)) if spec.summary else None,
              jnp.zeros((), jnp.int32))

    # Loop indices are counters in the carry, never ``xs`` arrays: a scan over
    # jnp.arange(n) made XLA copy the whole index array every iteration (+4 µs/step at
    # n = 10⁴, docs/benchmarks.md).
    def block_summary(carry, _):
        """One record interval without series: every buffer in this body is small."""
        inner, acc, r = carry
        X, alive = inner[0], inner[1]
        k0 = r * per_record
        inner, (t, ref, cmd, diag, applied) = advance_one(inner, k0)
        if per_record > 1:
            inner = jax.lax.fori_loop(1, per_record, lambda i, c: advance_one(c, k0 + i)[0], inner,
                                      unroll=spec.unroll)
        if spec.summary:
            acc = sm.fold(acc, record_dict(t, X, ref, cmd, diag, applied, traj), alive, settle_tol, jnp)
        return (inner, acc, r + 1), None

    # With series, the record of the interval's first step is packed into one small
    # vector inside the loop over its steps; the loop that writes the series then has
    # two operations. XLA's CPU runtime runs a loop body that has more than a few
    # operations and any buffer over 512 bytes (the series) concurrently on its thread
    # pool, which cost ~40 µs per record with ~150 operations (docs/benchmarks.md).
    def first_record():
        _, (t, ref, cmd, diag, applied) = advance_one(carry0[0], 0)
        return record_dict(t, X0, ref, cmd, diag, applied, traj)

    template = jax.eval_shape(first_record)
    leaves_t, rec_td = jax.tree.flatten(template)
    sizes = [int(np.prod(lf.shape)) for lf in leaves_t]

    def pack(rec):
        return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(rec)])

    def unpack(flat):  # (..., n) -> the record dict with leading axes (...)
        parts = jnp.split(flat, np.cumsum(sizes)[:-1], axis=-1)
        lead = flat.shape[:-1]
        return jax.tree.unflatten(rec_td, [p.reshape(lead + lf.shape).astype(lf.dtype) for p, lf in zip(parts, leaves_t)])

    def block_records(carry, _):
        inner, acc, r = carry
        k0 = r * per_record

        def body(i, c):
            inner, acc, packed = c
            X, alive = inner[0], inner[1]
            inner, (t, ref, cmd, diag, applied) = advance_one(inner, k0 + i)
            rec = record_dict(t, X, ref, cmd, diag, applied, traj)
            first = i == 0
            if spec.summary:
                acc = sm.fold(acc, rec, alive & (first | spec.fold_every), settle_tol, jnp)
            return inner, acc, jnp.where(first, pack(rec), packed)

        inner, acc, packed = jax.lax.fori_loop(0, per_record, body, (inner, acc, jnp.zeros(sum(sizes))),
                                               unroll=spec.unroll)
        return (inner, acc, r + 1), packed

    outer_unroll = spec.unroll if per_record == 1 else 1
    ((Xf, alive, t_fail, _), acc, _), recs = jax.lax.scan(block_records if spec.records else block_summary, carry0,
                                                          None, length=spec.n_records, unroll=outer_unroll)
    t_end = sm.grid_time(t0, spec.n_records * steps_per_record, dt, jnp)
    ref_end = reference_at(traj, t_end)
    _, (cmd, diag, applied) = stage(t_end, Xf, ref_end)
    last = record_dict(t_end, Xf, ref_end, cmd, diag, applied, traj)
    out = {}
    if spec.records:
        out = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), unpack(recs), last)
    if spec.summary:
        if spec.fold_every:
            out["fold"] = acc
        acc = sm.fold(acc, last, alive, settle_tol, jnp)
        unit = (spec.n_sub if spec.n_sub else 1) * dt if spec.fold_every else steps_per_record * dt
        out["summary"] = dict(status=sm.status_code(acc["u_min"], alive, jnp).astype(jnp.int32),
                              t_fail=jnp.where(alive, jnp.nan, t_fail),
                              **sm.fold_finish(acc, t0, unit, jnp))
    return out, alive, t_fail


run_jit = jax.jit(run, static_argnames=("law_fn", "spec"))


def run_folded(law_fn, params, traj, plant, state0: State, ext0: Ext, t0, dt, settle_tol, acc0, spec: RunSpec):
    """:func:`run` with the summary's tolerance and starting accumulator as positional
    arguments (for a compiled program taking them; :data:`run_folded_jit`)."""
    return run(law_fn, params, traj, plant, state0, ext0, t0, dt, spec, settle_tol, acc0)


run_folded_jit = jax.jit(run_folded, static_argnames=("law_fn", "spec"))

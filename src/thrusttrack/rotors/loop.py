"""The closed loop on the rotor plant: the RotorPy adapter's controller sampled at the
control rate (:func:`.control.controller_step`, fed the measured state), its rotor speed
commands held over ``n_sub`` RK4 substeps of the rotor plant (:func:`.dynamics.rotor_rk4`).

One concept: the rotor plant's closed loop — its plant and controller objects, the pure
``lax.scan`` core :func:`run_rotors` (jit and vmap it), and the host drivers
:func:`simulate_rotors` (a SimResult) and :func:`simulate_rotors_batch` (vmap over cases).

Timing, as RotorPy's ``Environment``: the controller is called at t_j = t0 + j/rate with the
state at t_j (the first call starts the controller's states), and the vehicle is stepped
from t_j to t_{j+1} under that call's rotor speed commands and the wind.
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import summary as sm
from ..backend import Backend, coerce_backend
from .._pytree import pytree_dataclass
from .._validate import finite_array, finite_scalar
from ..body import State, check_state
from ..compile_cache import PROGRAMS
from ..errors import ParameterError
from ..laws.extension import initial_ext
from ..result import SimResult
from ..simulate.spec import RunSpec
from .control import Consts, Layout
from .dynamics import RotorState
from .noise import MocapNoise, draws, key_of
from .sample import initial_inner, sample_fn
from .params import RotorParams

__all__ = ["RotorPlant", "RotorControl", "run_rotors", "simulate_rotors", "simulate_rotors_batch", "rotor_control"]


@pytree_dataclass
class RotorPlant:
    """The rotor-level vehicle: its parameters, a constant wind (m/s, world) and the
    motion-capture noise the controller measures through (None: the exact state)."""

    params: RotorParams
    wind: object = (0.0, 0.0, 0.0)
    noise: object = None

    def __post_init__(self):
        if not isinstance(self.params, RotorParams):
            raise ParameterError("plant.rotors", "must be a tt.rotors.RotorParams", self.params)
        object.__setattr__(self, "wind", jnp.asarray(finite_array("plant.rotors.wind", self.wind, (3,))))
        if self.noise is not None and not isinstance(self.noise, MocapNoise):
            raise ParameterError("plant.mocap_noise", "must be a tt.rotors.MocapNoise or None", self.noise)


class RotorControl(NamedTuple):
    """The controller of a rotor vehicle: the law (static), its parameters, the step's
    constants and layout. Build it with :func:`rotor_control` or
    ``RotorPyController(quad_params, ...).rotor_control()`` (the same design)."""

    law: Callable
    desired_force: Callable
    layout: Layout
    params: object
    consts: Consts
    sample_rate: float


def rotor_control(controller, consts: Consts, *, sample_rate, lag_compensation=True, feedback=True) -> RotorControl:
    """A :class:`RotorControl` of a thrusttrack controller (``law``, ``params``,
    ``desired_force``) and the step's constants (their h must be 1/sample_rate)."""
    rate = finite_scalar("sample_rate", sample_rate, positive=True)
    if abs(float(consts.h) * rate - 1.0) > 1e-12:
        raise ParameterError("sample_rate", f"must be 1/consts.h = {1.0 / float(consts.h):g} Hz", sample_rate)
    s = State(jnp.zeros(3), jnp.zeros(3), jnp.eye(3), jnp.zeros(3))
    ext = jax.eval_shape(lambda: initial_ext(controller.params, s, jnp.array([0.0, 0.0, 1.0])))
    n_obs = 0 if ext.obs is None else len(jax.tree.leaves(ext.obs))
    n_rotors = int(np.shape(consts.f_to_TM)[1])
    layout = Layout(obs=n_obs, n_rotors=n_rotors, lag_compensation=bool(lag_compensation), feedback=bool(feedback))
    return RotorControl(controller.law, controller.desired_force, layout, controller.params, consts, rate)


def run_rotors(law_fn, desired_force, layout: Layout, params, consts, traj, plant: RotorPlant, state0: RotorState,
               key, t0, dt, spec: RunSpec, settle_tol=0.01, noisy: bool = False, J_inv=None):
    """Pure closed-loop run on the rotor plant; returns (records, alive, t_fail) as
    :func:`thrusttrack.simulate.run` (records with a leading time axis when
    ``spec.records``; ``"summary"`` when ``spec.summary``), the records also holding
    ``rotor_speeds`` (n,), ``rotor_cmd`` (n,) and ``clipped`` (the mixer changed the command).
    ``spec.n_sub`` plant steps of ``dt`` per control sample. Static: law_fn, desired_force,
    layout, spec, noisy (the controller measures through ``plant.noise`` with ``key``).
    ``J_inv``: the inertia's inverse (default: computed here)."""
    rp = plant.params
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    dt = jnp.asarray(dt, dtype=jnp.float64)
    J_inv = jnp.linalg.inv(rp.inertia) if J_inv is None else J_inv
    n_sub = spec.n_sub
    step = sample_fn(law_fn, desired_force, layout, params, consts, traj, plant, J_inv, t0, dt, n_sub, spec.unroll)

    n_total = spec.n_records * spec.record_every      # samples; the record at n_total closes the run

    def sample(inner, j):
        return step(inner, j, draws(key, j) if noisy else None, j < n_total)

    inner0 = initial_inner(layout, state0)
    template = jax.eval_shape(lambda: sample(inner0, 0)[1])
    leaves_t, rec_td = jax.tree.flatten(template)
    sizes = [int(np.prod(x.shape)) for x in leaves_t]

    def pack(rec):
        return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(rec)])

    per = spec.record_every
    acc0 = sm.fold_init(jnp, jnp.float64) if spec.summary else None

    def block(carry, r):
        inner, acc = carry
        j0 = r * per

        def body(i, cc):
            inner, acc, packed = cc
            alive = inner[1]
            inner, rec = sample(inner, j0 + i)
            if spec.summary:
                acc = sm.fold(acc, rec, alive & ((i == 0) | spec.fold_every) & (j0 + i <= n_total), settle_tol, jnp)
            packed = jnp.where(i == 0, pack(rec), packed) if spec.records else packed
            return inner, acc, packed

        inner, acc, packed = jax.lax.fori_loop(0, per, body, (inner, acc, jnp.zeros(sum(sizes))))
        return (inner, acc), (packed if spec.records else None)

    # n_records + 1 blocks: the last one's first sample is the record at t_end (its
    # plant steps are not taken: ``live``)
    (inner, acc), recs = jax.lax.scan(block, (inner0, acc0), jnp.arange(spec.n_records + 1, dtype=jnp.int32))
    alive, t_fail = inner[1], inner[2]
    out = {}
    if spec.records:
        parts = jnp.split(recs, np.cumsum(sizes)[:-1], axis=-1)
        out = jax.tree.unflatten(rec_td, [p.reshape((spec.n_records + 1,) + lf.shape).astype(lf.dtype)
                                          for p, lf in zip(parts, leaves_t)])
    if spec.summary:
        unit = n_sub * dt if spec.fold_every else spec.steps_per_record * dt
        out["summary"] = dict(status=sm.status_code(acc["u_min"], alive, jnp).astype(jnp.int32),
                              t_fail=jnp.where(alive, jnp.nan, t_fail), **sm.fold_finish(acc, t0, unit, jnp))
    return out, alive, t_fail


def _rotor_state(state0, plant, speeds0, field="state0") -> RotorState:
    s = check_state(state0, field)
    rp = plant.params
    n = rp.n_rotors
    if speeds0 is None:   # hover: the rotors carry the weight
        speeds0 = np.full(n, np.sqrt(float(rp.mass) * float(rp.gravity) / (n * float(rp.k_eta))))
    speeds0 = finite_array("rotor_speeds0", speeds0, (n,))
    if np.any(speeds0 < float(rp.speed_min)) or np.any(speeds0 > float(rp.speed_max)):
        raise ParameterError("rotor_speeds0", f"must be within [{float(rp.speed_min):g}, {float(rp.speed_max):g}] rad/s",
                             speeds0)
    return RotorState(*(jnp.asarray(x) for x in s), jnp.asarray(speeds0))


def _spec(control: RotorControl, t0, t_final, dt, record_every, **options) -> RunSpec:
    if not isinstance(control, RotorControl):
        raise ParameterError("controller", "must be a tt.rotors.RotorControl (RotorPyController(...).rotor_control())",
                             control)
    return RunSpec.make(t0, t_final, dt, control.sample_rate, record_every, **options)


def _backend(backend, who):
    backend = coerce_backend(backend)
    if backend is Backend.C_FLOAT32:
        raise ParameterError("backend", f"{who} computes in float64: Backend.AUTO, Backend.JAX or Backend.C", backend)
    return backend


def simulate_rotors(control: RotorControl, trajectory, plant: RotorPlant, state0, *, t_final, dt=None, t0=0.0,
                    rotor_speeds0=None, record_every=1, seed=0, backend=Backend.AUTO) -> SimResult:
    """Fly ``control`` along ``trajectory`` on the rotor ``plant`` from ``state0`` (a
    tt.State; rotor speeds ``rotor_speeds0``, default hover) for ``t_final`` s.

    dt : plant RK4 step, s (default 1/(20·rate)); the control period must be a whole number of
    them. record_every : records every k control samples. seed : the mocap noise's (with
    ``plant.noise``). Returns a SimResult (``meta['rotor_saturation']``: the fraction of
    samples at which the mixer changed the command; ``meta['rotor_speeds']``, ``meta['rotor_cmd']``:
    (N, n) the rotor speeds and the commands at the records; ``meta['plant']`` = "rotors").
    backend : ``Backend.AUTO`` (default): the loop as generated C (:mod:`.c_run`) when a C
    compiler is found and the program translates, else XLA with a BackendWarning saying
    why; ``Backend.JAX``: XLA; ``Backend.C``: the C, a ParameterError naming ``backend``
    if it cannot be built. ``SimResult.backend`` says which ran (docs/rotors.md)."""
    if not isinstance(plant, RotorPlant):
        raise ParameterError("plant", "must be a tt.rotors.RotorPlant", plant)
    dt = 1.0 / (20.0 * control.sample_rate) if dt is None else finite_scalar("dt", dt, positive=True)
    spec = _spec(control, t0, t_final, dt, record_every)
    s0 = _rotor_state(state0, plant, rotor_speeds0)
    key = jnp.asarray(key_of(seed))
    backend = _backend(backend, "simulate_rotors")
    if backend is not Backend.JAX:
        from . import c_run   # the generator is imported when a run first uses it
        ran = c_run.simulate_c(control, trajectory, plant, s0, key, float(t0), float(dt), spec, backend)
        if ran is not None:
            recs, alive, t_fail, ct, rt = ran
            return _result(recs, alive, t_fail, dt, control.sample_rate, ct, rt, backend="c")
    args = (control.params, control.consts, trajectory, plant, s0, key, jnp.asarray(float(t0)), jnp.asarray(dt))
    compiled, ct = PROGRAMS.get(_run_one_jit, control.law, spec, args, desired_force=control.desired_force,
                                layout=control.layout, noisy=plant.noise is not None)
    tic = time.perf_counter()
    recs, alive, t_fail = compiled(*args)
    recs = jax.tree.map(np.asarray, recs)
    rt = time.perf_counter() - tic
    return _result(recs, bool(alive), float(t_fail), dt, control.sample_rate, ct, rt, backend="jax")


def _run_one(law_fn, prm, c, traj, plant, s0, key, t0, dt, *, spec, desired_force, layout, noisy):
    return run_rotors(law_fn, desired_force, layout, prm, c, traj, plant, s0, key, t0, dt, spec, noisy=noisy)


def _run_many(law_fn, prm, c, traj, plants, s0, keys, t0, dt, *, spec, desired_force, layout, noisy):
    one = lambda p, s, k: run_rotors(law_fn, desired_force, layout, prm, c, traj, p, s, k, t0, dt, spec,  # noqa: E731
                                     noisy=noisy)
    return jax.vmap(one)(plants, s0, keys)


_STATIC = ("law_fn", "spec", "desired_force", "layout", "noisy")
_run_one_jit = jax.jit(_run_one, static_argnames=_STATIC)
_run_many_jit = jax.jit(_run_many, static_argnames=_STATIC)


def _result(recs, alive, t_fail, dt, rate, ct, rt, backend) -> SimResult:
    meta = {"thrust_axis": [0.0, 0.0, 1.0], "plant": "rotors",
            "rotor_saturation": float(np.mean(recs["clipped"])), "rotor_speeds": recs["rotor_speeds"],
            "rotor_cmd": recs["rotor_cmd"]}
    return SimResult.from_records(recs, alive=alive, t_fail=t_fail, compile_time=ct, run_time=rt, dt=dt,
                                  control_rate=rate, meta=meta, backend=backend)


def simulate_rotors_batch(control: RotorControl, trajectory, plants, states0, *, t_final, dt=None, t0=0.0,
                          seeds=None, summary_only=True, record_every=1, backend=Backend.AUTO):
    """Many rotor-plant closed loops at once: one plant (RotorPlant) or a list (stacked),
    ``states0`` a list of tt.State (hover rotor speeds), ``seeds`` one noise seed per case
    (default 0, 1, …). Returns (the loop's output with a leading batch axis, alive (B,),
    t_fail (B,), compile s, run s); ``summary_only``: the summary only (no time axis).
    backend : ``Backend.AUTO`` (default): generated C over lanes of vehicles on every core
    (:mod:`.c_run`, :mod:`thrusttrack.simulate.c_batch`) when it can be built, else XLA
    (``jax.vmap`` of :func:`run_rotors`) with a BackendWarning saying why;
    ``Backend.JAX``: XLA; ``Backend.C``: the C or a ParameterError naming ``backend``."""
    from ..batch import stack
    states0 = list(states0)
    B = len(states0)
    if B == 0:
        raise ParameterError("states0", "must not be empty")
    plist = plants if isinstance(plants, (list, tuple)) else [plants] * B
    if len(plist) != B:
        raise ParameterError("plants", f"must be one RotorPlant or {B} (one per state)", plants)
    for p in plist:
        if not isinstance(p, RotorPlant):
            raise ParameterError("plants", "must hold tt.rotors.RotorPlant", p)
    noisy = plist[0].noise is not None
    if any((p.noise is not None) != noisy for p in plist):
        raise ParameterError("plants", "must all have mocap noise or all none")
    seeds = list(range(B)) if seeds is None else list(seeds)
    if len(seeds) != B:
        raise ParameterError("seeds", f"must hold one seed per case ({B})", seeds)
    dt = 1.0 / (20.0 * control.sample_rate) if dt is None else finite_scalar("dt", dt, positive=True)
    spec = _spec(control, t0, t_final, dt, record_every, records=not summary_only, summary=True, fold_every=True)
    S = stack([_rotor_state(s, p, None, f"states0[{i}]") for i, (s, p) in enumerate(zip(states0, plist))], "states0")
    P = stack(plist, "plants")
    K = jnp.asarray(np.stack([key_of(int(s)) for s in seeds]))
    backend = _backend(backend, "simulate_rotors_batch")
    if backend is not Backend.JAX:
        from . import c_run   # the generator is imported when a batch first uses it
        shared = not isinstance(plants, (list, tuple))
        ran = c_run.batch_c(control, trajectory, plants if shared else P, shared, S, K, float(t0), float(dt), spec,
                            backend)
        if ran is not None:
            return ran
    args = (control.params, control.consts, trajectory, P, S, K, jnp.asarray(float(t0)), jnp.asarray(dt))
    compiled, ct = PROGRAMS.get(_run_many_jit, control.law, spec, args, desired_force=control.desired_force,
                                layout=control.layout, noisy=noisy)
    tic = time.perf_counter()
    out, alive, t_fail = compiled(*args)
    out = jax.tree.map(np.asarray, out)
    return out, np.asarray(alive), np.asarray(t_fail), ct, time.perf_counter() - tic

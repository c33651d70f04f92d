"""The rotor plant's closed loop as generated C: the C back end of :func:`.loop.simulate_rotors`
and :func:`.loop.simulate_rotors_batch`.

The C is printed from the jaxpr of the loop's own control sample (:func:`.sample.sample_fn`:
the controller, the mixer, the record and the ``n_sub`` RK4 substeps of the rotor plant)
by the generators of the rigid-body loop, :mod:`thrusttrack.simulate.c_loop` (one vehicle)
and :mod:`thrusttrack.simulate.c_batch` (lanes of vehicles on every core), as a
:class:`~thrusttrack.simulate.c_loop.LoopProgram`: one C step is one control sample.

Mocap noise: the walker prints no PRNG (threefry's 32-bit integer ops and ``erf_inv`` have
no C translation), so the normals are drawn outside the loop, by the same JAX function the
XLA loop calls (:func:`.noise.draws`: ``normal(fold_in(PRNGKey(seed), j), (4, 3))``), chunk by
chunk, and fed to the C step as its input row (12 numbers per sample and vehicle). The draws
are XLA's either way; the C applies them (:func:`.noise.perturb`) as the XLA loop does.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import summary as sm
from ..backend import build_or_fallback
from ..simulate import c_batch, c_loop
from .sample import initial_inner, sample_fn
from .noise import N_DRAWS, draws

__all__ = ["SETTLE_TOL", "simulate_c", "batch_c", "draw_rows"]

SETTLE_TOL = 0.01   # m: the settle tolerance of the batch's summary (run_rotors' default)
_X = jax.ShapeDtypeStruct((N_DRAWS,), jnp.float64)


def _pack(rec):
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(rec)])


def _sample(control, P, n_sub):
    params, consts, traj, plant, J_inv, t0, dt, _ = P
    return sample_fn(control.law, control.desired_force, control.layout, params, consts, traj, plant, J_inv,
                     jnp.asarray(t0, jnp.float64), jnp.asarray(dt, jnp.float64), n_sub)


def _program(control, n_sub, noisy, batch):
    """The LoopProgram of the rotor loop: one C step is one control sample (``batch``: the
    summary folded when ``fold``; one vehicle: records only, as simulate_rotors)."""
    live = jnp.asarray(True)   # every C step is kept; the closing record's step is dropped by the host

    def advance(P, carry, k, x):
        inner, acc = carry
        draw = jnp.reshape(x, (4, 3)) if noisy else None
        inner_n, rec = _sample(control, P, n_sub)(inner, k, draw, live)
        return inner, inner_n, acc, rec

    def unit(P, carry, k, x):
        _, inner_n, acc, rec = advance(P, carry, k, x)
        return (inner_n, acc), _pack(rec)

    def step(P, carry, k, fold, x):
        inner, inner_n, acc, rec = advance(P, carry, k, x)
        acc = sm.fold(acc, rec, inner[1] & fold, P[-1], jnp)
        return (inner_n, acc), _pack(rec)

    def init(P, S):
        return initial_inner(control.layout, S[0]), (sm.fold_init(jnp, jnp.float64) if batch else None)

    def record(P, carry):
        return _sample(control, P, n_sub)(carry[0], jnp.zeros((), jnp.int32), jnp.zeros((4, 3)) if noisy else None,
                                          live)[1]

    return c_loop.LoopProgram(step if batch else unit, init, record, None, _X if noisy else None)


def _draw_one(key, j0, n):
    return jax.vmap(lambda j: draws(key, j))(j0 + jnp.arange(n, dtype=jnp.int32))


_draw_many = jax.jit(jax.vmap(_draw_one, in_axes=(0, None, None)), static_argnums=2)
_draw_one_jit = jax.jit(_draw_one, static_argnums=2)


def draw_rows(keys, j0, n, S=None):
    """The mocap normals of samples j0 .. j0+n−1 as the C loops' input rows: (n, 12) of one
    key (2,), or (n, 12, S) of keys (B, 2), the lanes past B zero (``S`` ≥ B)."""
    keys = jnp.asarray(keys)
    if keys.ndim == 1:
        return np.asarray(_draw_one_jit(keys, jnp.int32(j0), int(n))).reshape(n, N_DRAWS)
    B = keys.shape[0]
    d = np.asarray(_draw_many(keys, jnp.int32(j0), int(n))).reshape(B, n, N_DRAWS)
    out = np.zeros((n, N_DRAWS, B if S is None else S))
    out[:, :, :B] = d.transpose(1, 2, 0)
    return out


def _key(control, n_sub, noisy):
    return ("rotors", control.law, control.desired_force, control.layout, n_sub, noisy)


def simulate_c(control, trajectory, plant, s0, key, t0, dt, spec, backend):
    """simulate_rotors' run as generated C: (records, alive, t_fail, compile s, run s), or None
    after a BackendWarning when Backend.AUTO cannot build it (Backend.C: a ParameterError
    naming ``backend``), the policy of :func:`thrusttrack.backend.build_or_fallback`."""
    noisy = plant.noise is not None
    J_inv = jnp.linalg.inv(plant.params.inertia)
    P = jax.tree.map(np.asarray, (control.params, control.consts, trajectory, plant, J_inv, t0, dt, SETTLE_TOL))
    S = (jax.tree.map(np.asarray, s0),)
    tic = time.perf_counter()
    loop = build_or_fallback(backend, "simulate_rotors", lambda: c_loop.program_loop_for(
        _key(control, spec.n_sub, noisy), lambda: _program(control, spec.n_sub, noisy, False), P, S,
        spec._replace(n_sub=0, summary=False)))
    if loop is None:
        return None
    ct = time.perf_counter() - tic
    tic = time.perf_counter()
    prm = loop.params(P)
    carry = loop.start(prm, *S)
    key = np.asarray(key)
    rows = loop.run(prm, carry, spec.n_records, spec.record_every, inputs=lambda k0, n: draw_rows(key, k0, n))
    (_, alive, t_fail), _ = loop.carry_tree(carry)
    recs = loop.records(rows)
    return recs, bool(alive), float(t_fail), ct, time.perf_counter() - tic


def batch_c(control, trajectory, plants, uniform_plant, S, keys, t0, dt, spec, backend):
    """simulate_rotors_batch as generated C over lanes of vehicles: (out, alive, t_fail,
    compile s, run s) as the XLA batch returns them, or None after a BackendWarning (AUTO)
    when it cannot be built. ``plants``: the stacked RotorPlant (leading axis B), or one
    plant shared by every case (``uniform_plant``); ``S``: the stacked RotorState."""
    noisy = plants.noise is not None
    B = int(np.shape(S.p)[0])
    plant_leaves = jax.tree.leaves(plants)
    if uniform_plant:
        J_inv = np.asarray(jnp.linalg.inv(plants.params.inertia))
    else:
        J_inv = np.asarray(jax.vmap(jnp.linalg.inv)(plants.params.inertia))
    P = jax.tree.map(np.asarray, (control.params, control.consts, trajectory, plants, J_inv, t0, dt, SETTLE_TOL))
    lane = [False] * len(jax.tree.leaves((control.params, control.consts, trajectory)))
    lane += [not uniform_plant] * (len(plant_leaves) + 1) + [False] * 3
    p_leaves = jax.tree.leaves(P)
    P1 = jax.tree.unflatten(jax.tree.structure(P), [x[0] if m else x for x, m in zip(p_leaves, lane)])
    s_leaves = [np.asarray(x) for x in jax.tree.leaves(S)]
    S1 = (jax.tree.unflatten(jax.tree.structure(S), [x[0] for x in s_leaves]),)
    tic = time.perf_counter()
    loop = build_or_fallback(backend, "simulate_rotors_batch", lambda: c_batch.program_batch_for(
        _key(control, spec.n_sub, noisy), lambda: _program(control, spec.n_sub, noisy, True), P1, lane, S1,
        spec._replace(n_sub=0)))
    if loop is None:
        return None
    loop.calls += 1
    ct = time.perf_counter() - tic if loop.calls == 1 else 0.0
    tic = time.perf_counter()
    keys = np.asarray(keys)
    Spad = -(-B // c_batch.LANES) * c_batch.LANES
    carry, _, acc, records = loop.run(p_leaves, s_leaves, B, spec.n_records, spec.record_every,
                                      records=spec.records, fold_all=True,
                                      inputs=lambda k0, n: draw_rows(keys, k0, n, Spad))
    (_, alive, t_fail) = carry[0]
    unit = spec.n_sub * float(dt)
    summary = dict(status=np.asarray(sm.status_code(acc["u_min"], alive, np)).astype(np.int32),
                   t_fail=np.where(alive, np.nan, t_fail),
                   **{k: np.asarray(v) for k, v in sm.fold_finish(acc, jnp.float64(t0), unit, jnp).items()})
    out = dict(records) if records is not None else {}
    out["summary"] = summary
    return out, np.asarray(alive), np.asarray(t_fail), ct, time.perf_counter() - tic

"""Many closed loops at once: :func:`simulate_batch` is ``jax.vmap`` over the one pure
closed-loop core :func:`thrusttrack.simulate.run` (no batched twin of anything).

One concept: batched closed loops (the vmap of the one core, its inputs and its result).

What may differ between the cases of a batch:

* the initial state (``states0`` with a leading batch axis, or a list of States);
* the law's parameters (``params``: a list of LawParams, or one LawParams whose leaves
  have a leading axis where they vary, e.g. from :func:`batch_gains`: P per case's K);
* the plant (``plants``: a list of Plants, e.g. other masses and inertias), or only the
  disturbance (``disturbances``: a list, e.g. a seed per case) on the controller's model.

Everything is stacked on the host into arrays with a leading axis of length B; which
leaves carry that axis is decided by structure and shapes only, so a new batch with
other *values* reuses the compiled program (``thrusttrack.compile_cache.PROGRAMS``).

Memory: ``record_every=k`` keeps every k-th step, ``summary_only=True`` keeps no time
axis at all (the summary is accumulated inside the loop).
"""

from __future__ import annotations

import dataclasses
import time
import types
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import so3
from . import summary as sm
from ._pytree import replace
from ._validate import finite_scalar
from .backend import Backend, build_or_fallback, coerce_backend
from .body import State
from .checks import check_reference, check_step, fastest_rate
from .errors import ROTATION_TOL, ParameterError, Status
from .laws.erg import erg_records
from .laws.extension import ERG_HELD, coerce_ext, start_ext
from .laws.matrices import gain_matrix, lyapunov_P
from .plant import Limits, Plant
from .result import SimResult
from .runsize import check_spec as check_run_size
from .simulate import RunSpec, compiled_run, default_plant, observer_estimates, run

__all__ = ["simulate_batch", "BatchResult", "batch_gains", "stack"]


# -- host helpers ---------------------------------------------------------------------

def _structure_matches(a, b) -> bool:
    """Same pytree structure; node metadata may differ only on disturbance models,
    whose static fields (seed, band) describe how their arrays were drawn."""
    if a == b:
        return True
    na, nb = a.node_data(), b.node_data()
    if na is None or nb is None:
        return na is None and nb is None and a.num_leaves == b.num_leaves
    if na[0] is not nb[0]:
        return False
    if na[1] != nb[1] and getattr(na[0], "__module__", "") != "thrusttrack.disturbances":
        return False
    ca, cb = a.children(), b.children()
    return len(ca) == len(cb) and all(_structure_matches(x, y) for x, y in zip(ca, cb))


def stack(items: Sequence, field: str = "items"):
    """Stack like pytrees (States, LawParams, Plants, disturbances) along a new leading axis.

    Every leaf gets the batch axis, whether or not its values differ (the compiled
    program then depends only on the structure, never on the values). Disturbance
    models drawn from different seeds stack: their arrays are what is stacked (the
    result keeps the first item's static seed/band, which are construction-time only).
    """
    items = list(items)
    if not items:
        raise ParameterError(field, "must not be empty")
    leaves0, td0 = jax.tree.flatten(items[0])
    cols = [[np.asarray(x)] for x in leaves0]
    for i, it in enumerate(items[1:], start=1):
        leaves, td = jax.tree.flatten(it)
        if not _structure_matches(td, td0):
            raise ParameterError(f"{field}[{i}]", f"must have the same structure as {field}[0] "
                                 f"(same kinds of forces, disturbance, limits, options); got {td} vs {td0}")
        for c, (col, x) in enumerate(zip(cols, leaves)):
            x = np.asarray(x)
            if x.shape != col[0].shape:
                raise ParameterError(f"{field}[{i}]", f"leaf {c} has shape {x.shape}, {field}[0] has {col[0].shape}")
            col.append(x)
    return jax.tree.unflatten(td0, [jnp.asarray(np.stack(col)) for col in cols])


def batch_gains(controller, *, kp, kd, k1, k2, Q=None):
    """The controller's LawParams with per-case gains: K, P, Q, k1, k2 get a batch axis.

    kp, kd : (B,) or (B, 3) per case (N/m, N·s/m; (B, 3): per world axis), or one number
        for all cases; k1, k2 : (B,) 1/s, or one number; Q : one Q for all cases (default I).
    A 1-D array is always per case. P is solved for each case from its own K
    (laws.matrices.lyapunov_P), so V stays a Lyapunov function case by case. Pass the result
    as ``simulate_batch(params=...)``.
    """
    args = {"kp": np.asarray(kp, dtype=float), "kd": np.asarray(kd, dtype=float),
            "k1": np.asarray(k1, dtype=float), "k2": np.asarray(k2, dtype=float)}
    for name, a in args.items():
        if a.ndim > (2 if name in ("kp", "kd") else 1) or (a.ndim == 2 and a.shape[1] != 3):
            raise ParameterError(name, f"must be one number, (B,){' or (B, 3)' if name in ('kp', 'kd') else ''}; got shape {a.shape}")
    lengths = {a.shape[0] for a in args.values() if a.ndim >= 1}
    if len(lengths) != 1:
        raise ParameterError("batch_gains", f"give per-case gains with one common leading length B (lengths {sorted(lengths)})")
    B = lengths.pop()

    def case(name, i):
        a = args[name]
        return a if a.ndim == 0 else a[i]

    m = float(controller.params.mass)
    Ks, Ps, Qs, k1s, k2s = [], [], [], [], []
    for i in range(B):
        try:
            K = gain_matrix(case("kp", i), case("kd", i))
            P, Qm = lyapunov_P(K, m, Q)
            k1s.append(finite_scalar("k1", case("k1", i), positive=True))
            k2s.append(finite_scalar("k2", case("k2", i), positive=True))
        except ParameterError as err:
            raise ParameterError(f"{err.field}[case {i}]", str(err).split(": ", 1)[-1]) from None
        Ks.append(K), Ps.append(P), Qs.append(Qm)
    return replace(controller.params, K=jnp.asarray(np.stack(Ks)), P=jnp.asarray(np.stack(Ps)),
                   Q=jnp.asarray(np.stack(Qs)), k1=jnp.asarray(np.array(k1s)), k2=jnp.asarray(np.array(k2s)))


def _axes_against(tree, reference, field: str):
    """Axis 0 on the leaves of ``tree`` that have one dimension more than in ``reference``."""
    leaves, td = jax.tree.flatten(tree)
    ref_leaves, ref_td = jax.tree.flatten(reference)
    if td != ref_td:
        raise ParameterError(field, "must have the structure of controller.params (same forces, options), "
                             "with a leading batch axis on the leaves that vary")
    axes = []
    for x, r in zip(leaves, ref_leaves):
        nd, rd = np.ndim(x), np.ndim(r)
        if nd == rd + 1 and np.shape(x)[1:] == np.shape(r):
            axes.append(0)
        elif np.shape(x) == np.shape(r):
            axes.append(None)
        else:
            raise ParameterError(field, f"a leaf of shape {np.shape(x)} does not match {np.shape(r)} (or B × that)")
    return leaves, axes


def _batched_states(states0) -> State:
    if isinstance(states0, (list, tuple)) and not isinstance(states0, State):
        states0 = stack([State._make(tuple(s)) for s in states0], "states0")   # checked below, naming the index
    try:
        p, v, R, w = (np.asarray(x, dtype=float) for x in states0)
    except (TypeError, ValueError):
        raise ParameterError("states0", "must be a State with a leading batch axis, or a list of States") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError("states0", f"p must have shape (B, 3), not {p.shape}")
    B = p.shape[0]
    for name, a, shape in (("v", v, (B, 3)), ("R", R, (B, 3, 3)), ("w", w, (B, 3))):
        if a.shape != shape:
            raise ParameterError(f"states0.{name}", f"must have shape {shape}, not {a.shape}")
    for name, a in (("p", p), ("v", v), ("R", R), ("w", w)):
        bad = np.nonzero(~np.all(np.isfinite(a.reshape(B, -1)), axis=1))[0]
        if bad.size:
            raise ParameterError(f"states0.{name}[{bad[0]}]", "must be finite")
    err = so3.orthogonality_error(R)
    det = np.linalg.det(R)
    bad = np.nonzero((err > ROTATION_TOL) | (det <= 0))[0]
    if bad.size:
        i = bad[0]
        raise ParameterError(f"states0.R[{i}]", f"must be a rotation matrix (‖RᵀR − I‖ = {err[i]:.2e}, det = {det[i]:.3g})")
    return State(*(jnp.asarray(a) for a in (p, v, R, w)))


def _take(leaves, axes, treedef, i):
    return jax.tree.unflatten(treedef, [np.asarray(x)[i] if a == 0 else x for x, a in zip(leaves, axes)])


# -- the batched core -----------------------------------------------------------------

def _batched_run(law_fn, leaves, *, treedef, axes, spec):
    def one(*lv):
        params, traj, plant, s0, e0, t0, dt, tol, acc0 = jax.tree.unflatten(treedef, lv)
        return run(law_fn, params, traj, plant, s0, e0, t0, dt, spec, tol, acc0)

    return jax.vmap(one, in_axes=axes)(*leaves)


_batch_jit = jax.jit(_batched_run, static_argnames=("law_fn", "treedef", "axes", "spec"))


# -- the result -------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class BatchResult:
    """The outcome of B closed loops (host arrays, read-only; leading axis: the case).

    summary_arrays : dict of summary.SUMMARY_FIELDS → (B,) or (B, 3) arrays (always present).
    records : dict of series (B, N, …) as in SimResult, or None with ``summary_only``.
    alive : (B,) bool; t_fail : (B,) s (nan if the case did not fail).
    compile_time, run_time : s (compile_time is 0 when the program was cached).
    box_arrays : with ``box=``, dict of summary.BOX_FIELDS → (B,) or (B, 3) arrays: the
        counts of the unclipped commands against the box over every step (else None).
    """

    summary_arrays: dict
    records: dict | None
    alive: np.ndarray
    t_fail: np.ndarray
    compile_time: float
    run_time: float
    dt: float
    control_rate: float | None
    box_arrays: dict | None = None
    _plant: tuple = dataclasses.field(repr=False, default=())
    _params: tuple = dataclasses.field(repr=False, default=())

    def __len__(self) -> int:
        return int(self.alive.shape[0])

    @property
    def status(self) -> list[Status]:
        return [Status(int(s)) for s in self.summary_arrays["status"]]

    @property
    def ok(self) -> np.ndarray:
        return self.summary_arrays["status"] == int(Status.OK)

    def summary(self) -> dict[str, np.ndarray]:
        """The summary table: one column per SUMMARY_FIELDS entry, one row per case
        (status as names). The same numbers as ``case(i).summary()`` (where recorded)."""
        out = dict(self.summary_arrays)
        out["status"] = np.array([s.name for s in self.status])
        return out

    def to_csv(self, path) -> None:
        import csv
        table = self.summary()
        cols = []
        for k, a in table.items():
            cols += [(f"{k}_{'xyz'[j]}", a[:, j]) for j in range(a.shape[1])] if a.ndim == 2 else [(k, a)]
        with open(path, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["case"] + [c for c, _ in cols])
            for i in range(len(self)):
                wr.writerow([i] + [a[i] if a.dtype.kind in "US" else repr(a[i].item()) for _, a in cols])

    def case(self, i: int) -> SimResult:
        """Case ``i`` as a SimResult (needs the records: not available with summary_only)."""
        if self.records is None:
            raise ParameterError("case", "this batch ran with summary_only=True: it kept no time series "
                                 "(rerun the cases you need with simulate, or the batch with record_every=k)")
        if not -len(self) <= i < len(self):
            raise ParameterError("case", f"must be in [0, {len(self)})", i)
        recs = jax.tree.map(lambda a: a[i], self.records)
        plant = _take(*self._plant, i)
        params = _take(*self._params, i)
        if "obs" in recs and getattr(params, "observer", None) is not None:
            recs["d_hat"], recs["dw_hat"] = observer_estimates(params, recs)
        if "erg" in recs and getattr(params, "erg", None) is not None:
            recs.update(erg_records(params.erg, recs["V"], recs.pop("erg")))
        return SimResult.from_records(recs, alive=bool(self.alive[i]), t_fail=float(self.t_fail[i]), plant=plant,
                                      dt=self.dt, control_rate=self.control_rate,
                                      meta={"thrust_axis": np.asarray(plant.body.thrust_axis).tolist(), "case": int(i)})


# -- the driver ------------------------------------------------------------------------

def simulate_batch(controller, states0, *, t_final, dt, t0=0.0, ext0=None, params=None,
                   plants=None, trajectories=None, disturbances=None, limits=None, control_rate=None,
                   record_every: int = 1, summary_only: bool = False, settle_tol=0.01,
                   unroll: int = 1, fold_stages: bool = False, box=None, backend=Backend.AUTO) -> BatchResult:
    """Simulate B closed loops of ``controller`` at once (one compiled, vmapped loop).

    Parameters
    ----------
    controller : Backstepping (its law, trajectory and, by default, its params and model)
    states0 : State with arrays (B, 3), (B, 3), (B, 3, 3), (B, 3), or a list of B States
    t_final, dt, t0, control_rate, record_every : as in :func:`thrusttrack.simulate`
    ext0 : Ext or (u, u̇) with (B,) arrays; default ((Re)ᵀ g_d, 0) per case
    params : None (controller.params), a list of LawParams, or LawParams with a leading
        batch axis on the leaves that vary (see :func:`batch_gains`)
    plants : None (the controller's model), one Plant for all, or a list of B Plants
    trajectories : None (controller.trajectory for all), or a list of B trajectories of one
        structure (e.g. each case's governed reference, thrusttrack.laws.governor)
    disturbances : a list of B disturbances on the controller's model (with ``plants=None``)
    limits : Limits for all cases (with ``plants=None``)
    summary_only : keep no time series, only the summary (memory O(B))
    settle_tol : m, the position error band of the summary's settle time
    unroll : lax.scan unroll factor of the loop over steps (speed only)
    fold_stages : RK4 stages 2–4 compiled as a loop: about half the compile time, a
        little more run time (see :func:`thrusttrack.simulate`)
    box : a tt.Limits: count, at EVERY step (sample) and not only the records, where the
        law's unclipped torque command leaves its torque box and u is at or beyond its
        thrust range (``BatchResult.box_arrays``, :func:`thrusttrack.summary.box_counts`);
        the summary is then folded over every step too. With ``summary_only`` it needs
        ``record_every=1``.
    backend : :class:`thrusttrack.Backend`. ``AUTO`` (default): the batch as generated C
        over lanes of vehicles on every core (:mod:`thrusttrack.simulate.c_batch`; continuous
        mode) when a C compiler is found and the program translates, else XLA with a
        :class:`thrusttrack.BackendWarning` saying why; ``JAX``: XLA (``jax.vmap``); ``C``:
        the generated C, a ParameterError naming ``backend`` if it cannot be built. They
        agree to rounding; the C gives each case the numbers of ``simulate(...,
        backend=Backend.C)``. (``unroll`` and ``fold_stages`` shape the XLA program only.)

    Returns
    -------
    BatchResult
    """
    spec = RunSpec.make(t0, t_final, dt, control_rate, record_every)
    if control_rate is not None and getattr(getattr(controller, "params", None), "erg", None) is not None:
        raise ParameterError("control_rate", ERG_HELD, control_rate)
    dt = float(dt)
    if not isinstance(unroll, (int, np.integer)) or unroll < 1:
        raise ParameterError("unroll", "must be an integer ≥ 1", unroll)
    spec = spec._replace(records=not summary_only, summary=True, unroll=int(unroll), fold_stages=bool(fold_stages))
    acc0 = None
    if box is not None:
        if not isinstance(box, Limits):
            raise ParameterError("box", "must be a tt.Limits (the box the unclipped commands are counted against)", box)
        if summary_only and spec.record_every > 1:
            raise ParameterError("box", "counts every step: with summary_only=True give record_every=1", record_every)
        acc0 = sm.fold_init(jnp, jnp.float64, box=box)
        spec = spec._replace(fold_every=True)
    t0 = finite_scalar("t0", t0)
    settle_tol = finite_scalar("settle_tol", settle_tol, positive=True)
    if trajectories is None:
        traj, t_axis = controller.trajectory, None
        check_reference(traj, t0, float(t_final))
    else:
        trajectories = list(trajectories)
        for i, tr in enumerate(trajectories):
            check_reference(tr, t0, float(t_final), field=f"trajectories[{i}]")
        traj, t_axis = stack(trajectories, "trajectories"), 0
    base = controller.params

    # the law's parameters
    if params is None:
        params = base
        p_leaves, p_axes = jax.tree.leaves(base), [None] * len(jax.tree.leaves(base))
    elif isinstance(params, (list, tuple)):
        params = stack(params, "params")
        p_leaves = jax.tree.leaves(params)
        p_axes = [0] * len(p_leaves)
    else:
        p_leaves, p_axes = _axes_against(params, base, "params")

    # the plant
    if plants is not None and (disturbances is not None or limits is not None):
        raise ParameterError("plants", "give disturbance/limits inside each Plant, or omit plants")
    if plants is None:
        if disturbances is None:
            plant = default_plant(controller, None, limits)
            pl_axes = [None] * len(jax.tree.leaves(plant))
        else:
            dist = stack(disturbances, "disturbances")
            plant = default_plant(controller, dist, limits)
            dist_ids = {id(x) for x in jax.tree.leaves(dist)}
            pl_axes = [0 if id(x) in dist_ids else None for x in jax.tree.leaves(plant)]
    elif isinstance(plants, Plant):
        plant = plants
        pl_axes = [None] * len(jax.tree.leaves(plant))
    else:
        plants = list(plants)
        for i, p in enumerate(plants):
            if not isinstance(p, Plant):
                raise ParameterError(f"plants[{i}]", "must be a tt.Plant", p)
        plant = stack(plants, "plants")
        pl_axes = [0] * len(jax.tree.leaves(plant))

    # the initial states
    if isinstance(states0, State) and np.ndim(states0.p) == 1:
        states = State(*(jnp.asarray(np.asarray(x, dtype=float)) for x in states0))
        s_axes = None
    else:
        states = _batched_states(states0)
        s_axes = 0

    sizes = {np.shape(x)[0] for x, a in zip(p_leaves, p_axes) if a == 0}
    sizes |= {np.shape(x)[0] for x, a in zip(jax.tree.leaves(plant), pl_axes) if a == 0}
    if s_axes == 0:
        sizes.add(states.p.shape[0])
    if t_axis == 0:
        sizes.add(len(trajectories))
    if not sizes:
        raise ParameterError("states0", "nothing varies across the batch: give B states (or B params/plants)")
    if len(sizes) > 1:
        raise ParameterError("simulate_batch", f"the batched inputs disagree on the batch size B: {sorted(sizes)}")
    B = sizes.pop()
    check_run_size(spec, t0, t_final, dt, batch=B)  # hook: refuse records that cannot fit in memory, before compiling

    # the step-size check (for the fastest case when the gains vary)
    if any(a == 0 for a in p_axes):
        p_td = jax.tree.structure(params)
        rates = [fastest_rate(_take(p_leaves, p_axes, p_td, i)) for i in range(B)]
        check_step(_take(p_leaves, p_axes, p_td, int(np.argmax(rates))), dt, control_rate)
    else:
        check_step(params, dt, control_rate)

    # the initial thrust states: the controller's start per case, or the user's (u, u̇)
    # with the observer (if any) started at d̂ = 0 as simulate does
    has_obs = getattr(params, "observer", None) is not None
    has_erg = getattr(params, "erg", None) is not None
    started = None
    if ext0 is None or has_obs or has_erg:
        p_td = jax.tree.structure(params)
        init = lambda s, tr, *lv: start_ext(controller.desired_force, jax.tree.unflatten(p_td, lv),  # noqa: E731
                                            tr, jnp.asarray(t0), s)
        started = jax.vmap(init, in_axes=(None if s_axes is None else State(0, 0, 0, 0), t_axis, *p_axes),
                           axis_size=B)(states, traj, *p_leaves)
    if ext0 is None:
        ext = started
    else:
        ext = coerce_ext(ext0, params, field="ext0", obs0=None if started is None else started.obs, batch=B,
                         erg0=None if started is None else started.erg)
    e_axes = 0

    args = (params, traj, plant, states, ext, jnp.asarray(t0), jnp.asarray(dt), jnp.asarray(settle_tol), acc0)
    leaves, treedef = jax.tree.flatten(args)
    traj_n = len(jax.tree.leaves(traj))
    e_n = len(jax.tree.leaves(ext))
    axes = tuple(p_axes + [t_axis] * traj_n + pl_axes + [s_axes] * 4 + [e_axes] * e_n + [None, None, None]
                 + [None] * len(jax.tree.leaves(acc0)))
    if len(axes) != len(leaves):  # pragma: no cover - a structure this module does not know
        raise ParameterError("simulate_batch", "internal: axes and arguments disagree")
    backend = coerce_backend(backend)
    if backend is Backend.C_FLOAT32:
        raise ParameterError("backend", "simulate_batch computes in float64: Backend.AUTO, Backend.JAX or Backend.C",
                             backend)
    if backend is not Backend.JAX:
        ran = _batch_c(controller.law, backend, spec, B, leaves, axes, treedef, acc0)
        if ran is not None:
            summary, fold, records, alive, t_fail, ct, rt = ran
            box_arrays = None if box is None else {k: np.asarray(v) for k, v in sm.box_counts(fold).items()}
            return _result(summary, records, alive, t_fail, ct, rt, dt, control_rate, box_arrays, plant, pl_axes,
                           p_leaves, p_axes, params)
    leaves = [jnp.asarray(x) for x in leaves]
    compiled, ct = compiled_run(controller.law, spec, (leaves,), fn=_batch_jit, treedef=treedef, axes=axes)
    tic = time.perf_counter()
    out, alive, t_fail = compiled(leaves)
    jax.block_until_ready(out)
    rt = time.perf_counter() - tic

    summary = {k: np.asarray(v) for k, v in out.pop("summary").items()}
    fold = out.pop("fold", None)   # the accumulator over every step's start (before the final record)
    box_arrays = None if box is None else {k: np.asarray(v) for k, v in sm.box_counts(fold).items()}
    records = jax.tree.map(np.asarray, out) if spec.records else None
    return _result(summary, records, alive, t_fail, ct, rt, dt, control_rate, box_arrays, plant, pl_axes,
                   p_leaves, p_axes, params)


def _result(summary, records, alive, t_fail, ct, rt, dt, control_rate, box_arrays, plant, pl_axes, p_leaves, p_axes,
            params) -> BatchResult:
    if records is not None:
        for a in jax.tree.leaves(records):
            a.setflags(write=False)
    for a in summary.values():
        a.setflags(write=False)
    pl_leaves, pl_td = jax.tree.flatten(plant)
    return BatchResult(summary_arrays=summary, records=records, alive=np.asarray(alive), t_fail=np.asarray(t_fail),
                       compile_time=ct, run_time=rt, dt=dt, control_rate=control_rate, box_arrays=box_arrays,
                       _plant=(pl_leaves, pl_axes, pl_td), _params=(p_leaves, p_axes, jax.tree.structure(params)))


# NumPy for the summary's traced formulas on (B,) arrays: the element-wise branches of
# summary.fold_finish (its ``xp is np`` branch is for one run's scalars)
_ELEMENTWISE = types.SimpleNamespace(where=np.where, sqrt=np.sqrt, maximum=np.maximum, minimum=np.minimum,
                                     nan=np.nan, asarray=np.asarray)


def _batch_c(law_fn, backend, spec, B, leaves, axes, treedef, acc0):
    """The batch as generated C (:mod:`thrusttrack.simulate.c_batch`): (summary, fold
    before the final record, records or None, alive, t_fail, compile_time, run_time), or
    None after a BackendWarning when AUTO cannot build it (Backend.C: a ParameterError
    naming ``backend``): the one policy, :func:`thrusttrack.backend.build_or_fallback`."""
    from .simulate import c_batch   # the generator is imported when a batch first uses it

    params, traj, plant, states, ext, t0, dt, settle_tol, _ = jax.tree.unflatten(treedef, list(leaves))
    lane_of = {id(x): a == 0 for x, a in zip(leaves, axes)}
    inertia = np.asarray(plant.body.inertia, dtype=np.float64)
    J_inv = np.linalg.inv(inertia)
    acc = sm.fold_init(jnp, jnp.float64) if acc0 is None else acc0
    P = ((params, traj, plant, J_inv, t0, dt, settle_tol), acc)
    p_leaves = jax.tree.leaves(P)
    mask = [bool(lane_of.get(id(x), False)) for x in p_leaves]
    mask[len(jax.tree.leaves((params, traj, plant)))] = inertia.ndim == 3   # J⁻¹: per vehicle with the inertia
    one = lambda x, lane: np.asarray(x)[0] if lane else np.asarray(x)  # noqa: E731
    P1 = jax.tree.unflatten(jax.tree.structure(P), [one(x, m) for x, m in zip(p_leaves, mask)])
    s_lane = np.ndim(states.p) == 2
    s_leaves = [np.broadcast_to(np.asarray(x), (B,) + np.shape(x)[s_lane:]) for x in jax.tree.leaves(states)]
    s_leaves += [np.asarray(x) for x in jax.tree.leaves(ext)]
    s1 = jax.tree.unflatten(jax.tree.structure((states, ext)), [x[0] for x in s_leaves])
    state1, ext1 = s1
    tic = time.perf_counter()
    loop = build_or_fallback(backend, "simulate_batch",
                             lambda: c_batch.batch_loop_for(law_fn, P1, mask, state1, ext1, spec))
    if loop is None:
        return None
    loop.calls += 1
    ct = time.perf_counter() - tic if loop.calls == 1 else 0.0   # 0 when built before in this process, as XLA's
    tic = time.perf_counter()
    p_full = [np.broadcast_to(np.asarray(x), (B,) + np.shape(x)) if m and np.ndim(x) == np.ndim(x1) else np.asarray(x)
              for x, x1, m in zip(p_leaves, jax.tree.leaves(P1), mask)]
    carry, fold, acc_last, records = loop.run(p_full, s_leaves, B, spec.n_records, spec.record_every,
                                              records=spec.records, fold_all=spec.fold_every and spec.records)
    (_, alive, t_fail, _) = carry[0]
    unit = float(dt) if spec.fold_every else spec.steps_per_record * float(dt)
    done = dict(status=sm.status_code(acc_last["u_min"], alive, np).astype(np.int32),
                t_fail=np.where(alive, np.nan, t_fail),
                **sm.fold_finish(acc_last, np.float64(t0), unit, _ELEMENTWISE))
    summary = {k: np.asarray(done[k]) for k in sorted(done)}
    rt = time.perf_counter() - tic
    return summary, fold, records, alive, t_fail, ct, rt

"""The closed loop as generated C: ``simulate``'s loop run by one C call per chunk.

One concept: the C form of :func:`thrusttrack.simulate.integrator.run`'s loop.

The C is printed from the jaxpr of the loop's own JAX functions (the codegen walker,
:mod:`thrusttrack.jaxc`), so the mathematics is written once:

* ``unit``: one step (continuous: RK4 with its four law evaluations), or the head of one
  control sample (sampled: the law once, the command to hold), from
  :func:`~thrusttrack.simulate.integrator.loop_body`, with the record of the step's
  start (:func:`~thrusttrack.simulate.integrator.record_dict`, packed as the JAX loop
  packs it) and, for simulate's default records, the summary fold
  (:func:`thrusttrack.summary.fold`) of that record;
* ``sub`` (sampled): one plant substep under the held command (``sample_sub``), which the
  driver calls n_sub times per sample (the substeps are not written out n_sub times);
* ``init``: the carry at t0 (the thrust state projected, the reference at t0, the empty
  fold), as :func:`~thrusttrack.simulate.integrator.run` builds it.

The functions are a :class:`LoopProgram`: simulate's (:func:`rigid_program`) or another
closed loop's of the same carry shape (the rotor plant's, :mod:`thrusttrack.rotors.c_run`),
which may also take a per-step input row ``x`` (numbers drawn outside the loop, e.g. the
mocap noise's normals: the C has no PRNG).

A short hand-written C driver loops ``unit`` over the steps of a chunk, writes the packed
record every ``per_record`` steps into the caller's buffer and stops after the step whose
state went non-finite (``alive`` false), as the JAX loop's records are cut there.

Every number (the law's parameters, the trajectory's, the plant's, J⁻¹, t0, dt, the
settle tolerance) is an input of the C functions; the structure is fixed. Programs are
cached in the process by the arguments' structure (as ``jax.jit`` caches), and on disk
(the shared library) by the hash of the jaxpr's text and constants, the generator's own
source files, the compiler's identity and version and the compile flags
(:func:`thrusttrack.codegen.build.toolchain_key`): whatever changes the binary changes one
of these.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import cache
from .. import summary as sm
from ..compile_cache import register
from ..backend import NoCTranslation
from ..jaxc import GENERATOR_FILES, CTypes, Sym, UnsupportedPrimitive, arg, scalarize, statement
from ..jaxc.build import c_function, cache_folder, scratch_folder, compile_flags, compile_shared, compiler, load, toolchain_key, touch
from ..jaxc.source import Source
from ..jaxc.text import disk_digest
from ..laws.extension import project
from .integrator import loop_body, record_dict, reference_at
from .spec import RunSpec

__all__ = ["CLoop", "loop_for", "program_loop_for", "LoopProgram", "rigid_program", "CLoopUnsupported",
           "GEN_VERSION"]

GEN_VERSION = 1
NAME = "tt_loop"
CHUNK_STEPS = 1 << 16   # steps (samples) per C call at most: Ctrl-C and progress between calls


class CLoopUnsupported(NoCTranslation):
    """The run's program has no C translation (``reason`` says why)."""


@dataclasses.dataclass(frozen=True)
class _Leaf:
    kind: str        # 'f' (double array) or 'i' (int array: integers and bools)
    offset: int
    shape: tuple
    dtype: object


def _layout(leaves):
    """(layout per leaf, number of doubles, number of ints) of flat leaves (avals or arrays)."""
    out, nf, ni = [], 0, 0
    for lf in leaves:
        dt = np.dtype(lf.dtype) if hasattr(lf, "dtype") else np.result_type(lf)
        shape = tuple(np.shape(lf))
        size = int(np.prod(shape, dtype=int))
        if np.issubdtype(dt, np.floating):
            out.append(_Leaf("f", nf, shape, dt))
            nf += size
        elif dt == np.bool_ or np.issubdtype(dt, np.integer):
            out.append(_Leaf("i", ni, shape, dt))
            ni += size
        else:
            raise CLoopUnsupported(f"a leaf of dtype {dt}")
    return out, nf, ni


def _kind(dtype):
    dt = np.dtype(dtype)
    return "f" if np.issubdtype(dt, np.floating) else ("b" if dt == np.bool_ else "i")


def _syms(layout, fname, iname):
    arrs = []
    for lf in layout:
        a = np.empty(lf.shape, dtype=object)
        flat = a.reshape(-1)
        base = fname if lf.kind == "f" else iname
        for j in range(flat.size):
            flat[j] = Sym(f"{base}[{lf.offset + j}]", _kind(lf.dtype))
        arrs.append(a)
    return arrs


def _pack(layout, leaves, nf, ni):
    f, i = np.zeros(max(nf, 1)), np.zeros(max(ni, 1), dtype=np.intc)
    for lf, x in zip(layout, leaves):
        x = np.ravel(np.asarray(x))
        (f if lf.kind == "f" else i)[lf.offset:lf.offset + x.size] = x
    return f, i


def _unpack(layout, f, i):
    out = []
    for lf in layout:
        size = int(np.prod(lf.shape, dtype=int))
        src = f if lf.kind == "f" else i
        out.append(src[lf.offset:lf.offset + size].reshape(lf.shape).astype(lf.dtype))
    return out


def _generator_digest() -> str:
    h = hashlib.sha256(str(GEN_VERSION).encode())
    for path in GENERATOR_FILES + (__file__,):
        with open(path, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()


_GEN_DIGEST: list = []


# -- the JAX functions that are translated -------------------------------------------

class LoopProgram(NamedTuple):
    """The JAX functions a C loop is printed from. The carry is ``(inner, acc)`` with
    ``inner = (X, alive, t_fail, ...)`` (X: the state's leaves; alive a bool).

    unit(P, carry, k, x) -> (carry', packed record) — or, sampled, (carry', packed, held);
    init(P, S) -> the carry at t0 (S: the tuple of start values, e.g. (state0, ext0));
    record(P, carry) -> the record dict of the carry's step (its structure is read);
    sub(P, carry, held, i) -> carry' (sampled only); x: the per-step input (a
    ShapeDtypeStruct (nx,) float64) or None. A program of the C batch
    (:mod:`.c_batch`) has ``unit(P, carry, k, fold, x)``: the record folded when ``fold``."""

    unit: Callable
    init: Callable
    record: Callable
    sub: Callable = None
    x: object = None


def rigid_program(law_fn, spec) -> LoopProgram:
    """simulate's loop (:func:`~thrusttrack.simulate.integrator.run`) as a LoopProgram."""
    unit = _unit_fn(law_fn, spec)
    init = _init_fn(spec.summary)
    sub = _sub_fn(law_fn, spec) if spec.n_sub > 0 else None

    def record(P, carry):
        params, traj, plant, J_inv, t0, dt, _ = P
        inner = carry[0]
        _, adv, _ = loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec)
        _, (t, ref, cmd, diag, applied) = adv(inner, jnp.zeros((), jnp.int32))
        return record_dict(t, inner[0], ref, cmd, diag, applied, traj)

    return LoopProgram(lambda P, carry, k, x: unit(P, carry, k), lambda P, S: init(P, *S), record, sub)


def _unit_fn(law_fn, spec):
    """unit(P, carry, k) -> (carry', packed record): one step (continuous), or the head of
    sample k (sampled: the law, the record and the fold; the carry's reference updated, its
    state not yet advanced) with the held command as a third output."""
    summary, sampled = spec.summary, spec.n_sub > 0

    def unit(P, carry, k):
        params, traj, plant, J_inv, t0, dt, settle_tol = P
        _, advance_one, (head, _) = loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec)
        inner, acc = carry
        X, alive = inner[0], inner[1]
        if sampled:
            t, ref, cmd, diag, applied = head(inner, k)
            inner = (inner[0], inner[1], inner[2], ref)
        else:
            inner, (t, ref, cmd, diag, applied) = advance_one(inner, k)
        rec = record_dict(t, X, ref, cmd, diag, applied, traj)
        if summary:   # simulate's default: every step folded, as RunSpec(fold_every=True)
            acc = sm.fold(acc, rec, alive, settle_tol, jnp)
        packed = jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(rec)])
        return ((inner, acc), packed, (t, cmd)) if sampled else ((inner, acc), packed)

    return unit


def _sub_fn(law_fn, spec):
    """sub(P, carry, held, i) -> carry': plant substep i under the held (t_j, cmd)."""
    def sub(P, carry, held, i):
        params, traj, plant, J_inv, t0, dt, _ = P
        _, _, (_, sample_sub) = loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec)
        inner, acc = carry
        X, alive, t_fail = sample_sub((inner[0], inner[1], inner[2]), i, *held)
        return (X, alive, t_fail, inner[3]), acc

    return sub


def _init_fn(summary):
    def init(P, state0, ext0):
        params, traj, plant, J_inv, t0, dt, settle_tol = P
        t0 = jnp.asarray(t0, dtype=jnp.float64)
        X0 = (state0, project(ext0, plant.limits))
        inner = (X0, jnp.asarray(True), jnp.asarray(jnp.nan, dtype=jnp.float64), reference_at(traj, t0))
        return inner, (sm.fold_init(jnp, jnp.float64) if summary else None)

    return init


# -- C text --------------------------------------------------------------------------

def _body(ct, closed, in_syms, out_targets):
    prog = scalarize(closed, in_syms)
    if len(prog.outputs) != len(out_targets):
        raise AssertionError("output layout mismatch")
    lines = []
    for st in prog.stmts:
        lines.extend(statement(ct, st))
    for target, val in zip(out_targets, prog.outputs):
        lines.append(f"{target} = {arg(ct, val)};")
    return lines


def _targets(layout, fname, iname):
    out = []
    for lf in layout:
        base = fname if lf.kind == "f" else iname
        out.extend(f"{base}[{lf.offset + j}]" for j in range(int(np.prod(lf.shape, dtype=int))))
    return out


def _c_source(unit_lines, init_lines, ncf, nci, nrec, alive_at, sub_lines=None, nh=0, n_sub=0, nx=0) -> str:
    ind = lambda lines: "\n".join("    " + ln for ln in lines)  # noqa: E731
    sampled = sub_lines is not None
    if sampled:
        head = "double *H"
        sub = f"""
/* plant substep i of a sample under its held command H */
static void sub(const double *P, const int *PI, const double *CF, const int *CI, const double *H, int i,
                double *NF, int *NI)
{{
    (void)P; (void)PI; (void)CF; (void)CI; (void)H; (void)i;
{ind(sub_lines)}
}}
"""
        call = """unit(P, PI, cf, ci, k0 + j, x, nf, ni, r, held);
        tf = cf; cf = nf; nf = tf;
        ti = ci; ci = ni; ni = ti;
        for (int i = 0; i < N_SUB; ++i) {
            sub(P, PI, cf, ci, held, i, nf, ni);
            tf = cf; cf = nf; nf = tf;
            ti = ci; ci = ni; ni = ti;
        }"""
    else:
        head, sub = "double *H", ""
        call = """unit(P, PI, cf, ci, k0 + j, x, nf, ni, r, held);
        tf = cf; cf = nf; nf = tf;
        ti = ci; ci = ni; ni = ti;"""
    return f"""/* {NAME}: simulate's closed loop, generated by thrusttrack.simulate.c_loop. Do not edit. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define NCF {max(ncf, 1)}
#define NCI {max(nci, 1)}
#define NREC {nrec}
#define NH {max(nh, 1)}
#define N_SUB {n_sub}
#define NX {nx}

/* one step (continuous) or the head of one control sample k: carry (CF, CI) -> (NF, NI);
   X: its input row (NX numbers); R: the record of its start; H: the command held over
   the sample (sampled) */
static void unit(const double *P, const int *PI, const double *CF, const int *CI, int k, const double *X,
                 double *NF, int *NI, double *R, {head})
{{
    (void)P; (void)PI; (void)CF; (void)CI; (void)k; (void)X; (void)H;
{ind(unit_lines)}
}}
{sub}
/* the carry at t0 from the initial state S */
int {NAME}_init(const double *P, const int *PI, const double *S, const int *SI, double *NF, int *NI)
{{
    (void)P; (void)PI; (void)S; (void)SI;
{ind(init_lines)}
    return 0;
}}

/* steps (samples) k0 .. k0+n-1 from the carry (CF, CI), updated in place; the record of
   every j with j % per_record == 0 goes to rec + (j / per_record) * NREC; step j's input
   row is XS + j * NX (XS: NULL when NX is 0). Returns the steps done: n, or fewer when
   the state went non-finite (alive false after it). */
int {NAME}_run(const double *P, const int *PI, double *CF, int *CI, int k0, int n, int per_record, double *rec,
               const double *XS)
{{
    double fa[NCF], fb[NCF], scratch[NREC], held[NH];
    int ia[NCI], ib[NCI];
    double *cf = fa, *nf = fb, *tf;
    int *ci = ia, *ni = ib, *ti;
    int done = 0;
    memcpy(fa, CF, sizeof fa);
    memcpy(ia, CI, sizeof ia);
    for (int j = 0; j < n; ++j) {{
        double *r = (j % per_record == 0) ? rec + (long)(j / per_record) * NREC : scratch;
        const double *x = XS ? XS + (long)j * NX : 0;
        {call}
        done = j + 1;
        if (!ci[{alive_at}]) break;
    }}
    memcpy(CF, cf, sizeof fa);
    memcpy(CI, ci, sizeof ia);
    return done;
}}
"""


# the closed loop's own statuses: tt_loop_init returns OK; tt_loop_run returns the steps
# done (a state gone non-finite is the carry's alive flag, not a status)
LOOP_STATUSES = (("OK", 0, "ok"),)


# -- the built loop -------------------------------------------------------------------

class CLoop:
    """One compiled C loop for a structure of (params, trajectory, plant) and a spec's
    mode (continuous or n_sub, summary folded or not). ``build_time``: seconds spent
    tracing, generating and compiling (0 when it came from the disk cache: then
    ``load_time`` is the trace and the load)."""

    def __init__(self, program: LoopProgram, P, S, spec, cc=None):
        tic = time.perf_counter()
        S = tuple(S)
        carry0 = jax.eval_shape(program.init, P, S)
        k = jnp.zeros((), jnp.int32)
        sampled = spec.n_sub > 0 and program.sub is not None
        x = program.x
        self.nx = 0 if x is None else int(np.prod(x.shape, dtype=int))
        closed_u = jax.make_jaxpr(program.unit)(P, carry0, k, x)
        closed_i = jax.make_jaxpr(program.init)(P, S)
        carry1, packed, *held = jax.eval_shape(program.unit, P, carry0, k, x)
        closed_s = None
        if sampled:
            self.h_layout, nh, nhi = _layout(jax.tree.leaves(held[0]))
            if nhi:
                raise CLoopUnsupported("the held command has integer leaves")
            closed_s = jax.make_jaxpr(program.sub)(P, carry0, held[0], k)
        if jax.tree.structure(carry1) != jax.tree.structure(carry0):
            raise AssertionError("the step changes the carry's structure")
        self.p_def = jax.tree.structure(P)
        self.p_layout, self.npf, self.npi = _layout(jax.tree.leaves(P))
        self.c_def = jax.tree.structure(carry0)
        self.c_layout, self.ncf, self.nci = _layout(jax.tree.leaves(carry0))
        self.s_layout, self.nsf, self.nsi = _layout(jax.tree.leaves(S))
        self.nrec = int(packed.shape[0])
        X_leaves = len(jax.tree.leaves(carry0[0][0]))
        alive = self.c_layout[X_leaves]
        if alive.kind != "i" or np.dtype(alive.dtype) != np.bool_:
            raise AssertionError("alive is not where the carry's layout puts it")
        self.alive_at = alive.offset
        tmpl = jax.eval_shape(program.record, P, carry0)
        leaves, td = jax.tree.flatten(tmpl)
        self.rec_template = td, [(tuple(lf.shape), np.dtype(lf.dtype)) for lf in leaves]
        if not _GEN_DIGEST:
            _GEN_DIGEST.append(_generator_digest())
        cc = compiler(cc)
        parts = [disk_digest(closed_u), disk_digest(closed_i), disk_digest(closed_s) if sampled else "",
                 str(spec.n_sub if sampled else 0), str(self.nx)]
        key = hashlib.sha256("\0".join(parts + [_GEN_DIGEST[0], toolchain_key(cc, compile_flags())]).encode()
                             ).hexdigest()[:32]
        keep = not cache.is_disabled()   # THRUSTTRACK_CACHE=0 / --no-cache: nothing kept on disk
        folder = cache_folder() if keep else scratch_folder("thrusttrack-c-loop-")
        index = os.path.join(folder, f"{NAME}-{key}.lib")
        lib = None
        if os.path.exists(index):
            with open(index, encoding="utf-8") as fh:
                path = fh.read().strip()
            lib = path if os.path.exists(path) else None
            if lib is not None:
                touch(lib)   # used now: the folder's cap evicts the least recently used
        self.build_time = 0.0
        if lib is None:
            ct = CTypes("float64")
            p_syms = _syms(self.p_layout, "P", "PI")
            c_syms = _syms(self.c_layout, "CF", "CI")
            k_sym = [np.asarray(Sym("k", "i"))]
            if x is not None:
                xs = np.empty(x.shape, dtype=object)
                for j, idx in enumerate(np.ndindex(x.shape)):
                    xs[idx] = Sym(f"X[{j}]", "f")
                k_sym.append(xs)
            targets = _targets(self.c_layout, "NF", "NI") + [f"R[{j}]" for j in range(self.nrec)]
            sub_lines, nh = None, 0
            if sampled:
                targets += _targets(self.h_layout, "H", "HI")
                h_syms = _syms(self.h_layout, "H", "HI")
                nh = sum(int(np.prod(lf.shape, dtype=int)) for lf in self.h_layout)
                sub_lines = _body(ct, closed_s, p_syms + c_syms + h_syms + [np.asarray(Sym("i", "i"))],
                                  _targets(self.c_layout, "NF", "NI"))
            unit_lines = _body(ct, closed_u, p_syms + c_syms + k_sym, targets)
            init_lines = _body(ct, closed_i, p_syms + _syms(self.s_layout, "S", "SI"), _targets(self.c_layout, "NF", "NI"))
            src = _c_source(unit_lines, init_lines, self.ncf, self.nci, self.nrec, self.alive_at,
                            sub_lines=sub_lines, nh=nh, n_sub=spec.n_sub if sampled else 0, nx=self.nx)
            lib = compile_shared(Source(NAME, "", src, LOOP_STATUSES), cc=cc, folder=folder)
            tmp = f"{index}.{os.getpid()}.tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(lib)
            os.replace(tmp, index)
            self.build_time = time.perf_counter() - tic
        self.load_time = time.perf_counter() - tic
        self.path = lib
        self.lib = load(lib)
        vp = ctypes.c_void_p
        self._init = c_function(self.lib, f"{NAME}_init", [vp] * 6)
        self._run = c_function(self.lib, f"{NAME}_run", [vp, vp, vp, vp, ctypes.c_int, ctypes.c_int, ctypes.c_int, vp,
                                                         vp])

    # -- calls ---------------------------------------------------------------------

    def params(self, P):
        """The parameter arrays (P, PI) of these numbers (same structure as built)."""
        return _pack(self.p_layout, jax.tree.leaves(P), self.npf, self.npi)

    def start(self, prm, *S):
        """The carry (CF, CI) at t0 from the start values S (simulate's: state0, ext0)."""
        sf, si = _pack(self.s_layout, jax.tree.leaves(S), self.nsf, self.nsi)
        cf, ci = np.zeros(max(self.ncf, 1)), np.zeros(max(self.nci, 1), dtype=np.intc)
        self._init(prm[0].ctypes.data, prm[1].ctypes.data, sf.ctypes.data, si.ctypes.data, cf.ctypes.data, ci.ctypes.data)
        return cf, ci

    def advance(self, prm, carry, k0, n, per_record, rec, xs=None):
        """Steps k0 .. k0+n−1 in place on ``carry``; records into ``rec`` (rows of NREC);
        ``xs``: the steps' input rows (n, nx) when the program has them.
        Returns the steps done (fewer than n when the state went non-finite)."""
        cf, ci = carry
        if rec.shape[-1] != self.nrec or rec.shape[0] < -(-n // per_record) or not rec.flags.c_contiguous:
            raise AssertionError("record buffer too small")
        if self.nx:
            xs = np.ascontiguousarray(xs, dtype=np.float64)
            if xs.shape != (n, self.nx):
                raise AssertionError("input rows of the wrong shape")
        return self._run(prm[0].ctypes.data, prm[1].ctypes.data, cf.ctypes.data, ci.ctypes.data,
                         int(k0), int(n), int(per_record), rec.ctypes.data, xs.ctypes.data if self.nx else None)

    def run(self, prm, carry, n_rec, per, *, chunk=None, progress=None, inputs=None):
        """The run from ``carry`` (updated in place): n_rec records of ``per`` steps and the
        record at the end (from the final state, the step itself not kept), in chunks of
        ``chunk`` records (default: up to CHUNK_STEPS steps), ``progress(fraction)`` after
        each. ``inputs(k0, n)``: the input rows (n, nx) of steps k0 .. k0+n−1. Returns the
        packed records (cut after the step whose state went non-finite)."""
        rows = np.empty((n_rec + 1, self.nrec))
        step = max(1, CHUNK_STEPS // per) if chunk is None else chunk
        xs = (lambda k0, n: inputs(k0, n)) if self.nx else (lambda k0, n: None)  # noqa: E731
        r, alive = 0, True
        while r < n_rec:
            n = min(step, n_rec - r)
            done = self.advance(prm, carry, r * per, n * per, per, rows[r:], xs(r * per, n * per))
            if done < n * per:   # the state went non-finite in this chunk: its records end there
                alive, rows = False, rows[:r + -(-done // per)]
                break
            r += n
            if progress is not None:
                progress(r / n_rec)
        if alive:   # the record at t_end, from the final state (the step itself is not kept)
            self.advance(prm, (carry[0].copy(), carry[1].copy()), n_rec * per, 1, 1, rows[n_rec:],
                         xs(n_rec * per, 1))
        return rows

    def alive(self, carry) -> bool:
        return bool(carry[1][self.alive_at])

    def carry_tree(self, carry):
        """The carry as its pytree ((X, alive, t_fail, ref), acc) of numpy arrays."""
        return jax.tree.unflatten(self.c_def, _unpack(self.c_layout, *carry))

    def records(self, rows: np.ndarray) -> dict:
        """The record dict (leading axis: rows) of packed records (N, NREC), split as the JAX loop's."""
        td, leaves = self.rec_template
        out, k = [], 0
        for shape, dt in leaves:
            size = int(np.prod(shape, dtype=int))
            out.append(rows[:, k:k + size].reshape((rows.shape[0],) + shape).astype(dt))
            k += size
        return jax.tree.unflatten(td, out)


_LOOPS: dict = {}
register(_LOOPS.clear)   # clear_caches() forgets them (a later run loads the library from disk)


def loop_for(law_fn, P, state0, ext0, spec, cc=None) -> CLoop:
    """simulate's CLoop of this structure (built once per process; raises CLoopUnsupported
    with the reason when the program has no C translation)."""
    spec = RunSpec(n_records=1, record_every=1, n_sub=spec.n_sub, summary=spec.summary)  # what the C depends on
    return program_loop_for((law_fn, spec.n_sub, spec.summary), lambda: rigid_program(law_fn, spec), P,
                            (state0, ext0), spec, cc)


def program_loop_for(key, make_program, P, S, spec, cc=None) -> CLoop:
    """The CLoop of ``make_program()`` (a :class:`LoopProgram`) for the structure of P and
    S, built once per process per ``key`` (the static things the program depends on:
    functions, modes) and structure; CLoopUnsupported with the reason when it has no C
    translation. ``spec``: its n_sub (sampled with ``program.sub``) and summary."""
    leaves, td = jax.tree.flatten((P, tuple(S)))
    key = (key, td, tuple((np.shape(x), np.result_type(x).str) for x in leaves), cc)
    loop = _LOOPS.get(key)
    if loop is None:
        try:
            loop = CLoop(make_program(), P, S, spec, cc=cc)
        except UnsupportedPrimitive as exc:
            raise CLoopUnsupported(str(exc)) from None
        _LOOPS[key] = loop
    return loop

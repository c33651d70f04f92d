"""Many closed loops as generated C: the loop's step over lanes of vehicles, on every core.

One concept: the C form of :func:`thrusttrack.batch.simulate_batch`'s loop (continuous RK4).

The C is printed from the jaxpr of the loop's own step (:func:`~thrusttrack.simulate.
integrator.loop_body`, :func:`~thrusttrack.simulate.integrator.record_dict`,
:func:`thrusttrack.summary.fold`) by the codegen walker, as the one-vehicle C loop
(:mod:`thrusttrack.simulate.c_loop`) is; only the way the statements are laid out differs:

* **struct of arrays over lanes.** Vehicles go in blocks of :data:`LANES`; every value of
  the step that differs between vehicles is a lane of a block, and the straight-line
  statements between two library calls are one ``for (l = 0; l < LANES; ++l)`` loop that
  the compiler vectorises (selects are branch-free ternaries). Values that cross from one
  such loop to the next are ``double x[LANES]`` arrays; the others stay scalars of the
  loop body (registers).
* **uniform values once per block.** A value that depends only on inputs shared by every
  vehicle of the batch (the step's time, a trajectory that is not batched: its sines) is
  computed once per block and step, as a scalar, not per lane: the same operations on the
  same operands, so the same bits.
* **library calls** (sin, cos, atan2, …: no vector form in C99's <math.h>) on per-lane values
  are scalar loops of their own, between the vectorised loops.
* **per-step inputs**: a program may take an input row per step and vehicle (the rotor
  plant's mocap normals, drawn outside the loop), fed chunk by chunk as (steps, nx, S).
* **threads**: the blocks are split over the cores (Python threads; ctypes releases the
  GIL during a call), one contiguous range of blocks each.

Every operation is IEEE-754 double, rounded per operation as in the one-vehicle C (no
``-ffast-math``, no contraction: ``-std=c99`` sets ``-ffp-contract=off``; ``-fno-math-errno``
only drops errno), so a batch gives the one-vehicle C loop's numbers case by case, and the
XLA batch's to rounding. The flags (:data:`EXTRA_FLAGS`, ``-march=native`` with the CPU's
identity in the disk cache key) and the lane count are chosen by measurement
(docs/benchmarks.md, "Batches in C").
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import platform
import re
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np

from .. import cache
from .. import summary as sm
from ..compile_cache import register
from ..jaxc import GENERATOR_FILES, CTypes, Const, Sym, UnsupportedPrimitive, arg, scalarize
from ..jaxc.build import c_function, cache_folder, scratch_folder, compile_flags, compile_shared, compiler, load, toolchain_key, touch
from ..jaxc.emit import expr
from ..jaxc.source import Source
from ..jaxc.text import disk_digest
from ..laws.extension import project
from .c_loop import CLoopUnsupported, LoopProgram, rigid_program
from .integrator import loop_body, record_dict, reference_at

__all__ = ["BatchLoop", "batch_loop_for", "program_batch_for", "rigid_batch_program", "LANES", "EXTRA_FLAGS",
           "threads", "GEN_VERSION"]

GEN_VERSION = 1
NAME = "tt_batch"
LANES = 32                    # vehicles per block (measured: 8, 16, 32; docs/benchmarks.md)
EXTRA_FLAGS = ("-ftree-vectorize", "-fno-math-errno", "-fno-trapping-math", "-march=native")
CHUNK_STEPS = 1 << 12         # steps per C call at most (Ctrl-C and progress between calls)

# the ops the vectoriser takes in a lane loop (instructions, no library call)
_VECTOR_OPS = {"add", "add_any", "sub", "mul", "div", "eq", "ne", "lt", "le", "gt", "ge", "and", "or", "xor",
               "max", "min", "neg", "not", "abs", "sqrt", "rsqrt", "square", "sign", "is_finite", "select_n",
               "convert", "floor", "ceil"}


def threads() -> int:
    """The threads a batch uses: ``$THRUSTTRACK_THREADS`` if set, else the cores this
    process may run on."""
    raw = os.environ.get("THRUSTTRACK_THREADS", "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n < 1:
            from ..errors import ParameterError
            raise ParameterError("THRUSTTRACK_THREADS", "must be an integer ≥ 1 (threads of a C batch)", raw)
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:   # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _cpu_identity() -> str:
    """What -march=native compiles for: the machine and its CPU's model and flags."""
    ident = [platform.machine()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                k = line.split(":", 1)[0].strip()
                if k in ("model name", "flags", "Features", "CPU part", "CPU implementer"):
                    ident.append(line.strip())
                if line.strip() == "":
                    break
    except OSError:
        ident.append(platform.processor())
    return "\n".join(ident)


# -- layouts ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Leaf:
    kind: str        # 'f' or 'i'
    offset: int      # in its array (uniform or per lane)
    shape: tuple
    dtype: object
    lane: bool       # one value per vehicle (else one for the batch)


def _layout(leaves, lane_mask):
    out, n = [], {("f", False): 0, ("f", True): 0, ("i", False): 0, ("i", True): 0}
    for lf, lane in zip(leaves, lane_mask):
        dt = np.dtype(lf.dtype)
        shape = tuple(np.shape(lf))
        size = int(np.prod(shape, dtype=int))
        if np.issubdtype(dt, np.floating):
            kind = "f"
        elif dt == np.bool_ or np.issubdtype(dt, np.integer):
            kind = "i"
        else:
            raise CLoopUnsupported(f"a leaf of dtype {dt}")
        out.append(_Leaf(kind, n[(kind, bool(lane))], shape, dt, bool(lane)))
        n[(kind, bool(lane))] += size
    return out, n


def _vkind(dtype):
    dt = np.dtype(dtype)
    return "f" if np.issubdtype(dt, np.floating) else ("b" if dt == np.bool_ else "i")


def _syms(layout, names):
    """Object arrays of input symbols; ``names[(kind, lane)]``: the C array, indexed
    ``name[j]`` (uniform) or ``name[j*S + l]`` (lane: stride S)."""
    arrs = []
    for lf in layout:
        a = np.empty(lf.shape, dtype=object)
        flat = a.reshape(-1)
        base, stride = names[(lf.kind, lf.lane)]
        for j in range(flat.size):
            idx = lf.offset + j
            flat[j] = Sym(f"{base}[{idx}*{stride} + l]" if lf.lane else f"{base}[{idx}]", _vkind(lf.dtype))
        arrs.append(a)
    return arrs


def _targets(layout, fname, iname, stride):
    out = []
    for lf in layout:
        base = fname if lf.kind == "f" else iname
        out.extend(f"{base}[{lf.offset + j}*{stride} + l]" for j in range(int(np.prod(lf.shape, dtype=int))))
    return out


# -- the JAX functions that are translated -----------------------------------------------

def _step_fn(law_fn, spec):
    """step(P, carry, k, fold) -> (carry', packed record of the step's start): one RK4 step k,
    the record folded into the summary when ``fold`` (and the vehicle alive)."""
    def step(P, carry, k, fold):
        (params, traj, plant, J_inv, t0, dt, settle_tol), _ = P
        _, advance_one, _ = loop_body(law_fn, params, traj, plant, J_inv, t0, dt, spec)
        inner, acc = carry
        X, alive = inner[0], inner[1]
        inner, (t, ref, cmd, diag, applied) = advance_one(inner, k)
        rec = record_dict(t, X, ref, cmd, diag, applied, traj)
        acc = sm.fold(acc, rec, alive & fold, settle_tol, jnp)
        packed = jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(rec)])
        return (inner, acc), packed

    return step


def _init(P, S):
    (params, traj, plant, J_inv, t0, dt, settle_tol), acc0 = P
    state0, ext0 = S
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    X0 = (state0, project(ext0, plant.limits))
    inner = (X0, jnp.asarray(True), jnp.asarray(jnp.nan, dtype=jnp.float64), reference_at(traj, t0))
    return inner, acc0


def rigid_batch_program(law_fn, spec) -> LoopProgram:
    """simulate_batch's loop as a LoopProgram of the batch: ``unit(P, carry, k, fold, x)``
    (the step, the record folded when ``fold``), P = ((params, traj, plant, J⁻¹, t0, dt,
    settle_tol), acc0), S = (state0, ext0)."""
    step = _step_fn(law_fn, spec)
    one = rigid_program(law_fn, spec)   # its record: the batch's P is (the one-vehicle loop's P, acc0)
    return LoopProgram(lambda P, carry, k, fold, x: step(P, carry, k, fold), _init,
                       lambda P, carry: one.record(P[0], carry))


# -- C text ------------------------------------------------------------------------------

def _flat(args):
    for a in args:
        if isinstance(a, tuple):
            yield from _flat(a)
        else:
            yield a


def _lane_body(ct, prog, uniform_inputs, out_targets):
    """(uniform lines, [(kind, lines)], array declarations) of a program: the uniform
    statements first, then lane loops ('v': vectorised, 'c': library calls)."""
    uniform = set(uniform_inputs)
    u_stmts, lane_stmts = [], []
    for st in prog.stmts:
        if st.op in ("array_dus", "array_read"):
            raise CLoopUnsupported("a dynamic_update_slice at a run-time offset (no lane form)")
        if all(a.name in uniform for a in _flat(st.args) if isinstance(a, Sym)):
            u_stmts.append(st)
            uniform.add(st.name)
        else:
            lane_stmts.append(st)
    # the segment of each lane statement: V_r before C_r before V_{r+1}
    rank_out, seg = {}, {}
    for st in lane_stmts:
        r = max((rank_out.get(a.name, 0) for a in _flat(st.args) if isinstance(a, Sym)), default=0)
        call = st.op not in _VECTOR_OPS
        seg[st.name] = 2 * r + (1 if call else 0)
        rank_out[st.name] = r + 1 if call else r
    used_in = {}
    for st in lane_stmts:
        for a in _flat(st.args):
            if isinstance(a, Sym) and a.name in seg:
                used_in.setdefault(a.name, set()).add(seg[st.name])
    last = max(seg.values(), default=0)
    last = last + 1 if last % 2 else last     # the outputs are written in a vectorised loop
    for v in prog.outputs:
        if isinstance(v, Sym) and v.name in seg:
            used_in.setdefault(v.name, set()).add(last)
    arrays = {n for n, s in used_in.items() if s != {seg[n]}}
    arrays |= {st.name for st in lane_stmts if st.op not in _VECTOR_OPS}

    loads = [dict() for _ in range(last + 1)]   # per loop: the lane inputs it reads, loaded once at its top

    def ref(a, i):
        if isinstance(a, Sym) and a.name in arrays:
            return Sym(f"A{a.name}[l]", a.kind)
        if isinstance(a, Sym) and a.name.endswith("+ l]"):
            local = "I" + re.sub(r"[^0-9A-Za-z]+", "_", a.name.split("*")[0])
            loads[i][local] = a
            return Sym(local, a.kind)
        return a

    def fix(st, i):
        return dataclasses.replace(st, args=tuple(tuple(ref(x, i) for x in a) if isinstance(a, tuple) else ref(a, i)
                                                  for a in st.args))

    def line(st):
        i = seg[st.name]
        e = _branch_free(expr(ct, fix(st, i)))
        if st.name in arrays:
            return f"A{st.name}[l] = {e};"
        return f"const {ct.ctype(st.kind, st.dtype)} {st.name} = {e};"

    u_lines = [f"const {ct.ctype(st.kind, st.dtype)} {st.name} = {expr(ct, st)};" for st in u_stmts]
    segs = [[] for _ in range(last + 1)]
    for st in lane_stmts:
        segs[seg[st.name]].append(line(st))
    for target, v in zip(out_targets, prog.outputs):
        segs[last].append(f"{target} = {arg(ct, ref(v, last))};")
    for i, ld in enumerate(loads):
        pre = [f"const {'double' if a.kind == 'f' else 'int'} {local} = {a.name};" for local, a in ld.items()]
        segs[i] = pre + segs[i]
    decl = [f"{ct.ctype(st.kind, st.dtype)} A{st.name}[LANES];" for st in lane_stmts if st.name in arrays]
    return u_lines, [("c" if i % 2 else "v", s) for i, s in enumerate(segs) if s], decl


def _branch_free(e: str) -> str:
    """A lane statement without C's short-circuit operators: their operands are 0/1 values
    computed anyway (comparisons, bools), so ``|`` and ``&`` give the same value, and the
    vectoriser sees no control flow."""
    return e.replace(" || ", " | ").replace(" && ", " & ")


def _function(ct, head, prog, uniform_inputs, out_targets):
    u, segs, decl = _lane_body(ct, prog, uniform_inputs, out_targets)
    ind = lambda lines, n: "\n".join(" " * n + ln for ln in lines)  # noqa: E731
    parts = [head, "{", ind(u, 4), ind(decl, 4)]
    for kind, lines in segs:
        parts.append(f"    for (int l = 0; l < LANES; ++l) {{  /* {'vectorised' if kind == 'v' else 'library calls'} */")
        parts.append(ind(lines, 8))
        parts.append("    }")
    parts.append("}")
    return "\n".join(p for p in parts if p)


def _c_source(step_text, init_text, n, nx=0):
    return f"""/* {NAME}: simulate_batch's closed loop over lanes of vehicles, generated by
   thrusttrack.simulate.c_batch. Do not edit. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define LANES {LANES}
#define NCF {max(n['cf'], 1)}
#define NCI {max(n['ci'], 1)}
#define NREC {n['rec']}
#define NX {nx}

#pragma GCC diagnostic ignored "-Wunused-variable"
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"

#if defined(__GNUC__)
#define NOINLINE __attribute__((noinline))
#else
#define NOINLINE
#endif

/* one step k of a block: carry (cf, ci) -> (nf, ni), rr: the record of its start;
   pu/pui: the batch's parameters, pv/pvi: the block's (stride S); xs: the block's input
   rows of the step (NX of stride S; NULL when NX is 0). Not inlined: inlined into the
   loop over steps, GCC 12 no longer vectorises its lane loops. */
NOINLINE static void step(const double *restrict pu, const int *restrict pui, const double *restrict pv,
                 const int *restrict pvi, const long S, const double *restrict cf, const int *restrict ci,
                 const int k, const int fold, const double *restrict xs, double *restrict nf, int *restrict ni,
                 double *restrict rr)
{step_text[step_text.index("{"):]}

/* the carry at t0 of vehicles b_lo .. b_hi - 1 (whole blocks) from their states sv/svi */
static void init_block(const double *restrict pu, const int *restrict pui, const double *restrict pv,
                       const int *restrict pvi, const long S, const double *restrict sv, const int *restrict svi,
                       double *restrict nf, int *restrict ni)
{init_text[init_text.index("{"):]}

int {NAME}_init(const double *PU, const int *PUI, const double *PV, const int *PVI, long S,
                const double *SV, const int *SVI, double *CF, int *CI, int b_lo, int b_hi)
{{
    for (int b = b_lo; b < b_hi; b += LANES)
        init_block(PU, PUI, PV + b, PVI + b, S, SV + b, SVI + b, CF + b, CI + b);
    return 0;
}}

/* steps k0 .. k0+n-1 of the vehicles b_lo .. b_hi - 1 (whole blocks) from their carry
   (CF, CI: stride S), updated in place. A step k with k % per == 0 is folded into the
   summary (every step when fold_all) and, when REC is given, its record goes to
   REC + vehicle * rec_lane + (k / per) * NREC. XS: the input rows of the n steps,
   (n, NX, S) (NULL when NX is 0). */
int {NAME}_run(const double *PU, const int *PUI, const double *PV, const int *PVI, long S,
               double *CF, int *CI, int b_lo, int b_hi, int k0, int n, int per, int fold_all,
               double *REC, long rec_lane, const double *XS)
{{
    double fa[NCF * LANES], fb[NCF * LANES], rr[NREC * LANES];
    int ia[NCI * LANES], ib[NCI * LANES];
    for (int b = b_lo; b < b_hi; b += LANES) {{
        double *cf = fa, *nf = fb, *tf;
        int *ci = ia, *ni = ib, *ti;
        for (int j = 0; j < NCF; ++j)
            for (int l = 0; l < LANES; ++l) fa[j * LANES + l] = CF[j * S + b + l];
        for (int j = 0; j < NCI; ++j)
            for (int l = 0; l < LANES; ++l) ia[j * LANES + l] = CI[j * S + b + l];
        for (int j = 0; j < n; ++j) {{
            const int k = k0 + j;
            const int at = k % per == 0;
            step(PU, PUI, PV + b, PVI + b, S, cf, ci, k, at || fold_all, XS ? XS + (long)j * NX * S + b : 0,
                 nf, ni, rr);
            if (at && REC)
                for (int l = 0; l < LANES; ++l) {{
                    double *out = REC + (long)(b + l) * rec_lane + (long)(k / per) * NREC;
                    for (int q = 0; q < NREC; ++q) out[q] = rr[q * LANES + l];
                }}
            tf = cf; cf = nf; nf = tf;
            ti = ci; ci = ni; ni = ti;
        }}
        for (int j = 0; j < NCF; ++j)
            for (int l = 0; l < LANES; ++l) CF[j * S + b + l] = cf[j * LANES + l];
        for (int j = 0; j < NCI; ++j)
            for (int l = 0; l < LANES; ++l) CI[j * S + b + l] = ci[j * LANES + l];
    }}
    return 0;
}}
"""



_GEN_DIGEST: list = []


def _generator_digest() -> str:
    if not _GEN_DIGEST:
        h = hashlib.sha256(f"{GEN_VERSION} {LANES}".encode())
        for path in GENERATOR_FILES + (__file__,):
            with open(path, "rb") as fh:
                h.update(fh.read())
        _GEN_DIGEST.append(h.hexdigest())
    return _GEN_DIGEST[0]


# -- the built loop -----------------------------------------------------------------------

class BatchLoop:
    """One compiled C batch loop for a structure of P = ((params, traj, plant, J⁻¹, t0, dt,
    settle_tol), acc0) with a mask of which leaves are per vehicle. ``build_time``: seconds
    spent tracing, generating and compiling (0 when the library came from the disk cache;
    ``load_time`` then is the trace and the load)."""

    def __init__(self, program: LoopProgram, P, lane_mask, S, spec, cc=None):
        tic = time.perf_counter()
        self.calls = 0   # batches run with it (simulate_batch's compile_time is 0 after the first)
        S = tuple(S)
        step, x = program.unit, program.x
        self.nx = 0 if x is None else int(np.prod(x.shape, dtype=int))
        carry0 = jax.eval_shape(program.init, P, S)
        k = jnp.zeros((), jnp.int32)
        fold = jnp.zeros((), jnp.bool_)
        closed_s = jax.make_jaxpr(step)(P, carry0, k, fold, x)
        closed_i = jax.make_jaxpr(program.init)(P, S)
        carry1, packed = jax.eval_shape(step, P, carry0, k, fold, x)
        if jax.tree.structure(carry1) != jax.tree.structure(carry0):
            raise AssertionError("the step changes the carry's structure")
        p_leaves = jax.tree.leaves(P)
        self.p_layout, self.np_ = _layout(p_leaves, lane_mask)
        self.c_def = jax.tree.structure(carry0)
        c_leaves = jax.tree.leaves(carry0)
        self.c_layout, nc = _layout(c_leaves, [True] * len(c_leaves))
        self.ncf, self.nci = nc[("f", True)], nc[("i", True)]
        s_leaves = jax.tree.leaves(S)
        self.s_layout, ns = _layout(s_leaves, [True] * len(s_leaves))
        self.nsf, self.nsi = ns[("f", True)], ns[("i", True)]
        self.nrec = int(packed.shape[0])
        X_leaves = len(jax.tree.leaves(carry0[0][0]))
        alive = self.c_layout[X_leaves]
        if alive.kind != "i" or np.dtype(alive.dtype) != np.bool_:
            raise AssertionError("alive is not where the carry's layout puts it")
        self.alive_at, self.t_fail_at = alive.offset, self.c_layout[X_leaves + 1].offset
        tmpl = jax.eval_shape(program.record, P, carry0)
        leaves, td = jax.tree.flatten(tmpl)
        self.rec_template = td, [(tuple(lf.shape), np.dtype(lf.dtype)) for lf in leaves]
        cc = compiler(cc)
        flags = compile_flags(EXTRA_FLAGS)
        parts = [disk_digest(closed_s), disk_digest(closed_i), repr(tuple(lane_mask)), _generator_digest(),
                 toolchain_key(cc, flags), _cpu_identity(), str(self.nx)]
        key = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:32]
        keep = not cache.is_disabled()
        folder = cache_folder() if keep else scratch_folder("thrusttrack-c-batch-")
        index = os.path.join(folder, f"{NAME}-{key}.lib")
        lib = None
        if os.path.exists(index):
            with open(index, encoding="utf-8") as fh:
                path = fh.read().strip()
            lib = path if os.path.exists(path) else None
            if lib is not None:
                touch(lib)
        self.build_time = 0.0
        if lib is None:
            ct = CTypes("float64")
            pnames = {("f", False): ("pu", 1), ("i", False): ("pui", 1), ("f", True): ("pv", "S"), ("i", True): ("pvi", "S")}
            p_syms = _syms(self.p_layout, pnames)
            c_syms = _syms(self.c_layout, {("f", True): ("cf", "LANES"), ("i", True): ("ci", "LANES")})
            uniform = {s.name for lf, a in zip(self.p_layout, p_syms) if not lf.lane for s in a.reshape(-1)}
            uniform |= {"k", "fold"}
            x_syms = []
            if x is not None:
                xa = np.empty(x.shape, dtype=object)
                for j, idx in enumerate(np.ndindex(x.shape)):
                    xa[idx] = Sym(f"xs[{j}*S + l]", "f")
                x_syms = [xa]
            prog_s = scalarize(closed_s, p_syms + c_syms + [np.asarray(Sym("k", "i")), np.asarray(Sym("fold", "b"))]
                               + x_syms)
            targets = _targets(self.c_layout, "nf", "ni", "LANES") + [f"rr[{j}*LANES + l]" for j in range(self.nrec)]
            step_text = _function(ct, "", prog_s, uniform, targets)
            s_syms = _syms(self.s_layout, {("f", True): ("sv", "S"), ("i", True): ("svi", "S")})
            prog_i = scalarize(closed_i, p_syms + s_syms)
            init_text = _function(ct, "", prog_i, uniform - {"k", "fold"}, _targets(self.c_layout, "nf", "ni", "S"))
            src = _c_source(step_text, init_text, {"cf": self.ncf, "ci": self.nci, "rec": self.nrec}, self.nx)
            self.source = src
            lib = compile_shared(Source(NAME, "", src, (("OK", 0, "ok"),)), extra_flags=EXTRA_FLAGS, cc=cc,
                                 folder=folder)
            tmp = f"{index}.{os.getpid()}.tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(lib)
            os.replace(tmp, index)
            self.build_time = time.perf_counter() - tic
        self.load_time = time.perf_counter() - tic
        self.path = lib
        self.lib = load(lib)
        vp, ci_, cl = ctypes.c_void_p, ctypes.c_int, ctypes.c_long
        self._init = c_function(self.lib, f"{NAME}_init", [vp, vp, vp, vp, cl, vp, vp, vp, vp, ci_, ci_])
        self._run = c_function(self.lib, f"{NAME}_run", [vp, vp, vp, vp, cl, vp, vp, ci_, ci_, ci_, ci_, ci_, ci_,
                                                          vp, cl, vp])

    # -- host arrays -------------------------------------------------------------------

    def pack_params(self, leaves, B):
        """(PU, PUI, PV, PVI) of the flat P leaves: lane leaves (B, …), uniform ones as they are.
        The lane arrays are (n, Bpad), Bpad = B rounded up to whole blocks (padded with
        vehicle 0)."""
        S = -(-B // LANES) * LANES
        pu = np.zeros(max(self.np_[("f", False)], 1))
        pui = np.zeros(max(self.np_[("i", False)], 1), dtype=np.intc)
        pv = np.zeros((max(self.np_[("f", True)], 1), S))
        pvi = np.zeros((max(self.np_[("i", True)], 1), S), dtype=np.intc)
        for lf, x in zip(self.p_layout, leaves):
            x = np.asarray(x)
            size = int(np.prod(lf.shape, dtype=int))
            if lf.lane:
                col = _pad(x.reshape(B, size), S).T
                (pv if lf.kind == "f" else pvi)[lf.offset:lf.offset + size] = col
            else:
                (pu if lf.kind == "f" else pui)[lf.offset:lf.offset + size] = x.reshape(-1)
        return pu, pui, pv, pvi

    def pack_states(self, leaves, B):
        S = -(-B // LANES) * LANES
        sv = np.zeros((max(self.nsf, 1), S))
        svi = np.zeros((max(self.nsi, 1), S), dtype=np.intc)
        for lf, x in zip(self.s_layout, leaves):
            size = int(np.prod(lf.shape, dtype=int))
            (sv if lf.kind == "f" else svi)[lf.offset:lf.offset + size] = _pad(np.asarray(x).reshape(B, size), S).T
        return sv, svi

    def carry_tree(self, cf, ci, B):
        """The carry ((X, alive, t_fail, ref), acc) of vehicles 0 .. B−1, leading axis B."""
        out = []
        for lf in self.c_layout:
            size = int(np.prod(lf.shape, dtype=int))
            src = cf if lf.kind == "f" else ci
            out.append(src[lf.offset:lf.offset + size, :B].T.reshape((B,) + lf.shape).astype(lf.dtype))
        return jax.tree.unflatten(self.c_def, out)

    def records(self, rows) -> dict:
        """The record dict of packed records (B, N, NREC), split as the JAX loop's."""
        td, leaves = self.rec_template
        out, k = [], 0
        for shape, dt in leaves:
            size = int(np.prod(shape, dtype=int))
            out.append(rows[:, :, k:k + size].reshape(rows.shape[:2] + shape).astype(dt))
            k += size
        return jax.tree.unflatten(td, out)

    # -- the run -----------------------------------------------------------------------

    def run(self, p_leaves, s_leaves, B, n_records, per_record, *, records, fold_all, progress=None, inputs=None):
        """The batch from t0: (carry tree after the last step, accumulator before the final
        record, accumulator with it, records (B, n_records + 1, …) or None). ``inputs(k0,
        n)``: the input rows (n, nx, S) of steps k0 .. k0+n−1 (S: B padded to whole blocks)
        when the program has them."""
        S = -(-B // LANES) * LANES
        pu, pui, pv, pvi = self.pack_params(p_leaves, B)
        sv, svi = self.pack_states(s_leaves, B)
        cf = np.zeros((max(self.ncf, 1), S))
        ci = np.zeros((max(self.nci, 1), S), dtype=np.intc)
        ptr = lambda a: a.ctypes.data  # noqa: E731
        self._init(ptr(pu), ptr(pui), ptr(pv), ptr(pvi), S, ptr(sv), ptr(svi), ptr(cf), ptr(ci), 0, S)
        rec = np.zeros((S, n_records + 1, self.nrec)) if records else None
        rec_p = ptr(rec) if records else None
        lane = (n_records + 1) * self.nrec
        n_steps = n_records * per_record
        nblocks = S // LANES
        nt = min(threads(), nblocks)
        ranges = [(LANES * (nblocks * i // nt), LANES * (nblocks * (i + 1) // nt)) for i in range(nt)]

        def rows(k0, n):
            if not self.nx:
                return None
            xs = np.ascontiguousarray(inputs(k0, n), dtype=np.float64)
            if xs.shape != (n, self.nx, S):
                raise AssertionError("input rows of the wrong shape")
            return xs

        def call(lo_hi, k0, n, fold, xs):
            lo, hi = lo_hi
            self._run(ptr(pu), ptr(pui), ptr(pv), ptr(pvi), S, ptr(cf), ptr(ci), lo, hi, k0, n, per_record, fold,
                      rec_p, lane, None if xs is None else ptr(xs))

        # ~4·10⁶ vehicle-steps per call at most; with inputs ~2.6·10⁵ (their rows: ~25 MB for nx = 12)
        budget = (1 << 22) if not self.nx else (1 << 18)
        chunk = max(16 if not self.nx else 1, min(CHUNK_STEPS, budget // S))
        with ThreadPoolExecutor(max_workers=nt) if nt > 1 else _Serial() as pool:
            k = 0
            while k < n_steps:
                n = min(chunk, n_steps - k)
                xs = rows(k, n)
                list(pool.map(lambda r: call(r, k, n, int(fold_all), xs), ranges))
                k += n
                if progress is not None:
                    progress(k / n_steps)
            before = (cf.copy(), ci.copy())
            xs = rows(n_steps, 1)
            list(pool.map(lambda r: call(r, n_steps, 1, 1, xs), ranges))   # the final record, folded
        carry = self.carry_tree(*before, B)
        acc_last = self.carry_tree(cf, ci, B)[1]
        recs = self.records(rec[:B]) if records else None
        return carry, carry[1], acc_last, recs


class _Serial:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, items):
        return [fn(x) for x in items]


def _pad(x, S):
    """x (B, n) padded to (S, n) with copies of row 0."""
    if x.shape[0] == S:
        return x
    return np.concatenate([x, np.broadcast_to(x[:1], (S - x.shape[0],) + x.shape[1:])], axis=0)


_LOOPS: dict = {}
register(_LOOPS.clear)


def batch_loop_for(law_fn, P, lane_mask, state0, ext0, spec, cc=None) -> BatchLoop:
    """simulate_batch's BatchLoop of this structure (built once per process; CLoopUnsupported
    with the reason when it has no C translation). ``P``, ``state0``, ``ext0``: one vehicle's shapes."""
    if spec.n_sub:
        raise CLoopUnsupported("sampled-data mode (control_rate) has no C batch yet")
    return program_batch_for(law_fn, lambda: rigid_batch_program(law_fn, spec), P, lane_mask, (state0, ext0), spec,
                             cc)


def program_batch_for(key, make_program, P, lane_mask, S, spec, cc=None) -> BatchLoop:
    """The BatchLoop of ``make_program()`` (a LoopProgram of the batch: ``unit(P, carry, k,
    fold, x)``) for the structure of one vehicle's P and S, built once per process per
    ``key`` (what the program depends on statically) and structure."""
    leaves, td = jax.tree.flatten((P, tuple(S)))
    key = (key, td, tuple((np.shape(x), np.result_type(x).str) for x in leaves), tuple(lane_mask), cc)
    loop = _LOOPS.get(key)
    if loop is None:
        try:
            loop = BatchLoop(make_program(), P, lane_mask, S, spec, cc=cc)
        except UnsupportedPrimitive as exc:
            raise CLoopUnsupported(str(exc)) from None
        _LOOPS[key] = loop
    return loop

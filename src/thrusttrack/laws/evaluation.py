"""One evaluation of a controller's law on the host: inputs checked in NumPy, one compiled call.

``Backstepping.evaluate`` and the baselines' ``evaluate`` come here. The time, the state,
(u, u̇, obs) and the disturbance are checked with NumPy (the errors name the field), packed
into one float64 vector and passed to one function compiled once per controller (its
parameters and trajectory are part of it); the outputs come back as one vector, read on
the host once. The mathematics is the controller's pure law, called as everywhere else.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import finite_array, finite_scalar
from ..backend import Backend, coerce_backend
from ..jaxc.call import fast_function, select_c
from ..body import State, check_state
from ..errors import ParameterError
from .extension import Ext, coerce_ext
from .observer import ObserverState

__all__ = ["Evaluation", "evaluate"]


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One evaluation of the law (host arrays). Units: N·m, N/s², N, N/s."""

    torque: np.ndarray
    thrust_ddot: np.ndarray
    V: np.ndarray
    W: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    residuals: np.ndarray
    heading_error: np.ndarray
    V_heading: np.ndarray
    heading_singular: np.ndarray
    g_d: np.ndarray


# the packed output: (name, size); heading_singular travels as 0.0/1.0
_OUT = (("torque", 3), ("thrust_ddot", 1), ("V", 1), ("W", 1), ("z0", 6), ("z1", 3), ("z2", 3), ("residuals", 4),
        ("heading_error", 1), ("V_heading", 1), ("heading_singular", 1), ("g_d", 3))


def _packed(law, params, trajectory, x, n_obs):
    """The packed law x ↦ out (``_OUT``) at x = (t, p, v, R (row-major), ω, u, u̇, ξ (n_obs[0]),
    ζ (n_obs[1]), δ, δ_ω): what JAX jits and the C back end compiles."""
    n_xi, n_zeta = n_obs
    t, p, v, R, w = x[0], x[1:4], x[4:7], x[7:16].reshape(3, 3), x[16:19]
    obs = None
    if n_xi:
        obs = ObserverState(x[21:24], x[24:27] if n_zeta else None)
    k = 21 + n_xi + n_zeta
    cmd, diag = law(params, State(p, v, R, w), Ext(x[19], x[20], obs), trajectory.reference(t),
                    (x[k:k + 3], x[k + 3:k + 6]))
    parts = [cmd.torque, cmd.thrust_ddot, diag.V, diag.W, diag.z0, diag.z1, diag.z2, diag.residuals,
             diag.heading_error, diag.V_heading, diag.heading_singular.astype(x.dtype), diag.g_d]
    return jnp.concatenate([jnp.reshape(a, (-1,)) for a in parts])


def _compiled(law, params, trajectory, n_obs: tuple[int, int]):
    """The packed law for this controller under JAX (parameters and trajectory compiled in)."""

    def packed(x):
        return _packed(law, params, trajectory, x, n_obs)

    return jax.jit(packed)


_NUMBER = (float, int, np.floating, np.integer)
_ROT_TOL = 1e-6  # as body.check_state
_ROT_TOL2 = _ROT_TOL * _ROT_TOL


def _quick_kinds(t, state, ext):
    """(p, v, R, w, u, u̇) for the common call, a State of numeric arrays of the right shapes
    and (u, u̇) of numbers without an observer or a disturbance; None for anything else (the
    field-by-field checks then run, and they name the field)."""
    if not isinstance(state, State):
        return None
    if isinstance(ext, Ext):
        if ext.obs is not None:
            return None
        u, ud = ext.u, ext.u_dot
    elif isinstance(ext, tuple) and len(ext) == 2:
        u, ud = ext
    else:
        return None
    if not (isinstance(t, _NUMBER) and isinstance(u, _NUMBER) and isinstance(ud, _NUMBER)) or isinstance(t, bool):
        return None
    p, v, R, w = state
    if not (isinstance(p, np.ndarray) and isinstance(v, np.ndarray) and isinstance(R, np.ndarray)
            and isinstance(w, np.ndarray)):
        return None
    if not (p.dtype.kind in "fi" and v.dtype.kind in "fi" and R.dtype.kind in "fi" and w.dtype.kind in "fi"):
        return None
    if p.shape != (3,) or v.shape != (3,) or R.shape != (3, 3) or w.shape != (3,):
        return None
    return p, v, R, w, u, ud


def _rotation_measures(a, b, c, d, e, f, g, h, i):
    """(‖RᵀR − I‖², det R) of R = [[a, b, c], [d, e, f], [g, h, i]], entry by entry (Python
    floats here; traced into the C law by :func:`_c_law`, the same operations)."""
    e00, e11, e22 = a * a + d * d + g * g - 1.0, b * b + e * e + h * h - 1.0, c * c + f * f + i * i - 1.0
    e01, e02, e12 = a * b + d * e + g * h, a * c + d * f + g * i, b * c + e * f + h * i
    err2 = e00 * e00 + e11 * e11 + e22 * e22 + 2.0 * (e01 * e01 + e02 * e02 + e12 * e12)
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return err2, det


def _quick_check(t, state, ext):
    """:func:`_quick_kinds`, and R ∈ SO(3) (‖RᵀR − I‖ ≤ 1e-6, det > 0) as ``check_state``
    tests it. (Finiteness is the caller's: one test over the packed vector.)"""
    q = _quick_kinds(t, state, ext)
    if q is None:
        return None
    err2, det = _rotation_measures(*q[2].ravel().tolist())
    if not (err2 <= _ROT_TOL * _ROT_TOL and det > 0):
        return None
    return q


def _quick_pack(t, state, ext):
    """x for the common call (:func:`_quick_check`) with one finiteness test over the whole
    vector; None when a check fails."""
    q = _quick_check(t, state, ext)
    if q is None:
        return None
    p, v, R, w, u, ud = q
    x = np.concatenate((np.array((t,), dtype=float), p, v, R.reshape(9), w, np.array((u, ud, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))))
    if not np.isfinite(x).all():
        return None
    return x


def _unpack(out) -> Evaluation:
    fields, k = {}, 0
    for name, n in _OUT:
        fields[name] = out[k:k + n] if n > 1 else np.asarray(out[k])
        k += n
    fields["heading_singular"] = np.asarray(bool(fields["heading_singular"]))
    return Evaluation(**fields)


_TRUE, _FALSE = np.asarray(True), np.asarray(False)
_TRUE.flags.writeable = _FALSE.flags.writeable = False


def _unpack_c(y) -> Evaluation:
    """:func:`_unpack` of a fresh float64 output vector, as views (the same fields, dtypes and
    shapes). The frozen dataclass is filled through its ``__dict__``, as its own ``__init__``
    does through ``object.__setattr__``, at a third of the cost."""
    ev = object.__new__(Evaluation)
    ev.__dict__.update(torque=y[0:3], thrust_ddot=y[3, ...], V=y[4, ...], W=y[5, ...], z0=y[6:12], z1=y[12:15],
                       z2=y[15:18], residuals=y[18:22], heading_error=y[22, ...], V_heading=y[23, ...],
                       heading_singular=_TRUE if y[24] else _FALSE, g_d=y[25:28])
    return ev


class _CLaw:
    """The packed law of one controller as generated C (jaxc.call): a bound call, the
    views of its input buffer the common call fills. Calls hold its lock (one buffer)."""

    def __init__(self, call):
        self.call = call
        # float64: R's check comes back from the C (out[28:30]) as check_state computes it; in
        # float32 it would not be the same decision, so it is made in Python first
        self.f64 = call.fn.dtype == np.float64
        x = call.x
        self.x, self.p, self.v, self.R, self.w = x, x[1:4], x[4:7], x[7:16].reshape(3, 3), x[16:19]
        self.lock = call.lock

    def quick(self, t, p, v, R, w, u, ud):
        """(status, y) at the common call's inputs (the disturbance slots stay 0)."""
        with self.lock:
            x = self.x
            x[0] = t
            self.p[...] = p
            self.v[...] = v
            self.R[...] = R
            self.w[...] = w
            x[19] = u
            x[20] = ud
            code = self.call()
            return code, self.call.y.astype(np.float64)   # a copy: the buffer is the next call's

    def full(self, x):
        """(status, y) at a whole packed vector."""
        with self.lock:
            self.x[...] = x
            code = self.call()
            y = self.call.y.astype(np.float64)
            self.x[19:] = 0.0     # the common call fills [0, 19) and u, u̇ only
            return code, y


def _c_packed(law, params, trajectory, x, n_obs):
    """:func:`_packed`, then (‖RᵀR − I‖², det R) of x's R: the C checks the rotation of the
    common call in the same call (out[28], out[29])."""
    out = _packed(law, params, trajectory, x, n_obs)
    err2, det = _rotation_measures(*(x[7 + k] for k in range(9)))
    return jnp.concatenate([out, jnp.stack([err2, det])])


def _c_law(law, params, trajectory, n_obs, precision):
    n = 27 + n_obs[0] + n_obs[1]
    fn = fast_function(lambda prm, tr, x: _c_packed(law, prm, tr, x, n_obs), (params, trajectory), (np.zeros(n),),
                       name="tt_evaluate", precision=precision, key=("evaluate", law, n_obs))
    return _CLaw(fn.bind(params, trajectory))


_AUTO = Backend.AUTO
_SLOTS = {Backend.AUTO: "_evaluate_fn", Backend.JAX: "_evaluate_fn_jax", Backend.C: "_evaluate_fn_c",
          Backend.C_FLOAT32: "_evaluate_fn_c_float32"}


def evaluate(controller, t, state, ext, disturbance=None, *, backend=Backend.AUTO) -> Evaluation:
    """The law of ``controller`` at (t, state, ext); ``disturbance`` = (δ (3,) N world,
    δ_ω (3,) N·m body), for the residuals only (default zero). ``backend``: a tt.Backend
    (AUTO: the generated C when it can be built, else JAX with a BackendWarning)."""
    if backend is not _AUTO:
        backend = coerce_backend(backend)
    params = controller.params
    if getattr(params, "erg", None) is not None:
        raise ParameterError("controller", "has the feedback governor (params.erg): its law needs the governor's state "
                             "Ext.erg and is evaluated inside simulate / simulate_batch; evaluate the controller "
                             "without it (the one governed() was given)")
    if disturbance is None and getattr(params, "observer", None) is None:
        hit = controller.__dict__.get("_evaluate_fn" if backend is _AUTO else _SLOTS[backend])
        if hit is not None and hit[1] is params and hit[2] is controller.trajectory and hit[0] == (0, 0):
            fn = hit[3]     # (what _cached returns, without its call)
        else:
            fn = _cached(controller, (0, 0), backend)
        if type(fn) is _CLaw:
            q = _quick_kinds(t, state, ext) if fn.f64 else _quick_check(t, state, ext)
            if q is not None:
                code, y = fn.quick(t, *q)
                if code == 0 and y[28] <= _ROT_TOL2 and y[29] > 0:
                    return _unpack_c(y)
                # a non-finite input or R not a rotation: the checks below name it; a
                # non-finite output: JAX's numbers
        else:
            x = _quick_pack(t, state, ext)
            if x is not None:
                return _unpack(np.asarray(fn(x)))
    t = finite_scalar("t", t)
    s = check_state(state)
    e = coerce_ext(ext, controller.params, field="ext", host=True)
    if disturbance is None:
        d = dw = np.zeros(3)
    else:
        try:
            d, dw = disturbance
        except (TypeError, ValueError):
            raise ParameterError("disturbance", "must be the pair (delta (3,), delta_w (3,))", disturbance) from None
        d, dw = finite_array("disturbance.delta", d, (3,)), finite_array("disturbance.delta_w", dw, (3,))
    obs = [] if e.obs is None else [e.obs.xi] + ([] if e.obs.zeta is None else [e.obs.zeta])
    x = np.concatenate([[t], s.p, s.v, s.R.ravel(), s.w, [e.u, e.u_dot], *obs, d, dw])
    n_obs = (0, 0) if e.obs is None else (3, 0 if e.obs.zeta is None else 3)
    fn = _cached(controller, n_obs, backend)
    if type(fn) is _CLaw:
        code, y = fn.full(x)
        if code == 0:
            return _unpack_c(y)
        if code != 3:
            raise ParameterError("state", fn.call.fn.status_message(code, "law"))
        # The C zeroes a non-finite result (status 3): the same call under JAX gives the
        # non-finite numbers Backend.JAX returns.
        fn = _cached(controller, n_obs, Backend.JAX)
    return _unpack(np.asarray(fn(x)))


def _cached(controller, n_obs, backend=Backend.JAX):
    """The compiled packed law of this controller for ``backend`` (a _CLaw for the C, a jitted
    function for JAX), built again if its params or trajectory were replaced since."""
    slot = "_evaluate_fn" if backend is _AUTO else _SLOTS[backend]
    params, trajectory = controller.params, controller.trajectory
    hit = controller.__dict__.get(slot)
    if hit is None or hit[0] != n_obs or hit[1] is not params or hit[2] is not trajectory:
        law = type(controller).law
        fn = select_c(backend, f"{type(controller).__name__}.evaluate",
                      lambda: _c_law(law, params, trajectory, n_obs, backend.precision))
        if fn is None:
            fn = _compiled(law, params, trajectory, n_obs)
        hit = (n_obs, params, trajectory, fn)
        controller.__dict__[slot] = hit
    return hit[3]

"""The controller's own states: the thrust u, its rate u̇ and the observer state.

The backstepping law extends the vehicle by the thrust: u and u̇ are states of the
controller (the law commands ü), and so is the disturbance observer's state. Every
caller — ``simulate``, ``simulate_batch``, ``Backstepping.evaluate``, the RotorPy and
Basilisk adapters, the generated C — starts, checks, limits and advances them with the
functions of this module, and nothing else:

* :func:`initial_ext` — (u, u̇) = ((Re)ᵀg_d, 0), the observer with d̂ = 0
  (:func:`start_ext`: the same from a trajectory at t, jitted);
* :func:`coerce_ext` — the one host-side check of a user's (u, u̇) or :class:`Ext`;
* :func:`project` — u onto the thrust range, u̇ not pushing past a bound (anti-windup);
* :func:`apply_rate` — ext + a·rate, the step an integrator combines;
* :func:`advance_held` — (u, u̇, obs) over one control period under a held ü, the
  thrust the plant receives chosen by a :class:`ThrustHold`.

All of them are pure. :func:`project` and :func:`advance_held` run on host floats
(Python or NumPy scalars: plain float arithmetic, for the adapters' per-call path) and on
JAX arrays (traced inside ``jit``/``vmap``) with the same operations in the same order.
"""

from __future__ import annotations

import enum
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import reject_text
from ..errors import ParameterError
from . import observer as _obs

__all__ = ["ERG_HELD", "Ext", "ExtRate", "ThrustHold", "ThrustRange", "Held", "thrust_range", "initial_ext", "start_ext", "coerce_ext",
           "project", "apply_rate", "advance_held"]


ERG_HELD = ("the feedback governor (laws/erg.py) runs in the continuous loop only: its invariance is proved "
            "for the continuous closed loop, and a state advanced by a held rate between samples is not that "
            "loop (docs/bounded.md §11)")


class Ext(NamedTuple):
    """The controller's own states: thrust u (N), its rate u̇ (N/s), and the state of a
    disturbance observer (an ``ObserverState``; None when the law has no observer)."""

    u: jax.Array
    u_dot: jax.Array
    obs: object = None
    erg: object = None     # the feedback governor's state ξ (laws/erg.py ERGState); None without one


class ExtRate(NamedTuple):
    """The time derivative of an :class:`Ext`: u̇ (N/s), ü (N/s²) and the observer
    state's rate (an ``ObserverState`` of rates; None without an observer)."""

    u_dot: jax.Array
    u_ddot: jax.Array
    obs: object = None
    erg: object = None     # ξ̇ of the feedback governor (None without one)


class ThrustHold(enum.Enum):
    """How the thrust of one control period, over which ü is held, reaches the plant.

    Within the period u(s) = u + u̇ s + ½ ü s² exactly; the options differ in what
    the plant is given:

    RK4
        The plant's RK4 step samples u where its stages are: the extension is integrated
        by the same RK4 step as the plant (exact on the quadratic up to rounding), and the
        plant's four stages get the four stage values of u (``simulate``'s sampled mode;
        one call per plant substep).
    MEAN
        One thrust for the period: the mean u + u̇h/2 + üh²/6 of u(s), i.e. the same
        impulse (the Basilisk module, whose force message is held over its call).
    MIDPOINT
        One thrust for the period: u(h/2) = u + u̇h/2 + üh²/8 (the RotorPy adapter, whose
        motor command is held over its call).
    """

    RK4 = "rk4"
    MEAN = "mean"
    MIDPOINT = "midpoint"


class ThrustRange(NamedTuple):
    """The range (lo, hi) the thrust state is projected onto, N (±inf: unbounded)."""

    lo: float = -math.inf
    hi: float = math.inf


class Held(NamedTuple):
    """The result of :func:`advance_held`.

    thrust : the thrust the plant receives over the period (MEAN, MIDPOINT: one value;
        RK4: the tuple of the four stage values), not clipped (the actuator limits are the
        plant's: ``plant.apply_limits``)
    thrust_rate : u̇ where that thrust is taken (MEAN: the mean of u̇, MIDPOINT: u̇(h/2);
        both u̇ + üh/2), N/s; None for RK4
    ext : (u, u̇, obs) at the end of the period, projected onto the thrust range
    """

    thrust: object
    thrust_rate: object
    ext: Ext


def thrust_range(limits) -> ThrustRange:
    """The thrust range of ``limits``: a ``tt.Limits``, a ThrustRange (or (lo, hi) pair), or None."""
    if limits is None:
        return ThrustRange()
    if hasattr(limits, "thrust_min"):
        return ThrustRange(float(np.asarray(limits.thrust_min)), float(np.asarray(limits.thrust_max)))
    lo, hi = limits
    return ThrustRange(float(lo), float(hi))


def initial_ext(params, state, g_d) -> Ext:
    """(u, u̇) = ((Re)ᵀ g_d, 0): the thrust that gives the desired force's component along
    the thrust axis, at rest; with an observer (``params.observer``), its state with d̂ = 0.

    ``g_d`` (3,) N, world: the law's desired force at this state and reference, from the
    controller's pure ``desired_force(params, ref, state)``. Pure; jit and vmap freely.
    """
    u = (state.R @ params.e) @ g_d
    obs = None
    observer = getattr(params, "observer", None)
    if observer is not None:
        obs = _obs.initial_state(observer, params.mass, params.inertia, state.v, state.w)
    erg = getattr(params, "erg", None)
    if erg is not None:   # the feedback governor starts its chain on the vehicle (laws/erg.py ERGParams.start)
        u, xi = erg.start(params, state)
        return Ext(u, jnp.zeros((), dtype=jnp.result_type(u)), obs, xi)
    return Ext(u, jnp.zeros((), dtype=jnp.result_type(u)), obs)


@functools.partial(jax.jit, static_argnums=0)
def start_ext(desired_force, params, trajectory, t, state) -> Ext:
    """:func:`initial_ext` at time t with the reference of ``trajectory`` and the
    controller's pure ``desired_force(params, ref, state)`` (static): jitted once per
    desired-force function and argument shapes; vmap it over states or parameters."""
    return initial_ext(params, state, desired_force(params, trajectory.reference(t), state))


def _finite(field: str, value, shape) -> np.ndarray:
    reject_text(field, value, f"a real number{'' if shape == () else ' array'}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(field, f"must be a real number{'' if shape == () else ' array'}", value) from None
    try:
        arr = np.broadcast_to(arr, shape)
    except ValueError:
        raise ParameterError(field, f"must have shape {shape} (or broadcast to it), not {arr.shape}", value) from None
    if not np.all(np.isfinite(arr)):
        raise ParameterError(field, "must be finite (no NaN or inf)", value)
    return arr


def coerce_ext(ext, params, *, field: str = "ext0", obs0=None, batch: int | None = None, host: bool = False,
               erg0=None) -> Ext:
    """A user's initial thrust states, checked on the host; the one place that does it.

    Parameters
    ----------
    ext : an Ext, or the pair (u, u̇) (N, N/s)
    params : the law's parameters (``params.observer`` says whether an observer state is needed)
    field : the name the errors give (``ext0``, ``ext``)
    obs0 : the observer state to use when ``ext`` carries none (e.g. ``initial_ext(...).obs``,
        d̂ = 0); None: an observer law then needs an Ext with ``obs``
    batch : None for one vehicle (scalars u, u̇; ξ, ζ (3,)), or B: u, u̇ broadcast to (B,),
        ξ, ζ to (B, 3)
    host : return NumPy arrays (no JAX dispatch; for a host path that packs its inputs)
    erg0 : the feedback governor's state to use when ``ext`` carries none (``initial_ext(...).erg``)

    Returns
    -------
    Ext of JAX float64 arrays (NumPy with ``host``). Raises ParameterError naming the field (``ext0.u``,
    ``ext0.obs.xi``, ...) and what is allowed.
    """
    erg = None
    if isinstance(ext, Ext):
        u, ud, obs, erg = ext
    else:
        try:
            u, ud = ext
        except (TypeError, ValueError):
            raise ParameterError(field, "must be the pair (u, u_dot) or a tt.Ext", ext) from None
        obs = None
    lead = () if batch is None else (int(batch),)
    arr = np.asarray if host else jnp.asarray
    u = _finite(f"{field}.u", u, lead)
    ud = _finite(f"{field}.u_dot", ud, lead)
    erg = _coerce_erg(params, erg, field, erg0, lead, arr)
    observer = getattr(params, "observer", None)
    if observer is None:
        if obs is not None:
            raise ParameterError(f"{field}.obs", "this law has no observer: give obs=None", obs)
        return Ext(arr(u), arr(ud), None, erg)
    if obs is None:
        if obs0 is None:
            raise ParameterError(field, "the law has an observer: pass an Ext with obs (from initial_ext), not a pair",
                                 ext)
        return Ext(arr(u), arr(ud), obs0, erg)
    if not hasattr(obs, "xi"):
        raise ParameterError(f"{field}.obs", "must be an ObserverState(xi, zeta) (from initial_ext)", obs)
    xi = _finite(f"{field}.obs.xi", obs.xi, lead + (3,))
    zeta = None
    if observer.torque_gain is not None:
        if getattr(obs, "zeta", None) is None:
            raise ParameterError(f"{field}.obs.zeta", "the observer estimates the torque: give zeta (3,)", obs)
        zeta = arr(_finite(f"{field}.obs.zeta", obs.zeta, lead + (3,)))
    return Ext(arr(u), arr(ud), _obs.ObserverState(arr(xi), zeta), erg)


def _coerce_erg(params, erg, field, erg0, lead, arr):
    """The feedback governor's state of a user's Ext: checked (w (3,), y (4, 3), finite), or ``erg0``."""
    if getattr(params, "erg", None) is None:
        if erg is not None:
            raise ParameterError(f"{field}.erg", "this law has no feedback governor: give erg=None", erg)
        return None
    if erg is None:
        if erg0 is None:
            raise ParameterError(field, "the law has a feedback governor: pass an Ext with erg (from initial_ext), "
                                 "not a pair", None)
        return erg0
    if not (hasattr(erg, "w") and hasattr(erg, "y")):
        raise ParameterError(f"{field}.erg", "must be an ERGState(w, y) (from initial_ext)", erg)
    return type(erg)(arr(_finite(f"{field}.erg.w", erg.w, lead + (3,))), arr(_finite(f"{field}.erg.y", erg.y, lead + (4, 3))))


def _is_host(*xs) -> bool:
    return all(isinstance(x, (float, int, np.floating, np.integer)) or (isinstance(x, np.ndarray) and x.shape == ())
               for x in xs)


def project(ext: Ext, limits) -> Ext:
    """Anti-windup: u projected onto the thrust range; at a bound u̇ may not push further out.

    ``limits``: a ``tt.Limits``, a ThrustRange, or None (nothing to project: ``ext`` itself).
    Host floats give host floats; JAX arrays (traced or batched limits too) give JAX arrays.
    """
    if limits is None:
        return ext
    u, ud = ext.u, ext.u_dot
    if _is_host(u, ud):
        lo, hi = thrust_range(limits)
        u, ud = float(u), float(ud)
        if u >= hi:
            ud = min(ud, 0.0)
        elif u <= lo:
            ud = max(ud, 0.0)
        return ext._replace(u=min(max(u, lo), hi), u_dot=ud)
    lo, hi = (limits.thrust_min, limits.thrust_max) if hasattr(limits, "thrust_min") else limits
    at_max = u >= hi
    at_min = u <= lo
    ud = jnp.where(at_max, jnp.minimum(ud, 0.0), jnp.where(at_min, jnp.maximum(ud, 0.0), ud))
    return ext._replace(u=jnp.clip(u, lo, hi), u_dot=ud)


def _axpy_obs(obs, a, rate):
    if obs is None:
        return None
    return jax.tree.map(lambda x, r: x + a * r, obs, rate)


def apply_rate(ext: Ext, rate: ExtRate, a) -> Ext:
    """ext + a·rate, leaf by leaf (the observer's and the governor's too): the combination an integrator takes."""
    return Ext(ext.u + a * rate.u_dot, ext.u_dot + a * rate.u_ddot, _axpy_obs(ext.obs, a, rate.obs),
               _axpy_obs(ext.erg, a, rate.erg))


def advance_held(ext: Ext, u_ddot, obs_rate, h, *, hold: ThrustHold, limits=None) -> Held:
    """(u, u̇, obs) over one period h (s) with ü (N/s²) and the observer's rate held.

    u̇ evolves (u(s) = u + u̇ s + ½ü s²); ``obs_rate`` (the law's ``Command.ext_rate.obs``
    at the sample; None without an observer) is held, so obs advances by h·obs_rate.
    The end state is projected onto ``limits`` (a ``tt.Limits``, a ThrustRange, None).
    ``hold`` chooses the thrust the plant is given (see :class:`ThrustHold`); each option
    keeps the operations, in their order, of the caller it came from, so their numbers
    are unchanged to the last bit.
    """
    if not isinstance(hold, ThrustHold):
        raise ParameterError("hold", "must be a ThrustHold (RK4, MEAN or MIDPOINT)", hold)
    if ext.erg is not None:
        raise ParameterError("control_rate", ERG_HELD)
    u, ud, obs = ext[:3]
    if hold is ThrustHold.RK4:
        # the stages of simulate's RK4 step on (u, u̇, obs) with rate (u̇, ü, obs_rate)
        a = 0.5 * h
        ud2 = ud + a * u_ddot
        u2 = u + a * ud
        u3 = u + a * ud2
        ud3 = ud + a * u_ddot
        u4 = u + h * ud3
        ud4 = ud + h * u_ddot
        c = h / 6.0
        u_n = u + c * (ud + 2.0 * ud2 + 2.0 * ud3 + ud4)
        ud_n = ud + c * (u_ddot + 2.0 * u_ddot + 2.0 * u_ddot + u_ddot)
        obs_n = None if obs is None else jax.tree.map(
            lambda x, r: x + c * (r + 2.0 * r + 2.0 * r + r), obs, obs_rate)
        return Held((u, u2, u3, u4), None, project(Ext(u_n, ud_n, obs_n), limits))
    if hold is ThrustHold.MEAN:
        # the Basilisk module's operations
        thrust = u + 0.5 * h * ud + (h * h / 6.0) * u_ddot
        u_n, ud_n = u + h * ud + 0.5 * h * h * u_ddot, ud + h * u_ddot
    else:
        # the RotorPy adapter's operations
        thrust = u + 0.5 * h * ud + 0.125 * h * h * u_ddot
        u_n, ud_n = u + ud * h + 0.5 * u_ddot * h * h, ud + u_ddot * h
    obs_n = None if obs is None else jax.tree.map(lambda x, r: np.asarray(x) + h * np.asarray(r), obs, obs_rate) \
        if _is_host(u, ud) else _axpy_obs(obs, h, obs_rate)
    return Held(thrust, ud + 0.5 * h * u_ddot, project(Ext(u_n, ud_n, obs_n), limits))

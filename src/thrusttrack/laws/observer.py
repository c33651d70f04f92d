"""Disturbance observers: the unknown force δ (and optionally torque δ_ω) estimated
from the measured velocity (rate) and the applied thrust (torque). Goes beyond the paper.

Momentum observer (world frame, per axis)::

    d̂ = L ⊙ (m v − ξ),      ξ̇ = R e u + f(x) + d̂

so that, along the true dynamics m v̇ = R e u + f + δ,

    d/dt (m v − ξ) = δ − d̂   ⇒   ḋ̂ = L ⊙ (δ − d̂):

d̂ is δ passed through a first-order filter of bandwidth L (1/s); the estimation
error δ̃ = δ − d̂ obeys δ̃̇ = δ̇ − L ⊙ δ̃. Optionally, the same for the body torque::

    d̂_ω = L_ω ⊙ (J ω − ζ),   ζ̇ = Jω × ω + τ + f_ω + d̂_ω.

The law adds d̂ to the known force f (and d̂_ω to the known torque f_ω) and treats
it as constant in its derivatives along the known dynamics (its true rate L δ̃ is
part of the disturbance the Lyapunov argument sees): docs/robust.md, "Disturbance
estimation". The observer's state lives in ``Ext.obs``; its rate is returned in
``Command.ext_rate.obs`` and integrated by the simulator (or by an adapter over
its held step).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._pytree import pytree_dataclass
from .._validate import per_axis
from ..errors import ParameterError

__all__ = ["Observer", "ObserverState", "estimate", "rates", "initial_state"]


class ObserverState(NamedTuple):
    """xi : (3,) N·s, world (the momentum the model predicts); zeta : (3,) N·m·s, body,
    or None when the torque is not estimated."""

    xi: jax.Array
    zeta: object = None


@pytree_dataclass
class Observer:
    """A momentum observer of the unknown force (and optionally torque).

    Parameters
    ----------
    gain : float or (3,) > 0, 1/s
        L, the bandwidth of the force estimate per world axis. The estimate's time
        constant is 1/L; with a sampled controller of period h keep L·h < 1
        (the discrete observer pole 1 − L·h must stay in (0, 1)).
    torque_gain : None, or float or (3,) > 0, 1/s
        L_ω, the bandwidth of the body-torque estimate; None: no torque estimate.
    torque_max : None, or float or (3,) > 0, N·m
        The actuators' torque bound per body axis, as the flight software knows it. The
        torque observer must integrate the torque the actuators *deliver*: with a bound,
        ζ̇ uses clip(τ, ±τ_max) instead of the law's τ. Without it, while the torque
        saturates the deficit τ − clip(τ) is read as a disturbance torque (and the law,
        adding d̂_ω to f_ω, asks for even more torque). Set it whenever the plant limits
        the torque and the torque is estimated.
    """

    gain: object = 5.0
    torque_gain: object = None
    torque_max: object = None

    def __post_init__(self):
        object.__setattr__(self, "gain", jnp.asarray(per_axis("Observer.gain", self.gain, positive=True)))
        if self.torque_gain is not None:
            object.__setattr__(self, "torque_gain",
                               jnp.asarray(per_axis("Observer.torque_gain", self.torque_gain, positive=True)))
        if self.torque_max is not None:
            if self.torque_gain is None:
                raise ParameterError("Observer.torque_max", "only with a torque estimate (set torque_gain)",
                                     self.torque_max)
            object.__setattr__(self, "torque_max",
                               jnp.asarray(per_axis("Observer.torque_max", self.torque_max, positive=True)))

    @property
    def estimate_torque(self) -> bool:
        return self.torque_gain is not None


def check_observer(field: str, observer) -> None:
    if observer is not None and not isinstance(observer, Observer):
        raise ParameterError(field, "must be a tt.Observer(gain=...) or None", observer)


def initial_state(observer: Observer, mass, inertia, v, w) -> ObserverState:
    """ξ = m v, ζ = J ω: the estimates start at zero."""
    xi = jnp.asarray(mass) * jnp.asarray(v)
    zeta = jnp.asarray(inertia) @ jnp.asarray(w) if observer.estimate_torque else None
    return ObserverState(xi, zeta)


def estimate(observer: Observer, mass, inertia, v, w, obs: ObserverState):
    """(d̂ (3,) N world, d̂_ω (3,) N·m body; zeros when the torque is not estimated)."""
    d = observer.gain * (mass * v - obs.xi)
    if observer.estimate_torque:
        dw = observer.torque_gain * (inertia @ w - obs.zeta)
    else:
        dw = jnp.zeros(3, dtype=d.dtype)
    return d, dw


def rates(observer: Observer, inertia, w, g, f, d_hat, torque, f_w, dw_hat) -> ObserverState:
    """(ξ̇, ζ̇) for the thrust force g = Reu, known force f, known torque f_ω and the
    torque τ the law commands (N, N·m); with ``torque_max``, the delivered clip(τ, ±τ_max)."""
    xi_dot = g + f + d_hat
    if observer.estimate_torque:
        if observer.torque_max is not None:
            torque = jnp.clip(torque, -observer.torque_max, observer.torque_max)
        zeta_dot = jnp.cross(inertia @ w, w) + torque + f_w + dw_hat
    else:
        zeta_dot = None
    return ObserverState(xi_dot, zeta_dot)

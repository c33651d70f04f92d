"""``Backstepping``: builds and validates the law's parameters, evaluates on the host."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .._pytree import replace
from .._validate import finite_array, finite_scalar, require_float64
from ..body import RigidBody, validate_state
from ..errors import ParameterError
from ..forces import check_forces
from . import observer as _obs
from .backstepping import desired_force, law
from ..backend import Backend
from .evaluation import Evaluation, evaluate
from .extension import Ext, coerce_ext, start_ext
from .matrices import gain_matrix, lyapunov_P
from .params import Heading, LawParams, Redesign

__all__ = ["Backstepping", "Evaluation", "Guarantee", "default_heading_axis"]


@dataclasses.dataclass(frozen=True)
class Guarantee:
    """What the robust law guarantees when η_i ≥ ρ (and η3 ≥ ρ_ω), for u ∈ (0, u_max].

    V̇2 ≤ −α V2 + Δ, so V2(t) ≤ V2(0) e^(−αt) + (Δ/α)(1 − e^(−αt)): uniformly
    ultimately bounded, with ultimate level Δ/α and ‖z0‖ ≤ √(2Δ/(α λ_min(P))).

    alpha : 1/s, min(λ_min(Q)/λ_max(P), 2k1, 2k2) (so that W ≥ αV2)
    Delta : 0.3003 (η0ε0 + η1ε1 + η2ε2 + u_max η3ε3), with the η's at their constant values
    """

    alpha: float
    Delta: float
    V_ultimate: float
    z0_ultimate: float

    def V_bound(self, t, V0):
        t = np.asarray(t)
        return V0 * np.exp(-self.alpha * t) + self.V_ultimate * (1.0 - np.exp(-self.alpha * t))

    def __str__(self) -> str:
        return (f"alpha = {self.alpha:.4g} 1/s, Delta = {self.Delta:.4g}, ultimate V2 ≤ Delta/alpha = {self.V_ultimate:.4g}, "
                f"‖z0‖ ≤ {self.z0_ultimate:.4g}")


C_NEPS = 0.300283  # max over s ≥ 0 of s − s²/√(s² + 1) (docs/derivation.md)


def default_heading_axis(e) -> np.ndarray:
    """The body axis (x, then y, then z) least aligned with e, made ⟂ e and unit."""
    e = np.asarray(e, dtype=float)
    eye = np.eye(3)
    i = int(np.argmin(np.abs(eye @ e) + 1e-9 * np.arange(3)))
    b = eye[i] - (eye[i] @ e) * e
    return b / np.linalg.norm(b)


def heading_axis_for(e, heading_axis=None) -> np.ndarray:
    """The body heading axis: the given one made ⟂ e and unit, or the default."""
    if heading_axis is None:
        return default_heading_axis(e)
    b = finite_array("heading_axis", heading_axis, (3,))
    b = b - (b @ e) * e
    if not np.linalg.norm(b) > 1e-6:
        raise ParameterError("heading_axis", "must not be parallel to the thrust axis", heading_axis)
    return b / np.linalg.norm(b)


# The constructor's keyword arguments (what ``with_params`` may change besides body and trajectory).
_ARGS = ("forces", "torques", "kp", "kd", "k1", "k2", "Q", "redesign", "heading", "rate_damping", "heading_axis",
         "u_floor", "observer")


class Backstepping:
    """The backstepping tracking law of §III, and with ``redesign`` the robust law of §IV.

    Parameters
    ----------
    body : RigidBody
    trajectory : a thrusttrack trajectory (``reference(t)``)
    forces : list of known forces f(p, v) (world, N); none means f = 0
    torques : list of known torques f_ω(s) (body, N·m)
    kp, kd : float or (3,) > 0, N/m and N·s/m; K = [diag(kp) | diag(kd)]
    k1, k2 : float > 0, 1/s
    Q : (6, 6) or (6,) SPD, default I; P solves P(A − BK) + (A − BK)ᵀP = −Q
    redesign : Redesign or None
    heading : Heading or None (None: the rate about e is damped at ``rate_damping``)
    rate_damping : float ≥ 0, 1/s
    heading_axis : (3,) body axis whose direction the heading law steers (⟂ e after
        projection); default: the body axis least aligned with e
    u_floor : float > 0, N; the law divides by max(|u|, u_floor)
    observer : tt.Observer or None; its disturbance estimate d̂ joins the known force
        (docs/robust.md, "Disturbance estimation"); its state is ``Ext.obs``

    The law is the pure :func:`~thrusttrack.laws.backstepping.law` (``self.law``), its
    desired force ``self.desired_force(params, ref, state)``; the parameters are
    ``self.params`` (a LawParams pytree).
    """

    law = staticmethod(law)
    desired_force = staticmethod(desired_force)

    def __init__(self, body: RigidBody, trajectory, *, forces=None, torques=None,
                 kp, kd, k1, k2, Q=None, redesign: Redesign | None = None,
                 heading: Heading | None = None, rate_damping=2.0, heading_axis=None,
                 u_floor=1e-9, observer=None):
        require_float64("Backstepping")
        if not isinstance(body, RigidBody):
            raise ParameterError("body", "must be a tt.RigidBody", body)
        if not hasattr(trajectory, "reference"):
            raise ParameterError("trajectory", "must be a thrusttrack trajectory (with reference(t))", trajectory)
        forces = check_forces("forces", forces)
        torques = check_forces("torques", torques)
        k1 = finite_scalar("k1", k1, positive=True)
        k2 = finite_scalar("k2", k2, positive=True)
        rate_damping = finite_scalar("rate_damping", rate_damping, nonneg=True)
        u_floor = finite_scalar("u_floor", u_floor, positive=True)
        if redesign is not None and not isinstance(redesign, Redesign):
            raise ParameterError("redesign", "must be a tt.Redesign(eta=..., eps=...) or None", redesign)
        if heading is not None and not isinstance(heading, Heading):
            raise ParameterError("heading", "must be a tt.Heading(kphi=..., ks=...) or None", heading)
        _obs.check_observer("observer", observer)
        self._args = dict(forces=forces, torques=torques, kp=kp, kd=kd, k1=k1, k2=k2, Q=Q, redesign=redesign,
                          heading=heading, rate_damping=rate_damping, heading_axis=heading_axis, u_floor=u_floor,
                          observer=observer)
        m = float(body.mass)
        K = gain_matrix(kp, kd)
        P, Qm = lyapunov_P(K, m, Q)
        e = np.asarray(body.thrust_axis)
        b = heading_axis_for(e, heading_axis)
        closed = all(getattr(f, "constant", False) for f in forces) and redesign is None
        self.body = body
        self.trajectory = trajectory
        self.forces = forces
        self.torques = torques
        self.params = LawParams(
            mass=jnp.asarray(m), inertia=body.inertia, inertia_inv=jnp.asarray(np.linalg.inv(np.asarray(body.inertia))),
            e=jnp.asarray(e), b=jnp.asarray(b), K=jnp.asarray(K), P=jnp.asarray(P), Q=jnp.asarray(Qm),
            k1=jnp.asarray(k1), k2=jnp.asarray(k2), forces=forces, torques=torques,
            redesign=redesign, heading=heading, rate_damping=jnp.asarray(rate_damping),
            u_floor=jnp.asarray(u_floor), observer=observer, closed_form=closed,
        )

    def with_params(self, *, closed_form: bool | None = None, general_ad: bool | None = None,
                    **changes) -> "Backstepping":
        """A new controller with some constructor arguments changed, built (validated and
        derived: P, the closed-form flag, ...) exactly as the constructor builds it.

        ``changes`` : any of ``body``, ``trajectory`` and the constructor's keyword
        arguments (``kp``, ``redesign``, ``observer``, ...).
        ``closed_form``, ``general_ad`` : choose the law's derivation path, for comparisons
        and tests (None: as derived). ``closed_form=False`` takes the general path (exact
        for every model); ``closed_form=True`` forces the closed form, which ignores ∂ₓf
        and is the law only for constant known forces, and is refused with a redesign
        (whose terms the closed form does not have). ``general_ad=True`` takes the general
        path's AD reference (slow; docs/derivation.md §6.2).
        """
        allowed = ("body", "trajectory") + _ARGS
        for k in changes:
            if k not in allowed:
                raise ParameterError(f"with_params({k}=...)", "is not a constructor argument; allowed: "
                                     + ", ".join(allowed + ("closed_form", "general_ad")))
        args = {**self._args, **{k: v for k, v in changes.items() if k in _ARGS}}
        new = Backstepping(changes.get("body", self.body), changes.get("trajectory", self.trajectory), **args)
        path = {}
        if closed_form is not None:
            if not isinstance(closed_form, bool):
                raise ParameterError("closed_form", "must be True, False or None", closed_form)
            if closed_form and new.params.redesign is not None:
                raise ParameterError("closed_form", "the closed form has no redesign terms: it cannot be forced "
                                     "on a law with a redesign", closed_form)
            path["closed_form"] = closed_form
        if general_ad is not None:
            if not isinstance(general_ad, bool):
                raise ParameterError("general_ad", "must be True, False or None", general_ad)
            path["general_ad"] = general_ad
        if path:
            new.params = replace(new.params, **path)
        return new

    def initial_ext(self, t, state) -> Ext:
        """(u, u̇) = ((Re)ᵀ g_d, 0) at (t, state); with an observer, obs with d̂ = 0."""
        state = validate_state(state)
        return start_ext(desired_force, self.params, self.trajectory, jnp.asarray(finite_scalar("t", t)), state)

    def evaluate(self, t, state, ext, disturbance=None, *, backend=Backend.AUTO) -> Evaluation:
        """Evaluate the law at (t, state, (u, u̇) or Ext); ``disturbance`` = (δ, δ_ω) for the
        residuals. Inputs checked in NumPy, one compiled call (laws/evaluation.py).
        ``backend``: tt.Backend (AUTO: the generated C when it can be built, else JAX
        with a BackendWarning; JAX: XLA; C: the C or an error)."""
        return evaluate(self, t, state, ext, disturbance, backend=backend)

    def disturbance_estimate(self, state, ext):
        """(d̂ (3,) N world, d̂_ω (3,) N·m body) of the observer at (state, ext)."""
        if self.params.observer is None:
            raise ParameterError("observer", "this law has no observer (Backstepping(..., observer=tt.Observer(...)))")
        state = validate_state(state)
        d, dw = _obs.estimate(self.params.observer, self.params.mass, self.params.inertia, state.v, state.w,
                              coerce_ext(ext, self.params, field="ext").obs)
        return np.asarray(d), np.asarray(dw)

    def guarantee(self, u_max: float | None = None) -> Guarantee:
        """α, Δ and the ultimate bound of the robust law (constant η's; u_max in N for η3)."""
        P, Q = np.asarray(self.params.P), np.asarray(self.params.Q)
        k1, k2 = float(self.params.k1), float(self.params.k2)
        alpha = min(np.linalg.eigvalsh(Q)[0] / np.linalg.eigvalsh(P)[-1], 2 * k1, 2 * k2)
        rd = self.params.redesign
        if rd is None:
            Delta = 0.0
        else:
            if any(f is not None for f in rd.eta_fns):
                raise ParameterError("redesign.eta", "guarantee() needs constant η's; evaluate your η(x) bounds and pass constants")
            eta, eps = np.asarray(rd.eta), np.asarray(rd.eps)
            if eta[3] > 0 and u_max is None:
                raise ParameterError("u_max", "is needed when η3 > 0 (the torque-level residual scales with u)")
            um = 0.0 if u_max is None else finite_scalar("u_max", u_max, positive=True)
            Delta = C_NEPS * (eta[0] * eps[0] + eta[1] * eps[1] + eta[2] * eps[2] + um * eta[3] * eps[3])
        Vu = Delta / alpha
        return Guarantee(alpha=float(alpha), Delta=float(Delta), V_ultimate=float(Vu),
                         z0_ultimate=float(np.sqrt(2 * Vu / np.linalg.eigvalsh(P)[0])))

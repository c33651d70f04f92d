"""The feedback governor (explicit reference governor, Nicotra & Garone 2018) of the guaranteed
mode, for a vehicle with a known force f ≠ 0 (gravity) and a desired path that may jump
(docs/bounded.md §11).

The applied reference p_a is the output of the chain of four integrators of §2, now driven
toward a moving target w (the ERG's "applied reference" in its own vocabulary):

    p_a⁽⁴⁾ = −(σ⁴(p_a − w) + 4σ³ṗ_a + 6σ²p̈_a + 4σp_a⁽³⁾),
    ẇ = v_max · [Δ / Γ_c(V2)]₊ · ρ(p_d − w),   ρ(d) = d / max(‖d‖, η),

with the chain's state x = (p_a − w, ṗ_a, p̈_a, p_a⁽³⁾) per axis, its Lyapunov function
V_c = Σ_axes xᵢᵀP_c xᵢ (A_cᵀP_c + P_cA_c = −I), and the dynamic safety margin

    Δ = Γ_c(V2) − V_c,   Γ_c(V2) = the largest Γ such that the command bound of §3.2 at level V2,
    with ‖m p̈_a − f‖ ≥ ‖f‖ − m a√Γ, ‖p_a⁽³⁾‖ ≤ j√Γ, ‖p_a⁽⁴⁾‖ ≤ s√Γ (the maxima of those linear maps of
    x on {V_c ≤ Γ}), is within the limits (and the thrust's upper bound at ‖f‖ + m a√Γ).

The law receives p_a … p_a⁽⁴⁾ exactly (the governor's state and its rate), so V̇2 = −W holds
against p_a as for the open-loop governor, whatever w does. Proved (nominal model): the set
{V_c ≤ Γ_c(V2(t))} is invariant (on its boundary Δ = 0, so ẇ = 0 and V̇_c = −‖x‖² < 0, while
Γ_c(V2(t)) does not decrease because V2 does not increase), hence the commands are within the
limits for all t ≥ t0. p_d enters only through ρ (bounded), so a jump of p_d moves nothing
discontinuously. Everything here is a pure JAX function of (t, state, ext, ξ, params).
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass, replace as _replace
from .._validate import finite_scalar
from ..errors import ParameterError
from ..forces import total_force
from ..plant import Limits, plant_derivative
from .. import so3
from ..trajectories.base import Reference
from .backstepping import law
from .certificate import bound_constants, check_scope, command_bound, decay_rate, error_maps
from .extension import Ext
from .erg_robust import robust_table, robust_threshold
from .uncertainty import Uncertainty

__all__ = ["ChainMaps", "chain_maps", "ERGParams", "erg_params", "governed", "ERGState", "erg_start", "threshold",
           "margin", "applied", "erg_rate", "fly", "erg_records"]


class ChainMaps(NamedTuple):
    """P_c (4×4), the chain's gains k (4,), and a, j, s: the ellipsoid norms of p̈, p⁽³⁾, p⁽⁴⁾ on {V_c ≤ 1}."""

    P: np.ndarray
    k: np.ndarray
    a: float
    j: float
    s: float


def chain_maps(sigma: float) -> ChainMaps:
    """The chain x⃛⃛ = −(σ⁴x + 4σ³ẋ + 6σ²ẍ + 4σx⃛) per axis: P_c from A_cᵀP_c + P_cA_c = −I."""
    s = float(sigma)
    k = np.array([s ** 4, 4 * s ** 3, 6 * s ** 2, 4 * s])
    A = np.zeros((4, 4))
    A[0, 1] = A[1, 2] = A[2, 3] = 1.0
    A[3] = -k
    # vec(AᵀP + PA) = (I⊗Aᵀ + Aᵀ⊗I) vec(P)
    M = np.kron(np.eye(4), A.T) + np.kron(A.T, np.eye(4))
    P = np.linalg.solve(M, -np.eye(4).reshape(16)).reshape(4, 4)
    P = 0.5 * (P + P.T)
    w, U = np.linalg.eigh(P)
    Pmh = U @ np.diag(w ** -0.5) @ U.T
    n = lambda row: float(np.linalg.norm(row @ Pmh))  # noqa: E731
    return ChainMaps(P, k, n(np.eye(4)[2]), n(np.eye(4)[3]), n(-k))


@pytree_dataclass(meta=("uncertainty",))
class ERGParams:
    """The feedback governor's numbers: sigma (1/s, the chain), v_max (m/s, the target's top
    speed), eta (m, the navigation field's smoothing radius), spin (rad/s, the |e·ω| bound the
    command bound is applied with), limits, the law's / chain's constants, the known force f;
    with a declared ``uncertainty`` (robust threshold, docs/bounded.md §11.2) ``table`` = (levels
    ℓ_d = ℓ_0 < … < ℓ_K, values Γ̃(ℓ_i)), the threshold's nodes, else None (the nominal Γ_c(V2)).
    A JAX pytree (every number a leaf): a law with it compiles once per structure."""

    sigma: object
    v_max: object
    eta: object
    spin: object
    limits: Limits
    k: object          # certificate.BoundConstants
    chain: ChainMaps
    f: object          # the known force (N), constant
    table: object = None
    uncertainty: object = None

    def start(self, params, state):
        """(u0, ξ0) of :func:`erg_start` with u0 = −(Re)·f (the thrust along the body axis that holds
        the known force), clipped to the thrust limits: pure JAX (the controller's start)."""
        u0 = jnp.clip(-(state.R @ params.e) @ jnp.asarray(self.f), self.limits.thrust_min, self.limits.thrust_max)
        return u0, _start(params, self, state, u0)

    def applied(self, xi, heading_jet) -> Reference:
        return applied(self, xi, heading_jet)

    def rate(self, xi, p_d, V2):
        return erg_rate(self, xi, p_d, V2)


def erg_params(controller, limits: Limits, *, sigma=1.3, v_max=1.0, eta=0.05, spin=0.0, uncertainty=None) -> ERGParams:
    """Validated :class:`ERGParams` (ParameterError naming ``ERG.sigma``, ``ERG.v_max``, ``ERG.eta``,
    ``ERG.spin``, ``ERG.limits``, ``ERG.uncertainty``, ``controller.forces``). With ``uncertainty``
    (a tt.Uncertainty) the threshold is the robust one of docs/bounded.md §11.2 (:func:`robust_table`);
    ParameterError ``ERG.uncertainty`` when no V2 budget keeps both the command bound and the
    invariance (the reason names the closest ratio)."""
    if not isinstance(limits, Limits):
        raise ParameterError("ERG.limits", "must be a tt.Limits", limits)
    check_scope(controller)
    sigma = finite_scalar("ERG.sigma", sigma, positive=True)
    v_max = finite_scalar("ERG.v_max", v_max, positive=True)
    eta = finite_scalar("ERG.eta", eta, positive=True)
    spin = finite_scalar("ERG.spin", spin, nonneg=True)
    if uncertainty is not None and not isinstance(uncertainty, Uncertainty):
        raise ParameterError("ERG.uncertainty", "must be a tt.Uncertainty or None", uncertainty)
    p = controller.params
    f = np.asarray(total_force(p.forces, jnp.zeros(3), jnp.zeros(3), p.mass))
    if not np.linalg.norm(f) > 0:
        raise ParameterError("controller.forces", "the feedback governor needs a known force f ≠ 0 (gravity): at rest "
                             "its chain gives ‖m p̈_a − f‖ = ‖f‖, which must be a positive thrust", f.tolist())
    ep = ERGParams(sigma, v_max, eta, spin, limits, bound_constants(p, error_maps(p)), chain_maps(sigma), f)
    if uncertainty is None or uncertainty.nominal:
        return ep
    return _replace(ep, table=robust_table(p, ep, uncertainty), uncertainty=uncertainty)


def governed(controller, ep: ERGParams):
    """A copy of ``controller`` whose law tracks the feedback governor's applied reference
    (``params.erg = ep``): its trajectory is then the desired path p_d, its extension state
    carries ξ (``Ext.erg``, started by ``initial_ext``), and ``simulate``/``simulate_batch``
    integrate ξ with the vehicle (docs/bounded.md §11). ``with_params`` builds a controller
    without the governor (apply ``governed`` again)."""
    if not isinstance(ep, ERGParams):
        raise ParameterError("erg", "must be an ERGParams (erg.erg_params(...))", ep)
    check_scope(controller)
    if getattr(controller.params, "observer", None) is not None:
        raise ParameterError("controller.observer", "the feedback governor's proof is for the law without an "
                             "observer (docs/bounded.md §11)", None)
    new = copy.copy(controller)
    new.params = _replace(controller.params, erg=ep)
    return new


class ERGState(NamedTuple):
    """ξ: the target w (3,) m and the applied reference's jet y (4, 3): p_a, ṗ_a, p̈_a, p_a⁽³⁾."""

    w: jax.Array
    y: jax.Array


def _start(params, ep, state, u0):
    R, w = state.R, state.w
    e, m = params.e, params.mass
    f = jnp.asarray(ep.f)
    y = jnp.stack([state.p, state.v, (R @ e * u0 + f) / m, R @ jnp.cross(w, e) * u0 / m])
    P = jnp.asarray(ep.chain.P)
    x1 = -(P[0, 1:] @ y[1:]) / P[0, 0]
    return ERGState(y[0] - x1, y)


def erg_start(controller, ep: ERGParams, state, u0) -> ERGState:
    """ξ0: the jet of p_a on the vehicle (z0 = z1 = z2 = 0 with Ext(u0, 0), as §2), and w0 the
    target that minimises V_c at that jet (x₁ = −P₁₁⁻¹ P₁,₂:₄ x₂:₄ per axis)."""
    st = type(state)(*(jnp.asarray(np.asarray(x, dtype=float)) for x in state))
    return _start(controller.params, ep, st, jnp.asarray(float(u0)))


def _chain_x(xi: ERGState):
    return jnp.concatenate([(xi.y[0] - xi.w)[None], xi.y[1:]])       # (4, 3)


def threshold(ep: ERGParams, V2, iterations: int = 48):
    """Γ_c(V2) (pure JAX, bisection on √Γ): 0 when even Γ = 0 is not within the limits. With a
    declared uncertainty, the robust threshold Γ̃(max(V2, ℓ_d)) of the table (§11.2)."""
    if ep.table is not None:
        return robust_threshold(ep.table, V2)
    k, c, lim = ep.k, ep.chain, ep.limits
    F = jnp.linalg.norm(jnp.asarray(ep.f))
    tm = jnp.asarray(lim.torque_max)

    def ok(r):
        lo = command_bound(k, F - k.m * c.a * r, c.j * r, c.s * r, ep.spin, V2, xp=jnp)
        hi = command_bound(k, F + k.m * c.a * r, c.j * r, c.s * r, ep.spin, V2, xp=jnp)
        return jnp.all(lo.torque <= tm) & (lo.thrust_lo >= lim.thrust_min) & (hi.thrust_hi <= lim.thrust_max)

    def step(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        good = ok(mid)
        return jnp.where(good, mid, lo), jnp.where(good, hi, mid)

    lo, _ = jax.lax.fori_loop(0, iterations, step, (jnp.asarray(0.0), jnp.asarray(F / (k.m * c.a))))
    return jnp.where(ok(0.0), lo * lo, 0.0)


def margin(ep: ERGParams, xi: ERGState, V2):
    """(Δ, Γ_c(V2), V_c): the dynamic safety margin Γ_c(V2) − V_c."""
    x = _chain_x(xi)
    Vc = jnp.sum(x * (jnp.asarray(ep.chain.P) @ x))
    G = threshold(ep, V2)
    return G - Vc, G, Vc


def applied(ep: ERGParams, xi: ERGState, heading_jet) -> Reference:
    """The law's reference: p_a … p_a⁽⁴⁾ (p_a⁽⁴⁾ from the chain toward w), the given heading jet."""
    x = _chain_x(xi)
    snap = -(jnp.asarray(ep.chain.k) @ x)
    return Reference(jnp.concatenate([xi.y, snap[None]]), heading_jet)


def erg_rate(ep: ERGParams, xi: ERGState, p_d, V2) -> ERGState:
    """ξ̇: ẏ = (ṗ_a, p̈_a, p_a⁽³⁾, p_a⁽⁴⁾), ẇ = v_max [Δ/Γ_c]₊ ρ(p_d − w)."""
    x = _chain_x(xi)
    snap = -(jnp.asarray(ep.chain.k) @ x)
    D, G, _ = margin(ep, xi, V2)
    d = p_d - xi.w
    rho = d / jnp.maximum(jnp.linalg.norm(d), ep.eta)
    scale = jnp.where(G > 0, jnp.clip(D / jnp.where(G > 0, G, 1.0), 0.0, 1.0), 0.0)
    return ERGState(ep.v_max * scale * rho, jnp.concatenate([xi.y[1:], snap[None]]))


def fly(controller, ep: ERGParams, plant, state0, ext0: Ext, xi0: ERGState, desired, *, t0, t_final, dt):
    """A fixed-step RK4 closed loop (vehicle, thrust state, governor state), the law evaluated at every
    stage (continuous-time law): returns (t, V2, V_c, Γ_c, Δ, torque_cmd, u, p, w) arrays per step.
    ``desired`` gives p_d(t) (``derivatives(t)[0]``); ``plant`` the true vehicle (its disturbance)."""
    params = _replace(controller.params, erg=None)   # the loop below is the governor's (not the law's own)
    hj = lambda t: controller.trajectory.heading.derivatives(t)  # noqa: E731

    def rates(t, X):
        s, ext, xi = X
        ref = applied(ep, xi, hj(t))
        cmd, diag = law(params, s, ext, ref)
        ds = plant_derivative(plant, t, s, ext.u, cmd.torque)
        dxi = erg_rate(ep, xi, desired.derivatives(t)[0], diag.V)
        return (ds, Ext(ext.u_dot, cmd.ext_rate.u_ddot), dxi), (cmd, diag)

    def axpy(a, dX, X):
        return jax.tree_util.tree_map(lambda x, d: x + a * d, X, dX)

    def step(X, t):
        k1, (cmd, diag) = rates(t, X)
        k2, _ = rates(t + dt / 2, axpy(dt / 2, k1, X))
        k3, _ = rates(t + dt / 2, axpy(dt / 2, k2, X))
        k4, _ = rates(t + dt, axpy(dt, k3, X))
        Xn = jax.tree_util.tree_map(lambda x, a, b, c, d: x + dt / 6 * (a + 2 * b + 2 * c + d), X, k1, k2, k3, k4)
        s = Xn[0]
        Xn = (s._replace(R=so3.project(s.R)), Xn[1], Xn[2])
        D, G, Vc = margin(ep, X[2], diag.V)
        return Xn, (t, diag.V, Vc, G, D, cmd.torque, X[1].u, X[0].p, X[2].w)

    n = int(round((t_final - t0) / dt))
    ts = t0 + dt * jnp.arange(n)
    X0 = (state0, Ext(jnp.asarray(ext0.u), jnp.asarray(ext0.u_dot)), xi0)
    _, out = jax.lax.scan(step, X0, ts)
    return tuple(np.asarray(o) for o in out)


@jax.jit
def _margins(ep, V2, w, y):
    return jax.vmap(lambda v, w1, y1: margin(ep, ERGState(w1, y1), v))(V2, w, y)


def erg_records(ep: ERGParams, V2, xi) -> dict:
    """The governor's columns of a run's records (host arrays, leading axes kept): ``erg_margin`` Δ,
    ``erg_threshold`` Γ_c (or the robust Γ̃), ``erg_Vc`` V_c, ``erg_w`` the target w and ``p_a`` the
    applied reference, from the recorded V2 and ξ (``recs["erg"]``)."""
    V2 = jnp.asarray(V2)
    xi = ERGState(jnp.asarray(xi[0]), jnp.asarray(xi[1]))
    lead = V2.shape
    flat = _margins(ep, V2.reshape(-1), xi.w.reshape((-1, 3)), xi.y.reshape((-1, 4, 3)))
    D, G, Vc = (np.asarray(x).reshape(lead) for x in flat)
    return dict(erg_margin=D, erg_threshold=G, erg_Vc=Vc, erg_w=np.asarray(xi.w), p_a=np.asarray(xi.y[..., 0, :]))

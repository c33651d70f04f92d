"""The certificate of the guaranteed mode: a level set of V2 on which the law's own,
unclipped commands are within the actuator bounds (docs/bounded.md §3).

One concept: the certified level set and the claim built on it (the command bound, the
sampled reference region, and — with ``sample_period`` — the sample-and-hold margin of
:mod:`thrusttrack.laws.hold`, or — with ``uncertainty`` — the declared plant set of
:mod:`thrusttrack.laws.uncertainty` (docs/bounded.md §3.5), folded into the same level).

Notation: ζ = (z0, z1, z2) ∈ ℝ¹², V2 = ½ ζᵀHζ with H = blkdiag(P, I, I). For a linear map
L, max{‖Lζ‖ : V2 ≤ Γ} = √(2Γ)·‖L H^{-1/2}‖₂ exactly. With the applied reference's
G = ‖m p̈_a − f‖ ∈ [G_lo, G_hi], ‖p_a⁽³⁾‖ ≤ j, ‖p_a⁽⁴⁾‖ ≤ s and the spin |e·ω| ≤ Ω, every
quantity of the law is a reference term plus a linear map of ζ:

    g − (m p̈_a − f) = L1 ζ,  ġ − m p_a⁽³⁾ = La ζ,  b_d − m p_a⁽⁴⁾ = Lb ζ,

hence, with ρ = √(2Γ):  u ∈ [G_lo − ρ‖L1‖, G_hi + ρ‖L1‖] (u > 0 by continuity),
‖ġ‖ ≤ D := m j + ρ‖La‖,  ‖b_d‖ ≤ B := m s + ρ‖Lb‖,  ‖ω × e‖ ≤ D/u,
‖ω̇⊥‖ ≤ B/u + Ω D/u + D²/u²,  and per axis

    |τ_i| ≤ ‖Π⊥J_i‖ ‖ω̇⊥‖ + |(Je)_i| k_r Ω + ½(λmax(J) − λmin(J)) (Ω² + D²/u²).

Proved: every inequality above (triangle inequalities, the ellipsoid maximum, and
2|u̇|‖ω⊥‖u ≤ u̇² + ‖ω⊥‖²u² = ‖ġ‖²), the invariance of {V2 ≤ Γ} (V̇2 = −W ≤ 0 while the
commands are unclipped: a first-exit argument), |e·ω| non-increasing (e·ω̇ = −k_r e·ω),
and the convergence. The bound is applied at each time to the applied reference's values at that time.
Proved for all t ≥ t0 (docs/bounded.md §10, :mod:`thrusttrack.laws.horizon`): that the applied
reference stays in the certified region, between the grid's samples (a bound on ‖p⁽⁵⁾‖ per
interval), at its jumps (charged to V2) and after the horizon (a constant or periodic tail);
sampled only (:class:`ReferenceBounds`) for a reference type that gives no such bound.

Scope (checked): the closed-form law (constant known force, no redesign, no observer),
rate damping about e (no heading control), no known torque, plant = model (or, with
``uncertainty``, every plant of the declared set), continuous time.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import finite_scalar
from ..body import check_state
from ..errors import ParameterError
from ..forces import total_force
from ..plant import Limits
from ..trajectories.base import Trajectory, taylor_derivatives
from .extension import coerce_ext
from . import horizon as _horizon
from .hold import hold_maps, hold_terms, window_max, window_min
from .uncertainty import Uncertainty, accel_constants, uncertainty_terms
from .params import LawParams
from .bisect import largest_true

__all__ = ["ErrorMaps", "ReferenceBounds", "sampling", "CommandBound", "Certificate", "Coverage", "certify", "error_maps",
           "command_bound", "levels", "within", "BoundConstants", "bound_constants",
           "largest_sample_period", "reference_intervals", "interval_levels", "jump_growth", "YAW_SCOPE",
           "largest_uncertainty", "decay_rate", "check_scope"]


@dataclasses.dataclass(frozen=True)
class ErrorMaps:
    """The linear maps of ζ = (z0, z1, z2) (3×12 each) and H^{-1/2} norms (see the module doc)."""

    L1: np.ndarray
    La: np.ndarray
    Lb: np.ndarray
    H: np.ndarray
    n1: float
    na: float
    nb: float


def error_maps(params) -> ErrorMaps:
    """L1, La, Lb of the closed-form law (docs/derivation.md §3–4) and their ellipsoid norms."""
    m, K, P = float(params.mass), np.asarray(params.K), np.asarray(params.P)
    k1, k2 = float(params.k1), float(params.k2)
    Z0 = np.hstack([np.eye(6), np.zeros((6, 6))])
    Z1 = np.hstack([np.zeros((3, 6)), np.eye(3), np.zeros((3, 3))])
    Z2 = np.hstack([np.zeros((3, 9)), np.eye(3)])
    L1 = Z1 - K @ Z0                                  # g − G
    D0 = np.vstack([Z0[3:], L1 / m])                  # ż0
    w0 = (P @ Z0)[3:] / m                             # BᵀP z0
    La = -K @ D0 - w0 - k1 * Z1 + Z2                  # ġ − m p⁽³⁾  (= a_d + z2 − m p⁽³⁾)
    DD0 = np.vstack([L1 / m, La / m])                 # z̈0
    Z1d = La + K @ D0                                 # ż1 = ġ − ġ_d
    Lb = -K @ DD0 - (P @ D0)[3:] / m - k1 * Z1d - Z1 - k2 * Z2   # b_d − m p⁽⁴⁾
    H = np.zeros((12, 12))
    H[:6, :6] = P
    H[6:, 6:] = np.eye(6)
    w, U = np.linalg.eigh(H)
    Hmh = U @ np.diag(w ** -0.5) @ U.T
    n = [float(np.linalg.norm(L @ Hmh, 2)) for L in (L1, La, Lb)]
    return ErrorMaps(L1, La, Lb, H, *n)


@dataclasses.dataclass(frozen=True)
class ReferenceBounds:
    """An applied reference's derivatives, SAMPLED on a time grid.

    ts : (N,) s; G : (N,) N, ‖m p̈_a − f‖; jerk : (N,) m/s³, ‖p_a⁽³⁾‖; snap : (N,) m/s⁴, ‖p_a⁽⁴⁾‖.
    """

    ts: np.ndarray
    G: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    snap5: np.ndarray | None = None   # (N,) m/s⁵, ‖p_a⁽⁵⁾‖ (only for the sample-and-hold margin)

    @property
    def extremes(self) -> dict:
        return dict(G_min=float(self.G.min()), G_max=float(self.G.max()), jerk_max=float(self.jerk.max()),
                    snap_max=float(self.snap.max()))

    @staticmethod
    def of(reference, params, *, t0=0.0, horizon=None, points=8192, fifth=False) -> "ReferenceBounds":
        """Sample ``reference`` on ``points`` times over [t0, t0 + horizon] (default horizon:
        25/σ + 60 s for a GovernedReference, else 120 s); ``fifth``: also ‖p_a⁽⁵⁾‖."""
        t0, horizon, points = sampling(reference, t0, horizon, points)
        ts = t0 + horizon * np.linspace(0.0, 1.0, points)
        f = np.asarray(total_force(params.forces, jnp.zeros(3), jnp.zeros(3), params.mass))
        G, j, s = _sampled_norms(reference, jnp.asarray(ts), float(params.mass), jnp.asarray(f))
        s5 = np.asarray(_fifth_norms(reference, jnp.asarray(ts))) if fifth else None
        return ReferenceBounds(ts, np.asarray(G), np.asarray(j), np.asarray(s), s5)


def sampling(reference, t0, horizon, points) -> tuple:
    """The checked grid's (t0 s, horizon H s, points N), validated (ParameterError naming ``reference``,
    ``t0``, ``horizon`` or ``points``); horizon None: 25/σ + 60 s for a GovernedReference, else 120 s."""
    if not isinstance(reference, Trajectory):
        raise ParameterError("reference", "must be a thrusttrack trajectory (e.g. a GovernedReference)", reference)
    t0 = finite_scalar("t0", t0)
    if horizon is None:
        sigma = getattr(reference, "sigma", None)
        horizon = 120.0 if sigma is None else 25.0 / float(sigma) + 60.0
    horizon = finite_scalar("horizon", horizon, positive=True)
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise ParameterError("points", "must be an integer ≥ 2", points)
    return t0, horizon, int(points)


YAW_SCOPE = "yaw free (the heading about e is not controlled: rate damping only, checked: heading=None)"


def _scope(sample_period: float, ts, extent: str = "", uncertainty=None) -> str:
    """The scope of a claim in one line: the model, the time base, yaw, the horizon actually checked and
    how the reference is covered between samples and after it (``extent``, docs/bounded.md §10); the
    model is the nominal one, or every plant of ``uncertainty`` (§3.5)."""
    time = "continuous time" if sample_period <= 0 else f"the law sampled every h = {sample_period:.6g} s"
    model = ("nominal model (no disturbance, mass and inertia exactly the law's)" if uncertainty is None
             else f"every plant with {uncertainty}")
    return (f"{model}, {time}, {YAW_SCOPE}, the applied "
            f"reference checked at {ts.size} samples of [t0, t0 + H] = [{ts[0]:.6g}, {ts[-1]:.6g}] s "
            f"(H = {ts[-1] - ts[0]:.6g} s; {extent or 'not between samples, not after'})")


def _norms(traj, ts, m, f):
    """(G, j, s) of ``traj`` at the times ``ts`` as NumPy arrays (the compiled sampled norms)."""
    ts = np.asarray(ts, dtype=float)
    n = max(256, 1 << max(ts.size - 1, 1).bit_length())     # padded: few lengths, few compiled programs
    pad = np.concatenate([ts, np.full(n - ts.size, ts[-1] if ts.size else 0.0)])
    return tuple(np.asarray(x)[:ts.size] for x in _sampled_norms(traj, jnp.asarray(pad), m, jnp.asarray(f)))


def reference_intervals(reference, params, *, t0, horizon, points):
    """:func:`thrusttrack.laws.horizon.intervals` with the certificate's norms and known force."""
    f = np.asarray(total_force(params.forces, jnp.zeros(3), jnp.zeros(3), params.mass))
    m = float(params.mass)
    return _horizon.intervals(reference, params, lambda tr, ts: _norms(tr, ts, m, f), f, t0=t0, horizon=horizon,
                              points=points)


def interval_levels(k: BoundConstants, iv, spin: float, limits: Limits) -> np.ndarray:
    """Per entry of ``iv`` (horizon.Intervals), the largest Γ whose bound is within the limits for every
    G ∈ [G_lo, G_hi] (the torque bound decreases with G: its worst is at G_lo; u_hi at G_hi)."""
    G_lo, G_hi, jerk, snap = (np.asarray(x, dtype=float) for x in (iv.G_lo, iv.G_hi, iv.jerk, iv.snap))
    tmax, umin, umax = (np.asarray(x, dtype=float) for x in (limits.torque_max, limits.thrust_min, limits.thrust_max))

    def ok(level):   # NumPy throughout: a JAX operand would dispatch every comparison as a JAX op
        lo = command_bound(k, G_lo, jerk, snap, spin, level)
        hi = command_bound(k, G_hi, jerk, snap, spin, level)
        return np.all(lo.torque <= tmax, axis=-1) & (lo.thrust_lo >= umin) & (hi.thrust_hi <= umax)
    ok0 = ok(0.0)
    lo = np.zeros_like(G_lo)
    hi = np.maximum(G_lo, 0.0) / k.n1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        good = ok(0.5 * mid * mid)
        lo = np.where(good, mid, lo)
        hi = np.where(good, hi, mid)
    return np.where(ok0, 0.5 * lo * lo, 0.0)


def jump_growth(params, maps: ErrorMaps, iv) -> float:
    """Σ over the reference's jumps of ‖H^{1/2}Δζ‖ (√(2V2) can grow by at most this, §10)."""
    if not iv.jumps:
        return 0.0
    E = _horizon.jump_map(params)
    w, U = np.linalg.eigh(maps.H)
    Hh = U @ np.diag(w ** 0.5) @ U.T
    return float(sum(np.linalg.norm(Hh @ E @ np.asarray(d).reshape(12)) for _, d in iv.jumps))


@jax.jit
def _fifth_norms(reference, ts):
    return jnp.linalg.norm(jax.vmap(lambda t: taylor_derivatives(reference.position, t, 5)[5])(ts), axis=-1)


@jax.jit
def _sampled_norms(reference, ts, m, f):
    d = jax.vmap(reference.derivatives)(ts)
    return (jnp.linalg.norm(m * d[:, 2] - f, axis=-1), jnp.linalg.norm(d[:, 3], axis=-1),
            jnp.linalg.norm(d[:, 4], axis=-1))


@dataclasses.dataclass(frozen=True)
class CommandBound:
    """Proved bounds of the unclipped commands on {V2 ≤ Γ} at reference values (G, j, s):
    |τ_i| ≤ torque[..., i], u ∈ [thrust_lo, thrust_hi] (arrays broadcast over samples)."""

    torque: np.ndarray
    thrust_lo: np.ndarray
    thrust_hi: np.ndarray

    def ok(self, limits: Limits) -> np.ndarray:
        """Per sample: the bound is within the limits."""
        return within(self, limits)


class BoundConstants(NamedTuple):
    """The numbers of the command bound: m (kg); row (3,) ‖Π⊥J_i‖ and je (3,) |(Je)_i| (kg·m²);
    kr (1/s, the rate damping about e); gyro = ½(λmax(J) − λmin(J)) (kg·m²); n1, na, nb the
    ellipsoid norms of L1, La, Lb."""

    m: object
    row: object
    je: object
    kr: object
    gyro: object
    n1: object
    na: object
    nb: object


def bound_constants(params, maps: ErrorMaps) -> BoundConstants:
    J = np.asarray(params.inertia)
    e = np.asarray(params.e)
    lam = np.linalg.eigvalsh(J)
    return BoundConstants(float(params.mass), np.linalg.norm(J @ (np.eye(3) - np.outer(e, e)), axis=1),
                          np.abs(J @ e), float(params.rate_damping), 0.5 * float(lam[-1] - lam[0]),
                          maps.n1, maps.na, maps.nb)


def command_bound(k: BoundConstants, G, jerk, snap, spin, level, xp=np) -> CommandBound:
    """The proved command bound on {V2 ≤ level, |e·ω| ≤ spin} where the applied reference has
    ‖m p̈_a − f‖ = G, ‖p_a⁽³⁾‖ = jerk, ‖p_a⁽⁴⁾‖ = snap (arrays of samples, or numbers).
    ``xp``: numpy, or jax.numpy inside a compiled screen."""
    G, jerk, snap = (xp.asarray(x, dtype=float) for x in (G, jerk, snap))
    rho = xp.sqrt(2.0 * xp.maximum(xp.asarray(level, dtype=float), 0.0))
    u_lo = G - rho * k.n1
    u_hi = G + rho * k.n1
    safe = xp.where(u_lo > 0, u_lo, xp.nan)
    D = k.m * jerk + rho * k.na                      # ≥ ‖ġ‖
    B = k.m * snap + rho * k.nb                      # ≥ ‖b_d‖
    wperp = D / safe                                 # ≥ ‖ω × e‖
    wdot = B / safe + spin * wperp + wperp * wperp   # ≥ ‖ω̇⊥‖
    gyro = k.gyro * (spin * spin + wperp * wperp)    # ≥ ‖ω × Jω‖
    tau = k.row * wdot[..., None] + k.je * k.kr * spin + gyro[..., None]
    tau = xp.where(xp.isnan(tau), xp.inf, tau)
    return CommandBound(tau, u_lo, u_hi)


def within(bound: CommandBound, limits: Limits, xp=np):
    """Per sample: the bound is within the limits."""
    # the limits as xp arrays: a NumPy bound compared with JAX arrays would run as JAX ops, one dispatch each
    return (xp.all(bound.torque <= xp.asarray(limits.torque_max), axis=-1)
            & (bound.thrust_lo >= xp.asarray(limits.thrust_min)) & (bound.thrust_hi <= xp.asarray(limits.thrust_max)))


def levels(k: BoundConstants, rb: ReferenceBounds, spin: float, limits: Limits) -> np.ndarray:
    """Per sample, the largest Γ with the command bound within the limits (0 where none;
    bisection on ρ = √(2Γ) whose lower end always satisfies the bound)."""
    ok0 = command_bound(k, rb.G, rb.jerk, rb.snap, spin, 0.0).ok(limits)
    lo = np.zeros_like(rb.G)
    hi = np.maximum(rb.G, 0.0) / k.n1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        good = command_bound(k, rb.G, rb.jerk, rb.snap, spin, 0.5 * mid * mid).ok(limits)
        lo = np.where(good, mid, lo)
        hi = np.where(good, hi, mid)
    return np.where(ok0, 0.5 * lo * lo, 0.0)


def _check_scope(controller):
    if not isinstance(getattr(controller, "params", None), LawParams):
        raise ParameterError("controller", "must be a tt.Backstepping controller", controller)
    p = controller.params
    if not p.closed_form:
        raise ParameterError("controller", "the certificate needs the closed-form law: constant known forces and no redesign", None)
    if p.observer is not None:
        raise ParameterError("controller.observer", "the certificate does not cover the observer", p.observer)
    if p.heading is not None:
        raise ParameterError("controller.heading", "the certificate covers rate damping about e only (heading=None)", p.heading)
    if p.torques:
        raise ParameterError("controller.torques", "the certificate needs no known torque", p.torques)


@dataclasses.dataclass(frozen=True)
class Coverage:
    """Whether one (reference, initial state) is covered; ``reasons`` say why not; ``scope``: the
    model, the time base (the sample period asked for) and the grid the reference was checked on."""

    covered: bool
    V2: float
    reasons: tuple
    scope: str = ""

    def __bool__(self):
        return self.covered

    def __str__(self):
        head = "covered" if self.covered else "not covered: " + "; ".join(self.reasons)
        return f"{head} ({self.scope})" if self.scope else head


_PROVED = ("on {V2 ≤ Γ*, |e·ω| ≤ Ω}, at every time whose applied-reference values (‖m p̈ − f‖, ‖p⁽³⁾‖, ‖p⁽⁴⁾‖) "
           "are in the certified region, the unclipped torque and thrust are within the limits (the bound of "
           "thrusttrack.laws.certificate); that set is invariant (V̇2 = −W ≤ 0, e·ω̇ = −k_r e·ω); V2 → 0 at rate "
           "α and p_a → p_d (c = e^{−στ}·cubic), so p → p_d; nominal model, continuous time, no disturbance")
_SAMPLED = ("for a reference type without a derivative bound or a tail (FromFunction, a user's subclass): that the "
            "applied reference stays in the certified region is checked on a time grid over a finite horizon only; "
            "the built-in types are bounded between grid points and after the horizon (docs/bounded.md §10)")


@dataclasses.dataclass(frozen=True)
class Certificate:
    """For a controller, its bounds and an applied reference: what is guaranteed.

    level : Γ*, the certified level of V2 (0: nothing certified; see ``reason``)
    spin : Ω, rad/s, the certified bound on |e·ω| at t0
    samples : the applied reference's sampled derivatives the certificate was built on
    bound : the proved command bound at Γ* at each sample (its max over samples: ``peak_torque``)
    alpha : 1/s, W ≥ α V2: V2(t) ≤ V2(t0) e^{−α(t−t0)}
    region : the derivative bounds a reference must satisfy, for each t:
        ``command_bound(params, maps, G(t), j(t), s(t), spin, level).ok(limits)``
        (:meth:`in_region`)
    """

    limits: Limits
    level: float
    spin: float
    samples: ReferenceBounds
    bound: CommandBound
    alpha: float
    maps: ErrorMaps
    params: object
    reason: str = ""
    sample_period: float = 0.0
    thrust_period: float = 0.0
    hold_margin: float = 0.0
    hold_allowed: float = 0.0
    extent: str = ""              # how t ≥ t0 is covered beyond the samples (docs/bounded.md §10)
    all_time: bool = False        # the region holds for every t ≥ t0 (between samples and after H)
    uncertainty: object = None     # the Uncertainty certified (None: the nominal model)
    margin: float = 0.0            # N of docs/bounded.md §3.5 at Γ* (max over samples), N/s²
    allowed: float = 0.0           # α√(Γ*/2), N/s²

    proved = _PROVED
    sampled = _SAMPLED

    @property
    def peak_torque(self) -> np.ndarray:
        """(3,) N·m, the largest proved torque bound over the samples."""
        return np.max(self.bound.torque, axis=0)

    def in_region(self, rb: ReferenceBounds) -> np.ndarray:
        """Per sample of ``rb``: inside the certified region at this certificate's level and spin."""
        if self.level <= 0:
            return np.zeros(rb.G.shape, dtype=bool)
        return command_bound(bound_constants(self.params, self.maps), rb.G, rb.jerk, rb.snap, self.spin, self.level).ok(self.limits)

    @property
    def scope(self) -> str:
        """One line: the nominal model, continuous time or the certified sample period, and the
        horizon actually checked ([t0, t0 + H] of ``samples``)."""
        return _scope(self.sample_period, self.samples.ts, self.extent, self.uncertainty)

    @property
    def claim(self) -> str:
        """The claim in one line, its scope first (:attr:`scope`)."""
        if self.level <= 0:
            return f"nothing certified ({self.scope}): {self.reason}"
        b = self.bound
        ts = self.samples.ts
        head = (f"{self.scope}: if V2(t0) ≤ {self.level:.6g} and |e·ω(t0)| ≤ {self.spin:.6g} rad/s, the unclipped "
                f"commands satisfy |τ_i| ≤ {np.array2string(self.peak_torque, precision=4)} N·m (limit "
                f"{np.array2string(np.asarray(self.limits.torque_max), precision=4)}), u ∈ [{b.thrust_lo.min():.4g}, "
                f"{b.thrust_hi.max():.4g}] N " + ("for all t ≥ t0" if self.all_time else
                                                   f"for t ∈ [{ts[0]:.6g}, {ts[-1]:.6g}] s") + ", and ")
        if self.uncertainty is not None:
            return head + (f"V2(t) ≤ {self.level:.6g}, |e·ω(t)| ≤ {self.spin:.6g} rad/s there: uncertainty margin "
                           f"N = {self.margin:.4g} < α·√(Γ*/2) = {self.allowed:.4g} N/s²")
        if self.sample_period <= 0:
            return head + f"V2(t) ≤ V2(t0)·e^(−{self.alpha:.4g}(t − t0)) there"
        return head + (f"V2(t) ≤ {self.level:.6g}, |e·ω(t)| ≤ {self.spin:.6g} rad/s there (τ and ü held over h; the "
                       f"plant's thrust held over {self.thrust_period:.6g} s): sample-and-hold margin "
                       f"N = {self.hold_margin:.4g} ≤ α·√(Γ*/2) = {self.hold_allowed:.4g} N/s²")

    def covers(self, reference, state, ext, *, t0=0.0, horizon=None, points=8192, sample_period=0.0,
               thrust_period=0.0, uncertainty=None) -> Coverage:
        """Whether this applied reference and this initial (state, ext), flown with the law sampled
        every ``sample_period`` s (0: continuous) and the plant's thrust held over ``thrust_period``
        s, are inside the certificate; ``uncertainty``: the plant set it must hold for (None: the
        nominal model; one beyond the certified one is not covered). ``ext``: a tt.Ext or the pair (u, u̇) (N, N/s); the reference is
        checked at ``points`` samples of [t0, t0 + horizon] (``Coverage.scope`` states it).
        Raises ParameterError naming a bad argument."""
        from .backstepping import law

        t0, horizon, points = sampling(reference, t0, horizon, points)
        state = check_state(state, "state")
        ext = coerce_ext(ext, self.params, field="ext")
        h = finite_scalar("sample_period", sample_period, nonneg=True)
        hc = finite_scalar("thrust_period", thrust_period, nonneg=True)
        if hc > h:
            raise ParameterError("thrust_period", f"must be ≤ sample_period = {h:g} s", hc)
        unc = _check_uncertainty(uncertainty)
        reasons = []
        for name, given, cert in (("sample period", h, self.sample_period), ("thrust hold", hc, self.thrust_period)):
            if given > cert:
                reasons.append(f"{name} {given:.6g} s > certified {cert:.6g} s")
        if unc is not None:
            reasons += [f"uncertainty: {r}" for r in unc.beyond(self.uncertainty or Uncertainty())]
        if self.level <= 0:
            reasons.append(self.reason or "nothing certified")
        else:
            iv = reference_intervals(reference, self.params, t0=t0, horizon=horizon, points=points)
            reasons.extend(iv.reasons)
            k = bound_constants(self.params, self.maps)
            inside = interval_levels(k, iv, self.spin, self.limits) >= self.level
            if not inside.all():
                j = int(np.argmin(inside))
                reasons.append(f"the reference leaves the certified region at t = {iv.t_lo[j]:.6g} s "
                               f"(over [{iv.t_lo[j]:.6g}, {iv.t_hi[j]:.6g}] s: ‖m p̈ − f‖ ≥ {iv.G_lo[j]:.4g} N, "
                               f"‖p⁽³⁾‖ ≤ {iv.jerk[j]:.4g} m/s³, ‖p⁽⁴⁾‖ ≤ {iv.snap[j]:.4g} m/s⁴), "
                               f"{int((~inside).sum())} of {inside.size} intervals")
            grow = jump_growth(self.params, self.maps, iv)
        spin = abs(float(np.asarray(self.params.e) @ np.asarray(state.w)))
        if spin > self.spin:
            reasons.append(f"|e·ω| = {spin:.6g} rad/s > certified {self.spin:.6g}")
        if not float(ext.u) > 0:
            reasons.append(f"u = {float(ext.u):.6g} N must be > 0")
        _, diag = law(self.params, state, ext, reference.reference(t0))
        V2 = float(diag.V)
        if V2 > self.level:
            reasons.append(f"V2 = {V2:.6g} > certified level {self.level:.6g}")
        extent = ""
        if self.level > 0:
            extent = iv.extent
            if grow > 0 and np.sqrt(2.0 * V2) + grow > np.sqrt(2.0 * self.level):
                big = max(iv.jumps, key=lambda x: float(np.abs(x[1]).max()))
                reasons.append(f"the reference jumps at t = {big[0]:.6g} s (‖Δp‖ = {np.linalg.norm(big[1][0]):.4g} m, "
                               f"‖Δṗ‖ = {np.linalg.norm(big[1][1]):.4g} m/s, ‖Δp̈‖ = {np.linalg.norm(big[1][2]):.4g} "
                               f"m/s²): √(2V2) may reach {np.sqrt(2.0 * V2) + grow:.4g} > √(2Γ*) = "
                               f"{np.sqrt(2.0 * self.level):.4g}")
        return Coverage(not reasons, V2, tuple(reasons),
                        _scope(h, t0 + horizon * np.linspace(0.0, 1.0, points), extent, unc))


def _alpha(params):
    P, Q = np.asarray(params.P), np.asarray(params.Q)
    return float(min(np.linalg.eigvalsh(Q)[0] / np.linalg.eigvalsh(P)[-1], 2 * float(params.k1), 2 * float(params.k2)))


def decay_rate(params) -> float:
    """α (1/s): W ≥ α V2 (docs/bounded.md §3.3)."""
    return _alpha(params)


def check_scope(controller):
    """ParameterError unless the controller is in the certificate's scope (closed-form law, no
    observer, no heading control, rate damping about e, no known torque); discrete.py and the
    feedback governor (erg.py) check the same."""
    _check_scope(controller)


def _check_uncertainty(uncertainty):
    """None or a non-nominal Uncertainty (a nominal one is the nominal model: None)."""
    if uncertainty is None:
        return None
    if not isinstance(uncertainty, Uncertainty):
        raise ParameterError("uncertainty", "must be a thrusttrack.laws.uncertainty.Uncertainty(force=..., torque=..., "
                             "mass=(lo, hi), inertia=(lo, hi)) or None", uncertainty)
    return None if uncertainty.nominal else uncertainty


def certify(controller, limits: Limits, reference, *, t0=0.0, spin=0.0, horizon=None, points=8192,
            sample_period=0.0, thrust_period=0.0, uncertainty=None) -> Certificate:
    """The certificate for the applied ``reference`` (sampled on ``points`` times) and |e·ω(t0)| ≤ ``spin``:
    Γ* = the smallest over the samples of the largest level whose proved bound is within ``limits``.

    ``sample_period`` h > 0: the law sampled every h s with τ and ü held (``thrust_period``: the
    plant's thrust held over that interval, ≤ h; 0 when it follows u(s)); Γ* is then certified
    only if the sample-and-hold margin of docs/bounded.md §3.4 fits (else level 0 and the reason),
    and the spin bound Ω may be raised above ``spin`` to the one the hold needs.

    ``uncertainty`` (an :class:`~thrusttrack.laws.uncertainty.Uncertainty`, continuous time): Γ* is
    the largest level (on a log grid below the command bound's) whose set {V2 ≤ Γ*, |e·ω| ≤ Ω} is
    invariant for every plant of the set (docs/bounded.md §3.5), else level 0 and the reason.

    Raises ParameterError naming a bad argument (``limits``, ``controller``..., ``reference``,
    ``t0``, ``spin`` (rad/s, ≥ 0), ``horizon`` (s, > 0), ``points`` (integer ≥ 2), the periods)."""
    if not isinstance(limits, Limits):
        raise ParameterError("limits", "must be a tt.Limits", limits)
    _check_scope(controller)
    t0, horizon, points = sampling(reference, t0, horizon, points)
    spin = finite_scalar("spin", spin, nonneg=True)
    h = finite_scalar("sample_period", sample_period, nonneg=True)
    hc = finite_scalar("thrust_period", thrust_period, nonneg=True)
    if hc > h:
        raise ParameterError("thrust_period", f"must be ≤ sample_period = {h:g} s", hc)
    unc = _check_uncertainty(uncertainty)
    if unc is not None and h > 0:
        raise ParameterError("uncertainty", "is certified in continuous time (sample_period = 0); with a sample "
                             "period see docs/bounded.md §3.6", uncertainty)
    p = controller.params
    if h > 0 and not float(p.rate_damping) > 0:
        raise ParameterError("controller.rate_damping", "the sample-and-hold margin needs rate damping about e > 0",
                             float(p.rate_damping))
    maps = error_maps(p)
    k = bound_constants(p, maps)
    spin0 = spin
    rb = ReferenceBounds.of(reference, p, t0=t0, horizon=horizon, points=points, fifth=h > 0)
    iv = reference_intervals(reference, p, t0=t0, horizon=horizon, points=points)   # §10: all t ≥ t0
    alpha = _alpha(p)
    hold = (0.0, 0.0)
    reason = ""
    if unc is not None:
        level, spin, margin, reason = _uncertain_level(k, p, maps, rb, spin, limits, alpha, unc, iv)
        grow = jump_growth(p, maps, iv)
        if level > 0 and grow >= np.sqrt(2.0 * level):
            reason = (f"the reference jumps: √(2V2) can grow by {grow:.4g} there, beyond the certified "
                      f"√(2Γ*) = {np.sqrt(2.0 * level):.4g}")
            level = 0.0
        bound = command_bound(k, rb.G, rb.jerk, rb.snap, spin, level)
        # the uncertainty margin is evaluated at the samples only (§3.5): no claim between them or after H
        return Certificate(limits, level, spin, rb, bound, alpha, maps, p, reason, uncertainty=unc, margin=margin[0],
                           allowed=margin[1], extent="the uncertainty margin at the samples only: not between "
                           "samples, not after", all_time=False)
    for _ in range(40 if h > 0 else 1):
        lv = levels(k, rb, spin, limits)
        i = int(np.argmin(lv))
        level = float(lv[i])
        if iv.proved:   # between the samples and after the horizon too (at the samples alone otherwise)
            ilv = interval_levels(k, iv, spin, limits)
            if float(np.min(ilv)) <= 0 < level:
                j = int(np.argmin(ilv))
                reason = (f"between grid points: over [{iv.t_lo[j]:.6g}, {iv.t_hi[j]:.6g}] s (‖m p̈ − f‖ ≥ "
                          f"{iv.G_lo[j]:.4g} N, ‖p⁽³⁾‖ ≤ {iv.jerk[j]:.4g} m/s³, ‖p⁽⁴⁾‖ ≤ {iv.snap[j]:.4g} m/s⁴) even "
                          "V2 = 0 is not within the limits (a finer grid, more points, bounds the interval tighter)")
            level = min(level, float(np.min(ilv)))
        if level <= 0 or h <= 0:
            break
        terms = _hold_terms(k, p, rb, spin, level, h, hc)
        need = float(np.max(terms.spin_rate)) / float(p.rate_damping)
        if need <= spin:
            hold = (float(np.max(terms.N)), alpha * np.sqrt(level / 2.0))
            if not hold[0] <= hold[1]:
                j = int(np.argmax(terms.N))
                reason = (f"sample-and-hold at h = {h:.6g} s: the margin N = {hold[0]:.4g} N/s² (at t = {rb.ts[j]:.4g} s) "
                          f"exceeds α·√(Γ*/2) = {hold[1]:.4g} N/s² (Γ* = {level:.4g})")
                level = 0.0
            break
        spin = need * 1.02
    else:
        reason = f"sample-and-hold at h = {h:.6g} s: no spin bound Ω is invariant (last tried {spin:.4g} rad/s)"
        level = 0.0
    bound = command_bound(k, rb.G, rb.jerk, rb.snap, spin, max(level, 0.0))
    if level <= 0 and not reason:
        b0 = command_bound(k, rb.G[i], rb.jerk[i], rb.snap[i], spin, 0.0)
        reason = (f"at t = {rb.ts[i]:.4g} s even V2 = 0 gives |τ| ≤ {np.array2string(b0.torque, precision=4)} N·m, "
                  f"u ∈ [{float(b0.thrust_lo):.4g}, {float(b0.thrust_hi):.4g}] N")
        if spin > spin0:
            reason = (f"sample-and-hold at h = {h:.6g} s needs the spin bound Ω = {spin:.4g} rad/s, and with it "
                      + reason)
    grow = jump_growth(p, maps, iv)
    if level > 0 and grow >= np.sqrt(2.0 * level):
        t_j = ", ".join(f"{t:.6g}" for t, _ in iv.jumps)
        reason = (f"the reference jumps at t = {t_j} s: √(2V2) can grow by {grow:.4g} there, beyond the certified "
                  f"√(2Γ*) = {np.sqrt(2.0 * level):.4g}")
        level = 0.0
    return Certificate(limits, level, spin, rb, bound, alpha, maps, p, reason, h, hc, *hold, extent=iv.extent,
                       all_time=iv.proved)


def _hold_terms(k, params, rb: ReferenceBounds, spin, level, h, hc):
    """The hold chain at each sample, the reference's values maximised over the window ±h."""
    dt = float(rb.ts[1] - rb.ts[0]) if rb.ts.size > 1 else h
    w = int(np.ceil(h / dt)) if dt > 0 else 0
    return hold_terms(k, hold_maps(params, error_maps(params)), params.inertia, window_min(rb.G, w), window_max(rb.G, w),
                      window_max(rb.jerk, w), window_max(rb.snap, w), window_max(rb.snap5, w), spin, level, h, hc)


def largest_sample_period(controller, limits: Limits, reference, *, t0=0.0, spin=0.0, horizon=None, points=8192,
                          thrust_period=0.0, h_max=1.0, iterations=30) -> float:
    """The largest h (s, bisection on a log scale between 1e-9 s and ``h_max``) that :func:`certify`
    certifies with ``sample_period=h`` and ``thrust_period=min(thrust_period, h)``; 0 if none."""
    thrust_period = finite_scalar("thrust_period", thrust_period, nonneg=True)
    h_max = finite_scalar("h_max", h_max, positive=True)
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ParameterError("iterations", "must be an integer ≥ 1", iterations)
    def ok(h):
        return certify(controller, limits, reference, t0=t0, spin=spin, horizon=horizon, points=points,
                       sample_period=h, thrust_period=min(float(thrust_period), h)).level > 0
    return largest_true(ok, 1e-9, float(h_max), iterations)


LEVEL_GRID = 241     # candidate levels of the uncertain certificate: Γ_top·10^(−12 j/240)


def _uncertain_level(k, p, maps, rb: ReferenceBounds, spin0, limits, alpha, unc, iv=None):
    """(Γ*, Ω, (N, α√(Γ*/2)), reason): the largest candidate level below the command bound's whose
    set is invariant under the declared uncertainty (docs/bounded.md §3.5); with ``iv`` (horizon
    Intervals that are proved), the command bound must also hold over every interval (§10), as
    :meth:`Certificate.covers` checks it."""
    consts = accel_constants(p, unc)
    nHEv = hold_maps(p, maps).nHEv
    top = float(np.min(levels(k, rb, spin0, limits)))
    if iv is not None and iv.proved:
        top = min(top, float(np.min(interval_levels(k, iv, spin0, limits))))
    if top <= 0:
        b0 = command_bound(k, rb.G, rb.jerk, rb.snap, spin0, 0.0)
        i = int(np.argmin(within(b0, limits)))
        return 0.0, spin0, (0.0, 0.0), (f"at t = {rb.ts[i]:.4g} s even V2 = 0 gives |τ| ≤ "
                                        f"{np.array2string(b0.torque[i], precision=4)} N·m")
    kr = float(p.rate_damping)
    best = (np.inf, 0.0, 0.0)   # the smallest N/allowed among levels that pass the spin and command checks
    for level in top * 10.0 ** (-12.0 * np.arange(LEVEL_GRID) / (LEVEL_GRID - 1)):
        def terms(om, level=level):
            return uncertainty_terms(k, nHEv, p.inertia, unc, consts, rb.G, rb.G, rb.jerk, rb.snap, om, level)
        om, ok = np.float64(spin0), False
        for _ in range(60):   # the least Ω with Ω_u(Ω) < k_r Ω (Ω_u increases with Ω)
            need = float(np.max(terms(om).spin_rate))
            if need == 0 or need < kr * om:
                ok = True
                break
            if kr <= 0 or not need < 1e3 * kr:     # no Ω up to 10³ rad/s: the command bound fails long before
                break
            om = max(om, 1.01 * need / kr)
        if not ok or not within(command_bound(k, rb.G, rb.jerk, rb.snap, om, level), limits).all():
            continue
        if iv is not None and iv.proved and float(np.min(interval_levels(k, iv, om, limits))) < level:
            continue
        N = float(np.max(terms(om).N))
        allowed = alpha * np.sqrt(level / 2.0)
        if N < allowed:
            return float(level), om, (N, allowed), ""
        if N / allowed < best[0]:
            best = (N / allowed, level, N)
    if not np.isfinite(best[0]):
        return 0.0, spin0, (0.0, 0.0), (f"uncertainty {unc}: no level up to Γ = {top:.4g} keeps both the spin bound "
                                        f"and the command bound")
    return 0.0, spin0, (0.0, 0.0), (f"uncertainty {unc}: the margin N exceeds α·√(Γ/2) at every level up to "
                                    f"{top:.4g}; closest at Γ = {best[1]:.4g}: N = {best[2]:.4g} N/s² is "
                                    f"{best[0]:.3g}× α·√(Γ/2)")


def largest_uncertainty(controller, limits: Limits, reference, uncertainty, *, t0=0.0, spin=0.0, horizon=None,
                        points=8192, s_max=1e6, iterations=40) -> float:
    """The largest s (bisection on a log scale in [1e-9, ``s_max``]) with ``uncertainty.scaled(s)``
    certified by :func:`certify`; 0 if none."""
    unc = _check_uncertainty(uncertainty)
    if unc is None:
        raise ParameterError("uncertainty", "must be a non-nominal Uncertainty (the direction to scale)", uncertainty)
    s_max = finite_scalar("s_max", s_max, positive=True)
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ParameterError("iterations", "must be an integer ≥ 1", iterations)

    def ok(s):
        return certify(controller, limits, reference, t0=t0, spin=spin, horizon=horizon, points=points,
                       uncertainty=unc.scaled(s)).level > 0
    return largest_true(ok, 1e-9, float(s_max), iterations)

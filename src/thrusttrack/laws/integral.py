"""The certificate of the law WITH its disturbance observer in the loop (integral action
inside the guarantee), for every plant of a declared uncertainty (docs/bounded.md §12).

One concept: the observed loop's time-varying certified bound on √(2V2) and the claim built
on it (the observer's error bounds, the comparison lemma, and the command bound at the
peak level with the estimate's feed-forward).

The law adds the momentum observer's estimates d̂ (force, world) and d̂_ω (torque, body) to
its known force and torque and treats them as constant (laws/observer.py). With the model
mass m and inertia J, define what the model attributes to the unknown

    δ_e  = m v̇ − R e u − f        = (m/m' − 1)(R e u + F) + (m/m') δ,
    δ_ωe = J ω̇ + ω × Jω − τ       = (J J'⁻¹ − I) J ω̇_cmd + J J'⁻¹(ω × (J − J')ω)
                                    − (J J'⁻¹ − I) d̂_ω + J J'⁻¹ δ_ω,

(F the mass-independent part of the known force; gravity cancels). Then, exactly,
ḋ̂ = L(δ_e − d̂), ḋ̂_ω = L_ω(δ_ωe − d̂_ω), and with δ̃ = δ_e − d̂, δ̃_ω = δ_ωe − d̂_ω,

    ζ̇ = Aζ + E_f δ̃ + E2 R((J⁻¹δ̃_ω) × e) u,     E_f = E_v/m + E_d L,

where A, E_v are the nominal error dynamics of :mod:`thrusttrack.laws.hold` and
E_d = ∂ζ/∂d̂ (z1: +I; z2: K_v/m + k1 I). So y = √(2V2) = ‖H^{1/2}ζ‖ obeys
D⁺y ≤ −(α/2) y + a ε(t) + b ε_ω(t), a = ‖H^{1/2}E_f‖, b = u_hi/λmin(J), with ε ≥ ‖δ̃‖,
ε_ω ≥ ‖δ̃_ω‖. On {V2 ≤ Γ, |e·ω| ≤ Ω} (the bounds of docs/bounded.md §3.2, with G widened by
‖d̂‖) the observer gives, from d̂(t0) = 0 and isotropic gains (each estimate is a filtered
average of past values, so ‖d̂‖ ≤ sup‖δ_e‖):

    ε(τ)  ≤ e^{−Lτ} ε0 + (1 − e^{−Lτ}) R_f/L,   R_f ≥ ‖δ̇_e‖ = ‖(m/m' − 1)ġ + (m/m')δ̇‖,
    ε_ω(τ) ≤ 2P̄ + ċ/L_ω + e^{−L_ωτ} c̄         (torque observer; without it ε_ω = T̄ + c̄),

(P̄ bounds the inertia part of δ_ωe, c̄ = ‖JJ'⁻¹δ_ω‖, ċ its rate) and the comparison lemma
gives an explicit Y(τ) ≥ y(t0 + τ), a sum of exponentials: its sup over τ ≥ 0 is bounded
exactly (each exponential is monotone on an interval). If Y's sup is < √(2Γ), the spin
inflow is < k_r Ω and the command bound (with d̂, d̂_ω fed forward) is within the limits on
the set, a first-exit argument proves all of it for all t ≥ t0 (docs/bounded.md §12).
"""

from __future__ import annotations

import dataclasses
import types

import jax.numpy as jnp
import numpy as np

from .._validate import finite_scalar
from ..body import check_state
from ..errors import ParameterError
from ..plant import Limits
from .certificate import (Coverage, YAW_SCOPE, bound_constants, check_scope, command_bound, decay_rate, error_maps,
                          reference_intervals, sampling)
from .extension import coerce_ext
from .hold import hold_maps
from .observer import Observer, estimate
from .uncertainty import Uncertainty, accel_constants
from .bisect import largest_true

__all__ = ["ObservedMaps", "observed_maps", "SetTerms", "set_terms", "BoundCurve", "bound_curve",
           "ObservedCertificate", "certify_observed", "largest_observed", "best_gains", "LEVELS"]

LEVELS = 241     # candidate levels Γ_top·10^(−12 j/240), as docs/bounded.md §3.5
START = 1e-24    # the default V2(t0) bound: the governed start has V2(t0) = 0 up to rounding (~1e-33)


def _gain(field, g):
    g = np.asarray(g, dtype=float).reshape(-1)
    if not np.all(g == g[0]):
        raise ParameterError(field, "the observed certificate needs one bandwidth for the three axes (an isotropic "
                             "filter: ‖d̂‖ ≤ sup‖δ‖)", g.tolist())
    return float(g[0])


def check_observed_scope(controller) -> tuple:
    """(L, L_ω or None): ParameterError unless the controller is the certificate's law (closed form,
    no heading, no known torque) with an observer whose gains are isotropic."""
    p = getattr(controller, "params", None)
    obs = getattr(p, "observer", None)
    if not isinstance(obs, Observer):
        raise ParameterError("controller.observer", "the observed certificate needs the law with a disturbance "
                             "observer (Backstepping(..., observer=tt.Observer(gain=...)))", obs)
    check_scope(types.SimpleNamespace(params=dataclasses.replace(p, observer=None)))
    L = _gain("controller.observer.gain", obs.gain)
    Lw = None if obs.torque_gain is None else _gain("controller.observer.torque_gain", obs.torque_gain)
    return L, Lw


@dataclasses.dataclass(frozen=True)
class ObservedMaps:
    """A, E_v (laws/hold.py), E_d = ∂ζ/∂d̂ (12, 3), E_f = E_v/m + E_d L, a = ‖H^{1/2}E_f‖, H, α."""

    A: np.ndarray
    Ev: np.ndarray
    Ed: np.ndarray
    Ef: np.ndarray
    a: float
    H: np.ndarray
    alpha: float


def observed_maps(params, gain: float) -> ObservedMaps:
    maps = error_maps(params)
    hm = hold_maps(params, maps)
    m, K, k1 = float(params.mass), np.asarray(params.K), float(params.k1)
    Ed = np.zeros((12, 3))
    Ed[6:9] = np.eye(3)                                  # z1 = g − (m p̈ − K z0 − f − d̂)
    Ed[9:12] = K[:, 3:] / m + k1 * np.eye(3)             # z2 = ġ − a_d, ∂a_d/∂d̂ = −K_v/m − k1 I
    Ef = hm.Ev / m + Ed * float(gain)
    w, U = np.linalg.eigh(maps.H)
    Hh = U @ np.diag(w ** 0.5) @ U.T
    return ObservedMaps(hm.A, hm.Ev, Ed, Ef, float(np.linalg.norm(Hh @ Ef, 2)), maps.H, decay_rate(params))


@dataclasses.dataclass(frozen=True)
class SetTerms:
    """The bounds on {V2 ≤ level, |e·ω| ≤ spin} over every interval of the reference (numbers, N, N·m):
    dhat ≥ ‖d̂‖, dhat_w ≥ ‖d̂_ω‖, eps0 ≥ ‖δ̃(t0)‖, rate_f ≥ ‖δ̇_e‖, P ≥ the inertia part of δ_ωe,
    c = ‖JJ'⁻¹δ_ω‖ bound, c_rate its rate, b = u_hi/λmin, spin_in ≥ |e·J⁻¹δ̃_ω| (sup), within: the command
    bound (with d̂ fed forward) is within the limits on every interval; why: the first reason it is not."""

    dhat: float
    dhat_w: float
    eps0: float
    rate_f: float
    P: float
    c: float
    c_rate: float
    b: float
    spin_in: float
    within: bool
    why: str


def _mu(r):
    return max(abs(1.0 / r[0] - 1.0), abs(1.0 / r[1] - 1.0))


def set_terms(params, iv, limits: Limits, unc: Uncertainty, rate: float, torque_rate: float, gains, spin, level):
    """:class:`SetTerms` (module doc; docs/bounded.md §12 steps 2–4)."""
    L, Lw = gains
    maps = error_maps(params)
    k = bound_constants(params, maps)
    m = float(params.mass)
    rho = np.sqrt(2.0 * max(float(level), 0.0))
    mu = _mu(unc.mass)
    _, c_F, c_d = accel_constants(params, unc)
    nan = SetTerms(np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, False, "")
    if mu >= 1.0:
        return dataclasses.replace(nan, why=f"mass ratio range {unc.mass}: |m/m' − 1| ≥ 1")
    uH = float(np.max(iv.G_hi)) + rho * k.n1                       # ‖g‖ without d̂
    eps0 = mu * uH + m * (c_F + c_d)                               # ‖δ_e(t0)‖, d̂(t0) = 0
    dhat = eps0 / (1.0 - mu)                                       # sup‖δ_e‖ ≥ ‖d̂‖ (d̂ widens ‖g‖)
    D = k.m * iv.jerk + rho * k.na                                 # ≥ ‖ġ‖
    rate_f = mu * float(np.max(D)) + float(rate) / unc.mass[0]
    lam = np.linalg.eigvalsh(np.asarray(params.inertia, dtype=float))
    lo, hi = unc.inertia
    KJ = np.sqrt(lam[-1] / lam[0])
    kappa = KJ * max(1.0 / lo - 1.0, 1.0 - 1.0 / hi)               # ≥ ‖JJ'⁻¹ − I‖
    u_lo = iv.G_lo - dhat - rho * k.n1
    if not np.all(u_lo > 0):
        return dataclasses.replace(nan, why="the thrust bound reaches 0 on the set (‖d̂‖ too large)")
    B = k.m * iv.snap + rho * k.nb
    wperp = D / u_lo
    wm2 = spin * spin + wperp * wperp
    wd0 = np.sqrt((B / u_lo + spin * wperp + wperp * wperp) ** 2 + (k.kr * spin) ** 2)
    T = float(np.max(kappa * lam[-1] * wd0 + (KJ / lo) * 0.5 * (hi - lo) * lam[-1] * wm2))
    c = KJ / lo * unc.torque
    c_rate = KJ / lo * float(torque_rate)
    if Lw is None:
        dhat_w, P = 0.0, T
        eps_w_sup = T + c
    else:
        if kappa >= 1.0:
            return dataclasses.replace(nan, why=f"inertia range {unc.inertia}: ‖JJ'⁻¹ − I‖ ≤ {kappa:.3g} is not < 1")
        dhat_w = (T + c) / (1.0 - kappa)
        P = T + kappa * dhat_w
        eps_w_sup = 2.0 * P + c_rate / Lw + c
    lo_b = command_bound(k, iv.G_lo - dhat, iv.jerk, iv.snap, spin, level)
    hi_b = command_bound(k, iv.G_hi + dhat, iv.jerk, iv.snap, spin, level)
    tau = lo_b.torque + dhat_w
    ok = (np.all(tau <= np.asarray(limits.torque_max), axis=-1) & (lo_b.thrust_lo >= limits.thrust_min)
          & (hi_b.thrust_hi <= limits.thrust_max))
    why = ""
    if not ok.all():
        j = int(np.argmin(ok))
        why = (f"with ‖d̂‖ ≤ {dhat:.4g} N, ‖d̂_ω‖ ≤ {dhat_w:.4g} N·m fed forward, the command bound at Γ = {level:.4g} "
               f"leaves the limits over [{iv.t_lo[j]:.6g}, {iv.t_hi[j]:.6g}] s (|τ| ≤ "
               f"{np.array2string(tau[j], precision=4)} N·m, u ∈ [{lo_b.thrust_lo[j]:.4g}, {hi_b.thrust_hi[j]:.4g}] N)")
    b = (float(np.max(iv.G_hi)) + dhat + rho * k.n1) / lam[0]
    return SetTerms(dhat, dhat_w, eps0, rate_f, P, c, c_rate, b, eps_w_sup / lam[0], bool(ok.all()), why)


@dataclasses.dataclass(frozen=True)
class BoundCurve:
    """Y(τ) = const + Σ coef_i e^{−rate_i τ} ≥ √(2V2(t0 + τ)) (the comparison lemma, module doc)."""

    const: float
    coef: tuple
    rates: tuple

    def __call__(self, tau):
        tau = np.asarray(tau, dtype=float)
        return self.const + sum(c * np.exp(-r * tau) for c, r in zip(self.coef, self.rates))

    @property
    def limit(self) -> float:
        return float(self.const)

    def peak(self, points: int = 4096) -> float:
        """sup over τ ≥ 0, exactly bounded: on each interval of a grid every term is monotone (its max
        at an end); after the grid's end each term lies between 0 and its value there."""
        slow = min(r for r in self.rates if r > 0)
        T = 50.0 / slow
        tau = np.concatenate([[0.0], T * np.geomspace(1e-6, 1.0, points)])
        terms = np.array([c * np.exp(-r * tau) for c, r in zip(self.coef, self.rates)])
        inner = np.maximum(terms[:, :-1], terms[:, 1:]).sum(axis=0)
        tail = np.maximum(terms[:, -1], 0.0).sum()
        return float(self.const + max(inner.max(), tail))


def bound_curve(y0, alpha, a, L, eps0, rate_f, b, Lw, c, eps_w_const) -> BoundCurve:
    """The solution of Ẏ = −(α/2)Y + a ε(τ) + b ε_ω(τ), Y(0) = y0, with ε(τ) = e^{−Lτ}eps0 + (1 − e^{−Lτ})rate_f/L
    and ε_ω(τ) = eps_w_const + c e^{−L_ω τ} (Lw None: c folded into the constant)."""
    beta = 0.5 * float(alpha)
    CN = a * rate_f / L + b * (eps_w_const + (c if Lw is None else 0.0))
    src = [(a * (eps0 - rate_f / L), float(L))]
    if Lw is not None:
        src.append((b * c, float(Lw)))
    coef, rates = [], []
    for A, lam in src:
        if abs(lam - beta) < 1e-3 * beta:      # e^{−λτ} ≤ e^{−λ'τ} for λ' ≤ λ (A ≥ 0 kept, A < 0 dropped)
            A, lam = max(A, 0.0), 0.998 * min(lam, beta)
        coef.append(A / (beta - lam))
        rates.append(lam)
    cb = float(y0) - CN / beta - sum(coef)
    return BoundCurve(CN / beta, tuple(coef) + (cb,), tuple(rates) + (beta,))


def _scope(unc, rate, torque_rate, extent, proved):
    return (f"every plant with {unc}, ‖δ̇‖ ≤ {rate:.4g} N/s, ‖δ̇_ω‖ ≤ {torque_rate:.4g} N·m/s, the law with its "
            f"observer (d̂(t0) = 0), continuous time, {YAW_SCOPE}, the applied reference "
            + (f"for all t ≥ t0 ({extent})" if proved else "not proved for all t"))


@dataclasses.dataclass(frozen=True)
class ObservedCertificate:
    """What is guaranteed for the observed loop (docs/bounded.md §12).

    level : Γ, the set {V2 ≤ Γ} the state never leaves (0: nothing certified, see ``reason``)
    spin : Ω, rad/s; start_level : the V2(t0) the bound assumes; curve : Y(τ) ≥ √(2V2(t0 + τ));
    peak, limit : sup and limit of Y; terms : the :class:`SetTerms` at (Γ, Ω);
    uncertainty, rate, torque_rate : the declared set."""

    level: float
    spin: float
    start_level: float
    curve: BoundCurve | None
    terms: SetTerms | None
    uncertainty: Uncertainty
    rate: float
    torque_rate: float
    limits: Limits
    params: object
    gains: tuple
    maps: ObservedMaps
    extent: str
    proved_all_t: bool
    reason: str = ""

    @property
    def peak(self) -> float:
        return self.curve.peak() if self.curve is not None else np.inf

    @property
    def limit(self) -> float:
        return self.curve.limit if self.curve is not None else np.inf

    def V2_bound(self, tau):
        """The certified bound on V2(t0 + τ): Y(τ)²/2 (τ ≥ 0, s)."""
        return 0.5 * np.asarray(self.curve(tau)) ** 2

    @property
    def scope(self) -> str:
        return _scope(self.uncertainty, self.rate, self.torque_rate, self.extent, self.proved_all_t)

    @property
    def claim(self) -> str:
        if self.level <= 0:
            return f"nothing certified ({self.scope}): {self.reason}"
        t = self.terms
        conv = ("V2 → 0 (constant bias, no mass or inertia error, no rate: the bound's limit is 0), so p → p_d"
                if self.limit == 0 else f"√(2V2) ≤ {self.limit:.4g} in the limit (the bound's; measured: see §12)")
        return (f"{self.scope}: if V2(t0) ≤ {self.start_level:.4g} and |e·ω(t0)| ≤ {self.spin:.4g} rad/s, then for all "
                f"t ≥ t0 √(2V2(t)) ≤ Y(t − t0) (peak {self.peak:.4g} < √(2Γ) = {np.sqrt(2 * self.level):.4g}), "
                f"|e·ω| ≤ {self.spin:.4g} rad/s, ‖d̂‖ ≤ {t.dhat:.4g} N, ‖d̂_ω‖ ≤ {t.dhat_w:.4g} N·m, the unclipped "
                f"commands with the estimates fed forward are within the limits; {conv}")

    def covers(self, reference, state, ext, *, t0=0.0, horizon=None, points=8192, uncertainty=None, rate=0.0,
               torque_rate=0.0) -> Coverage:
        """Whether this applied reference, initial (state, ext) (ext with the observer's state: d̂ = 0 at t0
        required) and plant set are inside the certificate; the reference's set terms are recomputed at
        (Γ, Ω) and must not exceed the certified ones. ParameterError naming a bad argument."""
        t0, horizon, points = sampling(reference, t0, horizon, points)
        state = check_state(state, "state")
        ext = coerce_ext(ext, self.params, field="ext")
        unc = uncertainty if uncertainty is not None else Uncertainty()
        if not isinstance(unc, Uncertainty):
            raise ParameterError("uncertainty", "must be an Uncertainty or None", uncertainty)
        rate = finite_scalar("rate", rate, nonneg=True)
        torque_rate = finite_scalar("torque_rate", torque_rate, nonneg=True)
        reasons = [f"uncertainty: {r}" for r in unc.beyond(self.uncertainty)]
        if rate > self.rate:
            reasons.append(f"force rate {rate:.4g} N/s > certified {self.rate:.4g} N/s")
        if torque_rate > self.torque_rate:
            reasons.append(f"torque rate {torque_rate:.4g} N·m/s > certified {self.torque_rate:.4g} N·m/s")
        if self.level <= 0:
            reasons.append(self.reason or "nothing certified")
        else:
            iv = reference_intervals(reference, self.params, t0=t0, horizon=horizon, points=points)
            reasons.extend(iv.reasons)
            if iv.jumps:
                reasons.append(f"the reference jumps at t = {iv.jumps[0][0]:.6g} s (the observed certificate takes "
                               "none)")
            if iv.proved:
                t = set_terms(self.params, iv, self.limits, self.uncertainty, self.rate, self.torque_rate, self.gains,
                              self.spin, self.level)
                if not t.within:
                    reasons.append(t.why)
                for name in ("eps0", "rate_f", "P", "b", "spin_in", "dhat", "dhat_w"):
                    if getattr(t, name) > getattr(self.terms, name) * (1 + 1e-12):
                        reasons.append(f"the reference needs {name} = {getattr(t, name):.4g} > certified "
                                       f"{getattr(self.terms, name):.4g}")
        from .backstepping import law
        d, dw = estimate(self.params.observer, self.params.mass, self.params.inertia, state.v, state.w, ext.obs)
        if float(jnp.max(jnp.abs(d))) > 0 or float(jnp.max(jnp.abs(dw))) > 0:
            reasons.append("the observer's estimate at t0 is not 0 (the certificate assumes d̂(t0) = 0)")
        spin = abs(float(np.asarray(self.params.e) @ np.asarray(state.w)))
        if spin > self.spin:
            reasons.append(f"|e·ω| = {spin:.6g} rad/s > certified {self.spin:.6g}")
        _, diag = law(self.params, state, ext, reference.reference(t0))
        V2 = float(diag.V)
        if V2 > self.start_level:
            reasons.append(f"V2 = {V2:.6g} > the certified start level {self.start_level:.6g}")
        return Coverage(not reasons, V2, tuple(reasons), self.scope)


def certify_observed(controller, limits: Limits, reference, uncertainty=None, *, rate=0.0, torque_rate=0.0, t0=0.0,
                     spin=0.0, start_level=START, horizon=None, points=8192) -> ObservedCertificate:
    """The certificate of the law with its observer (docs/bounded.md §12) for the applied ``reference``,
    every plant of ``uncertainty`` (an Uncertainty; None: nominal), ‖δ̇‖ ≤ ``rate`` N/s, ‖δ̇_ω‖ ≤
    ``torque_rate`` N·m/s, V2(t0) ≤ ``start_level`` (default 1e-24: the governor's start, V2 = 0 up to
    rounding) and |e·ω(t0)| ≤ ``spin``. Γ is the smallest
    candidate level on which the bound curve's peak stays strictly inside; level 0 and the reason if
    none. ParameterError naming a bad argument."""
    if not isinstance(limits, Limits):
        raise ParameterError("limits", "must be a tt.Limits", limits)
    gains = check_observed_scope(controller)
    unc = Uncertainty() if uncertainty is None else uncertainty
    if not isinstance(unc, Uncertainty):
        raise ParameterError("uncertainty", "must be a thrusttrack.laws.uncertainty.Uncertainty(...) or None",
                             uncertainty)
    rate = finite_scalar("rate", rate, nonneg=True)
    torque_rate = finite_scalar("torque_rate", torque_rate, nonneg=True)
    spin0 = finite_scalar("spin", spin, nonneg=True)
    start = finite_scalar("start_level", start_level, nonneg=True)
    t0, horizon, points = sampling(reference, t0, horizon, points)
    p = controller.params
    om = observed_maps(p, gains[0])
    iv = reference_intervals(reference, p, t0=t0, horizon=horizon, points=points)
    base = dict(uncertainty=unc, rate=rate, torque_rate=torque_rate, limits=limits, params=p, gains=gains, maps=om,
                extent=iv.extent, proved_all_t=iv.proved)
    if not iv.proved:
        return ObservedCertificate(0.0, spin0, start, None, None, reason="; ".join(iv.reasons), **base)
    if iv.jumps:
        return ObservedCertificate(0.0, spin0, start, None, None, reason=f"the reference jumps at t = "
                                   f"{iv.jumps[0][0]:.6g} s", **base)
    maps = error_maps(p)
    k = bound_constants(p, maps)
    top = float(np.max(iv.G_lo)) ** 2 / (2.0 * k.n1 ** 2)      # above it u_lo ≤ 0 somewhere: no bound
    kr = float(p.rate_damping)
    found, closest, why = None, np.inf, ""
    for level in top * 10.0 ** (-12.0 * np.arange(LEVELS) / (LEVELS - 1)):
        if level < start:
            break
        Om = spin0
        for _ in range(60):     # the least Ω with the spin inflow < k_r Ω (it grows with Ω)
            t = set_terms(p, iv, limits, unc, rate, torque_rate, gains, Om, level)
            if not np.isfinite(t.spin_in) or t.spin_in == 0 or t.spin_in < kr * Om or kr <= 0 or t.spin_in > 1e3 * kr:
                break
            Om = max(Om, 1.01 * t.spin_in / kr)
        if not (np.isfinite(t.spin_in) and (t.spin_in == 0 or t.spin_in < kr * Om)):
            why = why or t.why or f"no spin bound Ω is invariant at Γ = {level:.4g}"
            continue
        if not t.within:
            why = why or t.why
            continue
        eps_w = t.P if gains[1] is None else 2.0 * t.P + t.c_rate / gains[1]
        curve = bound_curve(np.sqrt(2.0 * start), om.alpha, om.a, gains[0], t.eps0, t.rate_f, t.b, gains[1], t.c, eps_w)
        ratio = curve.peak() / np.sqrt(2.0 * level)
        if ratio < 1.0:
            found = (level, Om, t, curve)
        elif ratio < closest:
            closest = ratio
            why = (f"the bound's peak √(2V2) ≤ {curve.peak():.4g} is {ratio:.3g}× √(2Γ) at Γ = {level:.4g} (the "
                   f"closest of the levels whose commands are within the limits)")
    if found is None:
        return ObservedCertificate(0.0, spin0, start, None, None,
                                   reason=f"{unc}: {why or 'no level certified'}", **base)
    level, Om, t, curve = found
    return ObservedCertificate(float(level), float(Om), start, curve, t, **base)


def largest_observed(controller, limits, reference, direction: Uncertainty, *, rate=0.0, torque_rate=0.0,
                     s_max=1e3, iterations=30, **kw) -> float:
    """The largest s (bisection on a log scale in [1e-9, ``s_max``]) with ``direction.scaled(s)`` and the
    rates times s certified by :func:`certify_observed`; 0 if none."""
    if not isinstance(direction, Uncertainty) or (direction.nominal and rate == 0 and torque_rate == 0):
        raise ParameterError("direction", "must be a non-nominal Uncertainty (the direction to scale)", direction)

    def ok(s):
        return certify_observed(controller, limits, reference, direction.scaled(s), rate=s * rate,
                                torque_rate=s * torque_rate, **kw).level > 0
    return largest_true(ok, 1e-9, float(s_max), iterations)


def best_gains(controller, limits, reference, direction: Uncertainty, gains, torque_gains=(None,), **kw):
    """The observer bandwidths chosen by the certificate: [(s, L, L_ω)] for every pair tried, the largest
    certified multiple s of ``direction`` first (``kw`` as :func:`largest_observed`)."""
    from .observer import Observer as _O
    out = []
    for L in gains:
        for Lw in torque_gains:
            ctrl = controller.with_params(observer=_O(gain=float(L), torque_gain=None if Lw is None else float(Lw)))
            out.append((largest_observed(ctrl, limits, reference, direction, **kw), float(L), Lw))
    return sorted(out, key=lambda x: -x[0])

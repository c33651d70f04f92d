"""Certified sampling at a real rate: the exact discrete-time map of the held loop
(docs/bounded.md §3.6).

The law is evaluated at t_k = t0 + k h; τ_k and ü_k are held over [t_k, t_k + h), the thrust
state follows u(s) = u_k + u̇_k s + ½ü_k s² (the plant may hold it over h_c ≤ h). Between
samples (docs/bounded.md §3.4 item 1) ż2 = g̈ − ȧ_d with g̈(t_k + s) = b_d(t_k) + r(s), so with
A_o = A − E2 L_b (the loop with g̈ frozen) the held loop is, exactly,

    ζ̇ = A_o ζ + E2 L_b ζ_k + E2 q(s) + E_v δa(s),   q(s) = r(s) − m (p_a⁽⁴⁾(t_k + s) − p_a⁽⁴⁾(t_k)),

and over one period ζ(t_k + s) = M(s) ζ_k + w(s) with M(s) = e^{A_o s} + ∫₀ˢ e^{A_o τ}dτ E2 L_b
(computed exactly, a matrix exponential) and
‖H^{1/2} w(s)‖ ≤ e^{a s}(s²/2 · (G3 + m P5) + s ‖H^{1/2}E_v‖ Δa), a = ‖H^{1/2}A_o H^{-1/2}‖,
|r(s)| ≤ s G3 (G3 ≥ ‖g⁽³⁾‖ under hold, :func:`thrusttrack.laws.hold.hold_terms`), P5 ≥ ‖p_a⁽⁵⁾‖.
With β = ‖H^{1/2} M(h) H^{-1/2}‖ (< 1 for the scenarios' gains at 10 Hz and 500 Hz):

    √(2 V2(t_{k+1})) ≤ β √(2 V2(t_k)) + W̄,     W̄ = e^{a h}(h²/2 (G3 + m P5) + h ‖H^{1/2}E_v‖ Δa),

and the spin: e·ω(t_{k+1}) = (1 − k_r h) e·ω(t_k) + ∫₀ʰ (h − s) e·ω̈ ds, |·| ≤ |1 − k_r h| Ω + h² W_dd / 2.
The bounds G3, W_dd, Δa are taken on the intersample set {V2 ≤ Γ_i, |e·ω| ≤ Ω_i}, Γ_i from
‖H^{1/2}M(s)H^{-1/2}‖ ≤ μ on [0, h] (a grid of s plus the Lipschitz bound ‖M'(s)‖_H ≤ e^{as}‖A‖_H)
and W̄, by a fixed point (the set assumed is the set proved, strictly).

Proved: the exact map and every inequality (triangle inequalities, the bounds of §3.2 and
§3.4 on the intersample set, first exit between samples); by induction the samples stay in
{V2 ≤ Γ, |e·ω| ≤ Ω} where the held commands are within the limits (the command bound of
§3.2 at the samples; the thrust between samples within the bound at Γ_i). Sampled: the
reference on the certificate's grid (windows of ±h), as in §3.3.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

from .._validate import finite_scalar
from ..errors import ParameterError
from ..plant import Limits
from .certificate import (Certificate, Coverage, ReferenceBounds, bound_constants, check_scope, command_bound,
                          decay_rate, error_maps, levels, sampling, within)
from .hold import hold_maps, hold_terms, window_max, window_min
from .bisect import largest_true

__all__ = ["SampledMaps", "sampled_maps", "DiscreteCertificate", "certify_sampled", "largest_certified_period",
           "remainder_bound"]

S_GRID = 64          # s-grid of the intersample bound μ
LEVELS = 241         # candidate levels Γ_top·10^(−12 j/240)


@dataclasses.dataclass(frozen=True)
class SampledMaps:
    """The held loop's exact linear part over one period h (module doc): M = M(h) (12, 12),
    beta = ‖M‖_H, mu ≥ max_{s ≤ h} ‖M(s)‖_H, a = ‖A_o‖_H, nHEv = ‖H^{1/2}E_v‖."""

    h: float
    M: np.ndarray
    beta: float
    mu: float
    a: float
    nHEv: float


def sampled_maps(params, h: float) -> SampledMaps:
    h = finite_scalar("sample_period", h, positive=True)
    maps = error_maps(params)
    hm = hold_maps(params, maps)
    E2 = np.vstack([np.zeros((9, 3)), np.eye(3)])
    Ao = hm.A - E2 @ maps.Lb
    w, U = np.linalg.eigh(maps.H)
    Hh, Hmh = U @ np.diag(w ** 0.5) @ U.T, U @ np.diag(w ** -0.5) @ U.T
    nH = lambda X: float(np.linalg.norm(Hh @ X @ Hmh, 2))  # noqa: E731
    aug = np.zeros((15, 15))
    aug[:12, :12] = Ao
    aug[:12, 12:] = E2

    def M(s):
        X = scipy.linalg.expm(aug * s)
        return X[:12, :12] + X[:12, 12:] @ maps.Lb
    a = nH(Ao)
    Mh = M(h)
    grid = max(nH(M(s)) for s in np.linspace(0.0, h, S_GRID + 1))
    mu = grid + 0.5 * (h / S_GRID) * np.exp(a * h) * nH(hm.A)
    return SampledMaps(h, Mh, nH(Mh), float(mu), a, hm.nHEv)


@dataclasses.dataclass(frozen=True)
class DiscreteCertificate(Certificate):
    """A :class:`Certificate` for the law sampled at exactly ``sample_period`` (module doc):
    ``hold_margin`` = W̄, ``hold_allowed`` = (1 − β)√(2Γ*); ``inter_level`` Γ_i and
    ``inter_spin`` Ω_i bound the state between samples; ``beta``, ``mu`` the linear part's norms."""

    beta: float = 0.0
    mu: float = 0.0
    inter_level: float = 0.0
    inter_spin: float = 0.0

    @property
    def claim(self) -> str:
        if self.level <= 0:
            return f"nothing certified ({self.scope}): {self.reason}"
        b = self.bound
        ts = self.samples.ts
        return (f"{self.scope} (exact discrete-time map): if V2(t0) ≤ {self.level:.6g} and |e·ω(t0)| ≤ {self.spin:.6g} "
                f"rad/s, at every sample V2 ≤ {self.level:.6g}, |e·ω| ≤ {self.spin:.6g} rad/s and the held commands "
                f"satisfy |τ_i| ≤ {np.array2string(self.peak_torque, precision=4)} N·m (limit "
                f"{np.array2string(np.asarray(self.limits.torque_max), precision=4)}), u ∈ [{b.thrust_lo.min():.4g}, "
                f"{b.thrust_hi.max():.4g}] N for t ∈ [{ts[0]:.6g}, {ts[-1]:.6g}] s; between samples V2 ≤ "
                f"{self.inter_level:.4g}: β√(2Γ*) + W̄ = {self.beta:.6g}·√(2Γ*) + {self.hold_margin:.4g} < √(2Γ*)")

    def covers(self, reference, state, ext, *, sample_period=None, **kw) -> Coverage:
        """As :meth:`Certificate.covers`, for this certificate's period exactly (another
        ``sample_period`` is reported not covered)."""
        h = self.sample_period if sample_period is None else finite_scalar("sample_period", sample_period, nonneg=True)
        cov = Certificate.covers(self, reference, state, ext, sample_period=min(h, self.sample_period), **kw)
        if h != self.sample_period:
            return Coverage(False, cov.V2, cov.reasons + (f"sample period {h:.6g} s ≠ the certified {self.sample_period:.6g} s "
                                                          "(the discrete certificate is for one period)",), cov.scope)
        return cov


def _inter(k, hm, p, sm, win, level, om, h, hc):
    """The intersample set (Γ_i, Ω_i) and W̄, W_dd on it for samples in {V2 ≤ level, |e·ω| ≤ om}:
    a strict fixed point (module doc), or None."""
    E = np.exp(sm.a * h)
    gi, oi = (1.05 * sm.mu) ** 2 * level, 1.05 * om
    for _ in range(40):
        t = hold_terms(k, hm, p.inertia, *win, oi, gi, h, hc)
        wbar = E * (0.5 * h * h * (np.max(t.g3) + k.m * np.max(win[4])) + h * sm.nHEv * np.max(t.accel))
        wdd = float(np.max(t.wdd))
        if not (np.isfinite(wbar) and np.isfinite(wdd)):
            return None
        rho_i = sm.mu * np.sqrt(2.0 * level) + wbar
        om_i = om + 0.5 * h * h * wdd
        if rho_i < np.sqrt(2.0 * gi) and om_i < oi:
            return gi, oi, float(wbar), wdd
        gi, oi = max(gi, 0.5 * (1.02 * rho_i) ** 2), max(oi, 1.02 * om_i)
    return None


def _windows(rb, h):
    wn = int(np.ceil(h / float(rb.ts[1] - rb.ts[0])))
    return (window_min(rb.G, wn), window_max(rb.G, wn), window_max(rb.jerk, wn), window_max(rb.snap, wn),
            window_max(rb.snap5, wn))


def remainder_bound(controller, reference, sample_period, level, spin, *, thrust_period=0.0, t0=0.0, horizon=None,
                    points=8192):
    """(W̄, Γ_i, Ω_i): the bound ‖H^{1/2}(ζ(t_{k+1}) − M(h)ζ(t_k))‖ ≤ W̄ for samples in {V2 ≤ level,
    |e·ω| ≤ spin} and the intersample set (module doc); None when the fixed point fails."""
    check_scope(controller)
    t0, horizon, points = sampling(reference, t0, horizon, points)
    h = finite_scalar("sample_period", sample_period, positive=True)
    p = controller.params
    maps = error_maps(p)
    rb = ReferenceBounds.of(reference, p, t0=t0, horizon=horizon, points=points, fifth=True)
    got = _inter(bound_constants(p, maps), hold_maps(p, maps), p, sampled_maps(p, h), _windows(rb, h),
                 finite_scalar("level", level, nonneg=True), finite_scalar("spin", spin, nonneg=True), h,
                 finite_scalar("thrust_period", thrust_period, nonneg=True))
    return None if got is None else (got[2], got[0], got[1])


def certify_sampled(controller, limits: Limits, reference, sample_period, *, thrust_period=0.0, t0=0.0, spin=0.0,
                    horizon=None, points=8192) -> DiscreteCertificate:
    """The certificate of the law sampled every ``sample_period`` s with τ, ü held (``thrust_period``:
    the plant's thrust held over that interval, ≤ h), by the exact map over one period (module
    doc): Γ* the largest candidate level below the command bound's that passes, else level 0
    and the reason. ParameterError naming a bad argument, as :func:`certify`."""
    if not isinstance(limits, Limits):
        raise ParameterError("limits", "must be a tt.Limits", limits)
    check_scope(controller)
    t0, horizon, points = sampling(reference, t0, horizon, points)
    spin0 = finite_scalar("spin", spin, nonneg=True)
    h = finite_scalar("sample_period", sample_period, positive=True)
    hc = finite_scalar("thrust_period", thrust_period, nonneg=True)
    if hc > h:
        raise ParameterError("thrust_period", f"must be ≤ sample_period = {h:g} s", hc)
    p = controller.params
    kr = float(p.rate_damping)
    if not 0 < kr * h < 2:
        raise ParameterError("controller.rate_damping", f"the discrete spin map needs 0 < k_r h < 2 (k_r h = {kr * h:g})", kr)
    maps = error_maps(p)
    k = bound_constants(p, maps)
    hm = hold_maps(p, maps)
    sm = sampled_maps(p, h)
    rb = ReferenceBounds.of(reference, p, t0=t0, horizon=horizon, points=points, fifth=True)
    win = _windows(rb, h)
    contraction = abs(1.0 - kr * h)
    shrink = 1.0 - sm.beta

    def inter(level, om):
        return _inter(k, hm, p, sm, win, level, om, h, hc)

    top = float(np.min(levels(k, rb, spin0, limits))) if sm.beta < 1 else 0.0
    reason, best = "", None
    for level in (top * 10.0 ** (-12.0 * np.arange(LEVELS) / (LEVELS - 1)) if top > 0 else []):
        om, got = spin0, None
        for _ in range(30):     # the least Ω the spin map keeps: |1 − k_r h|Ω + h² W_dd/2 < Ω
            got = inter(level, om)
            if got is None:
                break
            need = 0.5 * h * h * got[3] / (1.0 - contraction)
            if need < om or (need == 0 and om == 0):
                break
            om, got = 1.02 * need, None
        if got is None:
            continue
        gi, oi, wbar, _ = got
        bi = command_bound(k, win[0], win[2], win[3], oi, gi)
        thrust_ok = bool(np.all(bi.thrust_lo >= float(limits.thrust_min)) & np.all(bi.thrust_hi <= float(limits.thrust_max)))
        if not (thrust_ok and within(command_bound(k, rb.G, rb.jerk, rb.snap, om, level), limits).all()):
            continue
        allowed = shrink * np.sqrt(2.0 * level)
        if wbar < allowed:
            bound = command_bound(k, rb.G, rb.jerk, rb.snap, om, level)
            return DiscreteCertificate(limits, float(level), om, rb, bound, decay_rate(p), maps, p, "", h, hc, wbar,
                                       float(allowed), beta=sm.beta, mu=sm.mu, inter_level=gi, inter_spin=oi)
        if best is None or wbar / allowed < best[0]:
            best = (wbar / allowed, level, wbar, allowed)
    if sm.beta >= 1:
        reason = (f"sampled at h = {h:.6g} s: the exact linear map is not a contraction of V2 "
                  f"(β = ‖M(h)‖_H = {sm.beta:.6g} ≥ 1)")
    elif top <= 0:
        reason = "even V2 = 0 exceeds the limits somewhere on the grid (§3.3)"
    elif best is None:
        reason = f"sampled at h = {h:.6g} s: no level up to {top:.4g} keeps the intersample set, the spin and the box"
    else:
        reason = (f"sampled at h = {h:.6g} s: W̄ exceeds (1 − β)√(2Γ) at every level up to {top:.4g} (β = {sm.beta:.6g}); "
                  f"closest at Γ = {best[1]:.4g}: W̄ = {best[2]:.4g} is {best[0]:.3g}× (1 − β)√(2Γ) = {best[3]:.4g}")
    bound = command_bound(k, rb.G, rb.jerk, rb.snap, spin0, 0.0)
    return DiscreteCertificate(limits, 0.0, spin0, rb, bound, decay_rate(p), maps, p, reason, h, hc, beta=sm.beta,
                               mu=sm.mu)


def largest_certified_period(controller, limits: Limits, reference, *, thrust_period=0.0, h_max=1.0, iterations=20,
                             **kw) -> float:
    """The largest h (bisection on a log scale in [1e-6, ``h_max``]) that :func:`certify_sampled`
    certifies (``thrust_period`` = min(it, h)); 0 if none. Assumes the certified periods form an interval."""
    h_max = finite_scalar("h_max", h_max, positive=True)

    def ok(h):
        return certify_sampled(controller, limits, reference, h, thrust_period=min(float(thrust_period), h), **kw).level > 0
    return largest_true(ok, 1e-6, h_max, iterations)

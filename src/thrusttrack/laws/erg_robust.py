"""The feedback governor's robust threshold: Γ̃(L), L = max(V2, ℓ_d), built on a declared
uncertainty (docs/bounded.md §11.2).

Under a plant of the declared set (laws/uncertainty.py) the law's V2 may grow:
V̇2 ≤ −αV2 + √(2V2)·N(V2, Γ, Ω) while the chain is in {V_c ≤ Γ} and |e·ω| ≤ Ω (§3.5 step 3; N
grows with V2 and with Γ, the chain's ellipsoid bounds on the applied reference). On a geometric
grid of V2 levels ℓ_0 < … < ℓ_K, per interval (ℓ_k, ℓ_k+1] the largest chain level Γ_k (bisection
on √Γ; every condition is monotone in Γ) with

    (a) the command bound of §3.2 at level ℓ_k+1, G ∈ [‖f‖ − m a√Γ, ‖f‖ + m a√Γ], j√Γ, s√Γ, spin Ω:
        within the limits;
    (b) N(ℓ_k+1, Γ, Ω) < α·√(ℓ_k/2)      (so V̇2 < 0 at every V2 ∈ [ℓ_k, ℓ_k+1]);
    (c) Ω_u(ℓ_k+1, Γ, Ω) ≤ k_r·Ω         (so |e·ω| ≤ Ω stays; Ω_u = 0 needs nothing).

Each bound is monotone in the level, so the interval's conditions hold at every V2 in it. The
budget ℓ_d is the node with the largest Γ_k; from it the node values are the running minimum
Γ̃(ℓ_i) = min_{d ≤ k ≤ i} Γ_k, and Γ̃ is the linear interpolation of the nodes (continuous,
non-increasing, below every Γ_k of its interval), 0 beyond ℓ_K. :func:`robust_threshold` is
elementwise JAX (the generated C prints it as it is).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..errors import ParameterError
from .certificate import command_bound, decay_rate, within
from .hold import hold_maps
from .certificate import error_maps
from .uncertainty import accel_constants, uncertainty_terms

__all__ = ["NODES", "robust_table", "robust_threshold"]

NODES = 97            # V2 levels ℓ_top·10^(−12 i/96)
_BISECT = 60


def _top_level(k, F, spin, limits):
    """The largest V2 whose command bound with the chain at rest (G = ‖f‖, no jerk, snap) is within the limits."""
    G = np.array([F])
    if not within(command_bound(k, G, 0.0, 0.0, spin, 0.0), limits).all():
        return 0.0
    lo, hi = 0.0, F / k.n1
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        ok = within(command_bound(k, G, 0.0, 0.0, spin, 0.5 * mid * mid), limits).all()
        lo, hi = (mid, hi) if ok else (lo, mid)
    return 0.5 * lo * lo


def robust_table(params, ep, unc):
    """(levels (K'+1,), values (K'+1,)) from the budget ℓ_d on (module doc), as NumPy float64 arrays."""
    k, c, lim = ep.k, ep.chain, ep.limits
    F = float(np.linalg.norm(np.asarray(ep.f)))
    spin = float(ep.spin)
    alpha = decay_rate(params)
    nHEv = hold_maps(params, error_maps(params)).nHEv
    consts = accel_constants(params, unc)
    kr = float(params.rate_damping)
    top = _top_level(k, F, spin, lim)
    if top <= 0:
        raise ParameterError("ERG.uncertainty", "even V2 = 0 with the chain at rest exceeds the limits", str(unc))
    lv = top * 10.0 ** (-12.0 * np.arange(NODES)[::-1] / (NODES - 1))

    def ok(r, l_lo, l_hi):
        G_lo, G_hi = F - k.m * c.a * r, F + k.m * c.a * r
        b_lo = command_bound(k, G_lo, c.j * r, c.s * r, spin, l_hi)
        b_hi = command_bound(k, G_hi, c.j * r, c.s * r, spin, l_hi)
        if not (np.all(b_lo.torque <= np.asarray(lim.torque_max)) and b_lo.thrust_lo >= float(lim.thrust_min)
                and b_hi.thrust_hi <= float(lim.thrust_max)):
            return False
        t = uncertainty_terms(k, nHEv, params.inertia, unc, consts, G_lo, G_hi, c.j * r, c.s * r, spin, l_hi)
        sr = float(np.max(t.spin_rate))
        return bool(np.max(t.N) < alpha * np.sqrt(l_lo / 2.0)) and (sr == 0.0 or sr <= kr * spin)

    gam = np.zeros(NODES - 1)
    best = (np.inf, 0.0)
    for i in range(NODES - 1):
        if not ok(0.0, lv[i], lv[i + 1]):
            t = uncertainty_terms(k, nHEv, params.inertia, unc, consts, F, F, 0.0, 0.0, spin, lv[i + 1])
            ratio = float(np.max(t.N)) / (alpha * np.sqrt(lv[i] / 2.0))
            if ratio < best[0]:
                best = (ratio, lv[i])
            continue
        lo, hi = 0.0, F / (k.m * c.a)
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid, lv[i], lv[i + 1]) else (lo, mid)
        gam[i] = lo * lo
    d = int(np.argmax(gam))
    if not gam[d] > 0:
        raise ParameterError("ERG.uncertainty", f"no V2 budget keeps the commands within the limits and V2's set "
                             f"invariant under {unc}: closest at V2 = {best[1]:.4g}, where N is {best[0]:.3g}× "
                             f"α·√(V2/2) with the chain at rest", str(unc))
    values = np.minimum.accumulate(gam[d:])
    return np.asarray(lv[d:], dtype=np.float64), np.concatenate([values, [0.0]])[:len(lv) - d]


def robust_threshold(table, V2):
    """Γ̃(max(V2, ℓ_d)) (pure, elementwise JAX): the linear interpolation of the nodes, 0 beyond the last."""
    levels, values = (jnp.asarray(x) for x in table)
    L = jnp.maximum(V2, levels[0])
    frac = jnp.clip((L - levels[:-1]) / (levels[1:] - levels[:-1]), 0.0, 1.0)
    g = values[0] + jnp.sum(frac * (values[1:] - values[:-1]))
    return jnp.where(L <= levels[-1], g, 0.0)

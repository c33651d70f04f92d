"""A sequence of certified plans: the governor's rate σ raised as the certified margin frees up
(docs/bounded.md §4.1).

The plan of :meth:`~thrusttrack.laws.governor.Governor.plan` keeps one σ for the whole flight,
and that σ is set by the worst instant of the manoeuvre (the early swing of the thrust axis).
Here the governor re-plans at given times t_1 < … < t_K after t0: at t_k the chain's state
ξ = (c, ċ, c̈, c⁽³⁾)(t_k) of the running segment is taken as the initial state of a new chain
with the largest σ_k (≥ the running one) whose own plan from t_k is certified (the proved
bound at V2 = 0 screened on the plan's grid, then :func:`~thrusttrack.laws.certificate.certify`
from t_k on, for all t ≥ t_k); when none is, the running σ continues.

Proof (nominal model, continuous time). On [t_k, t_{k+1}) the applied reference is segment k's
GovernedReference, whose certificate (level Γ_k, spin Ω) says: if V2(t_k) ≤ Γ_k and
|e·ω(t_k)| ≤ Ω, the unclipped commands are within the limits and V2 does not increase while
that reference is applied. At t_{k+1} the new chain starts from the old one's state, so
p_a … p_a⁽³⁾ are continuous (only p_a⁽⁴⁾, i.e. the feed-forward, jumps) and so is ζ; its
rounding-size jumps are charged to √(2V2) by the jump map of §10 (growth Σ‖H^{1/2}EΔr_k‖).
|e·ω| does not increase. Induction: if √(2V2(t0)) + growth ≤ √(2 min_k Γ_k) and
|e·ω(t0)| ≤ Ω, every segment starts inside its certified set, so the commands are within the
limits for all t ≥ t0 and V2 never increases (first-exit argument on each segment).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .._validate import finite_scalar
from ..body import validate_state
from ..errors import ParameterError
from .certificate import certify, error_maps
from .governor import (GovernedReference, Governor, Plan, correction_cubic, correction_cubics, correction_derivatives, screen_batch,
                       screen_flat, screen_grid)
from .horizon import jump_map

__all__ = ["ScheduledReference", "ScheduledCertificate", "ScheduledGovernor", "replan_batch", "check_replan"]

COARSE = 256   # first screening stage: about this many of the grid's times


@pytree_dataclass
class ScheduledReference(GovernedReference):
    """The applied reference of a sequence of plans: p_d + c_k on [starts[k], starts[k+1]),
    c_k(t) = e^{−σ_k(t − starts[k])} q_k(t − starts[k]) (segment 0 also before starts[1]).

    The GovernedReference fields (sigma, q, t0) are segment 0's; sigmas (K,) 1/s, qs (K, 4, 3)
    (:func:`~thrusttrack.laws.governor.correction_cubic` of each segment), starts (K,) s,
    strictly increasing, starts[0] = t0.
    """

    sigmas: object = None
    qs: object = None
    starts: object = None

    def __post_init__(self):
        super().__post_init__()
        s = np.asarray(self.sigmas, dtype=float)
        q = np.asarray(self.qs, dtype=float)
        st = np.asarray(self.starts, dtype=float)
        K = s.size
        if s.ndim != 1 or K == 0 or not np.all(np.isfinite(s)) or not np.all(s > 0):
            raise ParameterError("ScheduledReference.sigmas", "must be a non-empty list of rates > 0 (1/s)", self.sigmas)
        if q.shape != (K, 4, 3) or not np.all(np.isfinite(q)):
            raise ParameterError("ScheduledReference.qs", f"must be a finite ({K}, 4, 3) array", self.qs)
        if st.shape != (K,) or not np.all(np.isfinite(st)) or not np.all(np.diff(st) > 0) or st[0] != float(self.t0):
            raise ParameterError("ScheduledReference.starts", f"must be {K} strictly increasing times starting at t0", self.starts)
        for name, v in (("sigmas", s), ("qs", q), ("starts", st)):
            object.__setattr__(self, name, jnp.asarray(v))

    def _active(self, t):
        """(K,) bool: the one segment in force at t."""
        t = jnp.asarray(t, dtype=float)
        K = self.starts.shape[-1]
        after = [t >= self.starts[k] for k in range(1, K)]       # segment 0 is in force before starts[1] too
        yes = jnp.asarray(True)
        return jnp.stack([jnp.logical_and(yes if k == 0 else after[k - 1], yes if k == K - 1 else jnp.logical_not(after[k]))
                          for k in range(K)])

    def correction_derivatives(self, t, order: int = 4):
        """(order+1, 3): c(t) … c⁽ᵒʳᵈᵉʳ⁾(t), closed form (Leibniz) of the segment in force."""
        on = self._active(t)
        tau = jnp.where(on, jnp.asarray(t, dtype=float) - self.starts, 0.0)   # inactive segments at τ = 0: no overflow
        d = jax.vmap(lambda s, q, x: correction_derivatives(s, q, x[None])[0])(self.sigmas, self.qs, tau)   # (K, 5, 3)
        return jnp.sum(jnp.where(on[:, None, None], d, 0.0), axis=0)[:order + 1]

    def correction(self, t):
        return self.correction_derivatives(t, 0)[0]

    def derivatives(self, t):
        return self.desired.derivatives(t) + self.correction_derivatives(t, 4)

    def segment(self, k: int) -> GovernedReference:
        """Segment k as a plan of its own (valid from starts[k] on)."""
        return GovernedReference(self.desired, float(self.sigmas[k]), np.asarray(self.qs[k]), float(self.starts[k]))


@dataclasses.dataclass(frozen=True)
class ScheduledCertificate:
    """The certificate of a :class:`ScheduledReference`: one Certificate per segment (each for
    all t ≥ its start), ``growth`` the charge of the switches' rounding jumps to √(2V2).
    ``level`` = the largest V2(t0) covered: (√(2 min Γ_k) − growth)²/2 (0 if none)."""

    segments: tuple
    starts: tuple
    sigmas: tuple
    growth: float
    level: float
    spin: float
    reason: str = ""

    @property
    def claim(self) -> str:
        if self.level <= 0:
            return f"not certified: {self.reason}"
        sig = ", ".join(f"{s:.3g}" for s in self.sigmas)
        return (f"a sequence of {len(self.segments)} certified plans (σ = {sig} 1/s from t = "
                f"{', '.join(f'{t:.6g}' for t in self.starts)} s): if V2(t0) ≤ {self.level:.4g} and |e·ω(t0)| ≤ "
                f"{self.spin:.4g} rad/s, the unclipped commands are within the limits for all t ≥ t0 and V2 does not "
                f"increase; per segment: " + " | ".join(c.claim for c in self.segments))

    @property
    def scope(self) -> str:
        return self.segments[0].scope

    def covers(self, reference, state, ext, **kw):
        """Coverage of (reference, state, ext) at t0: the first segment's coverage, with V2(t0) at or
        below ``level`` (the switches' charge and every later segment's level included)."""
        first = self.segments[0]
        seg0 = reference.segment(0) if isinstance(reference, ScheduledReference) else reference
        cov = first.covers(seg0, state, ext, **kw)
        reasons = list(cov.reasons)
        if not isinstance(reference, ScheduledReference) or len(reference.starts) != len(self.starts) or \
                not np.allclose(np.asarray(reference.starts), self.starts, rtol=0, atol=0):
            reasons.append("the reference is not this certificate's schedule")
        if self.level <= 0 or cov.V2 > self.level:
            reasons.append(f"V2 = {cov.V2:.6g} > the schedule's level {self.level:.6g} (min over its "
                           f"{len(self.segments)} segments, switches charged {self.growth:.3g})")
        return type(cov)(not reasons, cov.V2, tuple(reasons), cov.scope)


def check_replan(times, sample_period=0.0) -> tuple:
    """The re-plan times (s after t0): strictly increasing, > 0, finite; continuous time only
    (ParameterError naming ``Governor.replan``)."""
    ts = np.asarray(times, dtype=float).ravel()
    if ts.size and (not np.all(np.isfinite(ts)) or not np.all(ts > 0) or not np.all(np.diff(ts) > 0)):
        raise ParameterError("Governor.replan", "must be strictly increasing times > 0 (s after t0)", times)
    if ts.size and finite_scalar("Governor.sample_period", sample_period, nonneg=True) > 0:
        raise ParameterError("Governor.replan", "the sequence of plans is certified in continuous time only "
                             "(sample_period = 0)", times)
    return tuple(float(x) for x in ts)


def _growth(params, H, segs) -> float:
    """Σ‖H^{1/2} E Δr‖ over the switches of the GovernedReference segments ``segs`` (Δr: p … p⁽³⁾
    of the new segment at its start minus the running one's there, closed form; p_d cancels)."""
    E = jump_map(params)
    w, U = np.linalg.eigh(H)
    Hh = U @ np.diag(w ** 0.5) @ U.T
    out = 0.0
    for a, b in zip(segs, segs[1:]):
        tau = jnp.asarray([float(b.t0) - float(a.t0)])
        before = np.asarray(correction_derivatives(float(a.sigma), jnp.asarray(a.q), tau))[0, :4]
        after = np.asarray(correction_derivatives(float(b.sigma), jnp.asarray(b.q), jnp.zeros(1)))[0, :4]
        out += float(np.linalg.norm(Hh @ E @ (after - before).reshape(12)))
    return out


def replan_batch(governor: Governor, controller, plans, times, *, spins, t0=0.0, points=None) -> list:
    """Each Plan of ``plans`` (None stays None) turned into a sequence of plans re-planned at
    t0 + ``times``: a Plan whose reference is a :class:`ScheduledReference` (K = len(times) + 1
    segments, the same K for every case) and whose certificate is a :class:`ScheduledCertificate`.
    ``spins``: |e·ω(t0)| per case (the certified spin bound of every segment); ``points``: the
    segments' certificate grid (default: the governor's)."""
    points = governor.points if points is None else points
    times = check_replan(times, governor.sample_period)
    if not times:
        return list(plans)
    sig = np.asarray(governor.sigmas, dtype=float)
    params = controller.params
    H = error_maps(params).H
    live = [i for i, p in enumerate(plans) if p is not None]
    segs = {i: [plans[i].reference] for i in live}
    certs = {i: [plans[i].certificate] for i in live}
    desired = plans[live[0]].reference.desired if live else None
    for dt_k in times:
        tk = float(t0) + dt_k
        B = len(live)
        if not B:
            break
        xis, cands = [], []
        for i in live:
            cur = segs[i][-1]
            xi = np.asarray(correction_derivatives(float(cur.sigma), jnp.asarray(cur.q),
                                                   jnp.asarray([tk - float(cur.t0)])))[0, :4]
            xis.append(xi)
            cands.append(sig[sig > float(cur.sigma)])
        width = max(1, max(c.size for c in cands))
        S = np.full((B, width), sig[0])
        Q = np.zeros((B, width, 4, 3))
        ok_pad = np.zeros((B, width), dtype=bool)
        for b, (xi, c) in enumerate(zip(xis, cands)):
            S[b, :c.size] = c
            if c.size:
                Q[b, :c.size] = correction_cubics(c, xi[None])[0]
            ok_pad[b, :c.size] = True
        sp = np.asarray([spins[i] for i in live], dtype=float)
        fine = screen_grid(sig, tk, governor.screen_points)
        stride = max(1, fine.size // COARSE)
        coarse = screen_batch(controller, governor.limits, desired, S, Q, sp, fine[::stride], t0=tk) & ok_pad
        order = {b: list(np.nonzero(coarse[b])[0]) for b in range(B)}     # σ descending: fastest first
        pos = dict.fromkeys(range(B), 0)
        chosen = {}
        want = 4
        open_ = [b for b in range(B) if order[b]]
        while open_:
            pairs = [(b, k) for b in open_ for k in order[b][pos[b]:pos[b] + want]]
            bb = np.array([x[0] for x in pairs])
            kk = np.array([x[1] for x in pairs])
            good = screen_flat(controller, governor.limits, desired, S[bb, kk], Q[bb, kk], sp[bb], fine, t0=tk)
            nxt = []
            for b in open_:
                mine = [(k, g) for (b2, k), g in zip(pairs, good) if b2 == b]
                for k, g in mine:
                    if not g:
                        continue
                    ref = GovernedReference(desired, float(S[b, k]), Q[b, k], tk)
                    cert = certify(controller, governor.limits, ref, t0=tk, spin=sp[b], horizon=governor.horizon,
                                   points=points)
                    if cert.level > 0:
                        chosen[b] = (ref, cert)
                        break
                pos[b] += len(mine)
                if b not in chosen and pos[b] < len(order[b]):
                    nxt.append(b)
            open_ = nxt
            want *= 4
        for b, i in enumerate(live):
            if b in chosen:
                ref, cert = chosen[b]
            else:    # no faster σ certified: the running chain continues (the same plan, re-started at t_k)
                cur = segs[i][-1]
                ref = GovernedReference(desired, float(cur.sigma), np.asarray(correction_cubic(float(cur.sigma), xis[b])), tk)
                cert = certs[i][-1]
            segs[i].append(ref)
            certs[i].append(cert)
    out = list(plans)
    for i in live:
        rs = segs[i]
        sched = ScheduledReference(desired, float(rs[0].sigma), np.asarray(rs[0].q), float(rs[0].t0),
                                   sigmas=[float(r.sigma) for r in rs], qs=np.stack([np.asarray(r.q) for r in rs]),
                                   starts=[float(r.t0) for r in rs])
        grow = _growth(params, H, rs)
        low = min(float(c.level) for c in certs[i])
        room = np.sqrt(2.0 * low) - grow
        level = 0.5 * room * room if room > 0 else 0.0
        reason = "" if level > 0 else f"the switches' charge {grow:.3g} exceeds √(2 min Γ_k) = {np.sqrt(2 * low):.3g}"
        cert = ScheduledCertificate(tuple(certs[i]), tuple(float(r.t0) for r in rs), tuple(float(r.sigma) for r in rs),
                                    grow, level, float(spins[i]), reason)
        pl = plans[i]
        if level <= 0:
            raise ParameterError("Governor.replan", f"the sequence of plans is not certified: {reason}", times)
        out[i] = Plan(controller.with_params(trajectory=sched), sched, pl.ext0, cert)
    return out


@dataclasses.dataclass(frozen=True)
class ScheduledGovernor:
    """A :class:`~thrusttrack.laws.governor.Governor` that re-plans at t0 + ``replan`` (s):
    :meth:`plan` and :meth:`plan_batch` as the Governor's, each plan then raised segment by
    segment (:func:`replan_batch`), each segment certified on ``points`` samples of its own
    horizon (25/σ + 60 s; 2048 by default). Other attributes are the wrapped governor's."""

    governor: Governor
    replan: tuple
    points: int = 2048

    def __post_init__(self):
        if not isinstance(self.governor, Governor):
            raise ParameterError("governor", "must be a thrusttrack.laws.governor.Governor", self.governor)
        object.__setattr__(self, "replan", check_replan(self.replan, self.governor.sample_period))
        if isinstance(self.points, bool) or not isinstance(self.points, (int, np.integer)) or self.points < 2:
            raise ParameterError("ScheduledGovernor.points", "must be an integer ≥ 2", self.points)

    def __getattr__(self, name):
        if name in ("governor", "replan", "points"):
            raise AttributeError(name)
        return getattr(self.governor, name)

    def plan_batch(self, controller, states0, *, t0=0.0) -> list:
        states0 = [validate_state(s) for s in states0]
        plans = self.governor.plan_batch(controller, states0, t0=t0)
        e = np.asarray(controller.params.e)
        spins = [abs(float(e @ np.asarray(s.w))) for s in states0]
        return replan_batch(self.governor, controller, plans, self.replan, spins=spins, t0=t0, points=self.points)

    def plan(self, controller, state0, *, t0=0.0) -> Plan:
        """:meth:`Governor.plan` with the re-plans (ParameterError ``Governor.sigmas`` when no first plan)."""
        plan = self.plan_batch(controller, [state0], t0=t0)[0]
        if plan is None:
            raise ParameterError("Governor.sigmas", "no candidate (σ, u0) is certified for this initial state "
                                 f"(σ down to {self.governor.sigmas[-1]:g} 1/s)", self.governor.sigmas)
        return plan

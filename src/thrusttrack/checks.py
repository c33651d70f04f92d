"""Host-side checks made once before a run: the reference and the step size."""

from __future__ import annotations

import warnings

import numpy as np

from .errors import ParameterError
from .laws.matrices import A_MATRIX, b_matrix

__all__ = ["check_reference", "error_dynamics_matrix", "fastest_rate", "check_step"]

# RK4 is stable on the real axis for |λ dt| < 2.785; it is *accurate* (relative
# error per step of λ-mode ≈ (λdt)⁵/120 < 3e-4) for |λ dt| ≤ 0.5.
STEP_ACCURACY = 0.5


def check_reference(trajectory, t0: float, t_final: float, field: str = "trajectory") -> None:
    """The reference must give finite (5, 3) derivatives and a finite (3, 3) heading."""
    for t in (t0, 0.5 * (t0 + t_final), t_final):
        ref = _compiled_reference(trajectory, t)
        if ref is None:   # evaluated op by op: the reference's own error, if any
            try:
                ref = trajectory.reference(t)
            except ParameterError:
                raise
            except Exception as exc:  # a user function failing under JAX
                raise ParameterError(field, f"reference(t={t:g}) failed: {type(exc).__name__}: {exc}") from None
        p, h = np.asarray(ref.p), np.asarray(ref.h)
        if p.shape != (5, 3):
            raise ParameterError(field, f"must give p_d and 4 derivatives, shape (5, 3); gave {p.shape} at t = {t:g}")
        if h.shape != (3, 3):
            raise ParameterError(field, f"heading must give h_d and 2 derivatives, shape (3, 3); gave {h.shape} at t = {t:g}")
        if not np.all(np.isfinite(p)):
            bad = int(np.argwhere(~np.isfinite(p))[0][0])
            raise ParameterError(field, f"p_d's derivative of order {bad} is not finite at t = {t:g} (needs 4 finite derivatives)")
        if not np.all(np.isfinite(h)):
            raise ParameterError(field, f"the heading reference is not finite at t = {t:g}")


_REFERENCE_JIT: list = []
_REGISTERED: list = []


def _compiled_reference(trajectory, t):
    """trajectory.reference(t) by one compiled call (compiled once per trajectory structure;
    op by op it is ~100 JAX dispatches), or None if that fails (the caller then evaluates it
    op by op for the error it gives)."""
    import jax   # not at import: the command line's quick commands do not load JAX

    if not _REFERENCE_JIT:
        if not _REGISTERED:
            from .compile_cache import register
            _REGISTERED.append(register(_REFERENCE_JIT.clear))   # clear_caches() gives its programs back
        _REFERENCE_JIT.append(jax.jit(lambda tr, s: tr.reference(s)))
    try:
        return _REFERENCE_JIT[0](trajectory, float(t))
    except ParameterError:
        raise
    except Exception:
        return None


def error_dynamics_matrix(params) -> np.ndarray:
    """The nominal law's error dynamics, linear and time-invariant in (z0, z1, z2):

        ż0 = (A − BK) z0 + B z1,  ż1 = −BᵀP z0 − k1 z1 + z2,  ż2 = −z1 − k2 z2.
    """
    m = float(params.mass)
    K, P = np.asarray(params.K), np.asarray(params.P)
    k1, k2 = float(params.k1), float(params.k2)
    A, B = A_MATRIX, b_matrix(m)
    I, Z = np.eye(3), np.zeros((3, 3))
    return np.block([
        [A - B @ K, B, np.zeros((6, 3))],
        [-B.T @ P, -k1 * I, I],
        [np.zeros((3, 6)), -I, -k2 * I],
    ])


def fastest_rate(params) -> float:
    """|λ|max of the error dynamics, of the heading loop when it is on, and of the disturbance
    observer's estimation error (its poles −L, −L_ω) when there is one (1/s)."""
    lam = np.abs(np.linalg.eigvals(error_dynamics_matrix(params)))
    rates = [float(np.max(lam)), float(params.rate_damping)]
    h = getattr(params, "heading", None)
    if h is not None:
        kphi, ks = float(h.kphi), float(h.ks)
        rates.append(float(np.max(np.abs(np.linalg.eigvals(np.array([[-kphi, 1.0], [-1.0, -ks]]))))))
    obs = getattr(params, "observer", None)
    if obs is not None:
        rates.append(float(np.max(np.asarray(obs.gain))))
        if obs.torque_gain is not None:
            rates.append(float(np.max(np.asarray(obs.torque_gain))))
    return max(rates)


def check_step(params, dt: float, control_rate=None) -> float | None:
    """Warn (with the numbers) when the step is too long for the fastest closed-loop mode."""
    try:
        rate = fastest_rate(params)
    except (AttributeError, TypeError):
        return None  # not a backstepping law: nothing to say
    period = dt if control_rate is None else 1.0 / float(control_rate)
    if rate * period > STEP_ACCURACY:
        what = "dt" if control_rate is None else "the control period 1/control_rate"
        warnings.warn(
            f"{what} = {period:.3g} s is long for the fastest closed-loop mode |λ| = {rate:.3g} 1/s "
            f"(|λ|·{what} = {rate * period:.2f} > {STEP_ACCURACY}); RK4 loses accuracy and becomes unstable at 2.79. "
            f"Use a step ≤ {STEP_ACCURACY / rate:.3g} s.",
            stacklevel=3,
        )
    return rate

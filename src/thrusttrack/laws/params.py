"""Parameter pytrees of the tracking law: the vehicle, the gains, the options.

Everything here is an immutable JAX pytree, so a law with different parameter
values reuses the same compiled code, and ``vmap`` can batch over any leaf.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .._validate import finite_scalar
from ..errors import ParameterError

__all__ = ["Redesign", "Heading", "LawParams"]


@pytree_dataclass(meta=("eta_fns",))
class Redesign:
    """Lyapunov-redesign terms of §IV (corrected, errata 14–17), with smooth boundary layers.

    Parameters
    ----------
    eta : 4 entries (η0, η1, η2, η3)
        Bounds η0, η1, η2 ≥ ρ on the unknown force (N), η3 ≥ ρ_ω on the unknown torque
        (N·m). Each may be a number ≥ 0 or a callable: ``eta_i(p, v)`` for i = 0..2 and
        ``eta_3(p, v, R, w)``, written with ``jax.numpy``.
    eps : 4 entries (ε0, ε1, ε2, ε3) > 0
        Boundary-layer widths of n_ε(v) = v/√(‖v‖² + ε²), each in the units of the
        vector it normalises: ε0 of BᵀPz0, ε1 of M1ᵀz1, ε2 of M2ᵀz2, ε3 of J⁻¹êRᵀz2.
    """

    eta: object
    eps: object
    eta_fns: tuple = (None, None, None, None)

    def __post_init__(self):
        eta = tuple(self.eta) if isinstance(self.eta, (list, tuple)) else None
        if eta is None or len(eta) != 4:
            raise ParameterError("Redesign.eta", "must be 4 entries (η0, η1, η2, η3), each a number ≥ 0 or a callable", self.eta)
        try:
            eps = np.asarray(self.eps, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("Redesign.eps", "must be 4 numbers > 0", self.eps) from None
        if eps.shape != (4,) or not np.all(np.isfinite(eps)) or not np.all(eps > 0):
            raise ParameterError("Redesign.eps", "must be 4 finite numbers > 0 (ε0, ε1, ε2, ε3)", self.eps)
        consts, fns = [], []
        for i, h in enumerate(eta):
            if callable(h):
                consts.append(0.0)
                fns.append(h)
            else:
                consts.append(finite_scalar(f"Redesign.eta[{i}]", h, nonneg=True))
                fns.append(None)
        object.__setattr__(self, "eta", jnp.asarray(consts))
        object.__setattr__(self, "eps", jnp.asarray(eps))
        object.__setattr__(self, "eta_fns", tuple(fns))

    def eta_at(self, i: int, *args):
        fn = self.eta_fns[i]
        return self.eta[i] if fn is None else jnp.asarray(fn(*args), dtype=float)


@pytree_dataclass
class Heading:
    """Heading control about the thrust axis (goes beyond the paper).

    The free component λ of ω̇ along e steers the heading error φ with
    V_ψ = ½φ² + ½s², s = φ̇ + k_φ φ, so that V̇_ψ = −k_φ φ² − k_s s².

    Parameters
    ----------
    kphi, ks : float > 0 (1/s)
    singular_tol : float in (0, 1)
        Where the desired heading's component orthogonal to the thrust direction is
        shorter than ``singular_tol``·‖h_d‖ the heading is undefined: the law then
        damps the rate about e instead and reports ``heading_singular``.
    """

    kphi: float = 4.0
    ks: float = 4.0
    singular_tol: float = 1e-3

    def __post_init__(self):
        object.__setattr__(self, "kphi", jnp.asarray(finite_scalar("Heading.kphi", self.kphi, positive=True)))
        object.__setattr__(self, "ks", jnp.asarray(finite_scalar("Heading.ks", self.ks, positive=True)))
        tol = finite_scalar("Heading.singular_tol", self.singular_tol, positive=True)
        if not tol < 1:
            raise ParameterError("Heading.singular_tol", "must be in (0, 1)", tol)
        object.__setattr__(self, "singular_tol", jnp.asarray(tol))


@pytree_dataclass(meta=("closed_form", "general_ad"))
class LawParams:
    """All numbers the backstepping law uses (built and validated by ``Backstepping``).

    mass (kg), inertia / inertia_inv (body, kg·m²), e (body thrust axis, unit),
    b (body heading axis, unit, ⟂ e), K (3×6), P, Q (6×6), k1, k2 (1/s),
    forces / torques (known models), redesign, heading (or None), rate_damping (1/s),
    u_floor (N: the law divides by max(|u|, u_floor) with u's sign), observer (a
    ``tt.Observer`` or None: its estimate d̂ joins the known force f), erg (an ``ERGParams``
    or None: the feedback governor of docs/bounded.md §11; the law then tracks the governor's
    applied reference, its state ``Ext.erg``, and the trajectory is the desired path p_d).
    closed_form (static): every known force constant and no redesign (docs/derivation.md §3–4).
    general_ad (static): on the general path, take ȧ_d and M2 by nested forward-mode AD
    of the whole of g_d and a_d (the reference implementation, slow) instead of the
    semi-analytic derivatives (docs/derivation.md §6.2); for tests.
    """

    mass: object
    inertia: object
    inertia_inv: object
    e: object
    b: object
    K: object
    P: object
    Q: object
    k1: object
    k2: object
    forces: tuple
    torques: tuple
    redesign: object
    heading: object
    rate_damping: object
    u_floor: object
    observer: object = None
    erg: object = None      # laws/erg.py ERGParams: the feedback governor (None: the reference is the trajectory)
    closed_form: bool = True
    general_ad: bool = False

"""Baseline controllers with the same interface as ``Backstepping``.

* :class:`SE3` — the geometric tracking controller on SE(3) of Lee, Leok and
  McClamroch (2010), with yaw: the thrust is the projection of the desired force
  F = m p̈_d − k_x e_x − k_v e_v − f on the thrust axis, and the attitude tracks the
  frame R_d built from F and the desired heading, with the angular-velocity and
  angular-acceleration feedforward Ω_d, Ω̇_d.
* :class:`Projection` — the static choice u = (Re)ᵀ g_d of the paper's eq. (22),
  with g_d = m p̈_d − K z0 − f the backstepping law's level-0 desired force, and a
  plain PD attitude loop that turns the thrust axis toward g_d (no feedforward).

Both are pure laws ``law(params, state, ext, ref, disturbance=None) ->
(Command, Diagnostics)`` usable by :func:`thrusttrack.simulate`. In thrusttrack's
plant interface the thrust u is a controller state (the plant applies ``ext.u``);
a static thrust law therefore makes u follow its static thrust u* through a
critically damped second-order filter, ü = ω_t²(u* − u) − 2ω_t u̇, of bandwidth
``thrust_bandwidth`` (default 50 rad/s, well above the attitude loop). Set it high
(≤ 0.5/dt) to approach the static law.

Frames: R maps body to world; the thrust axis e and the heading axis b ⟂ e are body
axes and (b, e × b, e) is a right-handed body triad. The desired frame R_d maps
(b, e × b, e) to (b1_d, b3_d × b1_d, b3_d), b3_d = F/‖F‖, b1_d the desired heading
h_d projected on the plane ⟂ b3_d (Lee et al.'s b1_d for e = z, b = x).

Attitude gains are normalised by the inertia (torque = J(−k_R e_R − k_Ω e_Ω) + …),
as in RotorPy's SE3Control; Lee et al. write scalar gains in N·m, the same law up
to a per-axis scaling for a diagonal J.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import so3
from .._pytree import pytree_dataclass
from .._validate import finite_array, finite_scalar, per_axis, require_float64
from ..body import RigidBody, validate_state
from ..errors import ParameterError
from ..forces import check_forces, total_force, total_torque
from .backstepping import Command, Diagnostics
from .levels import taylor
from .controller import heading_axis_for
from ..backend import Backend
from .evaluation import Evaluation, evaluate
from .extension import Ext, ExtRate, start_ext
from .heading import heading_error
from .matrices import gain_matrix

__all__ = ["SE3", "Projection", "SE3Params", "ProjectionParams", "se3_law", "projection_law", "se3_desired_force",
           "projection_desired_force", "desired_frame"]


@pytree_dataclass
class SE3Params:
    """mass (kg), inertia (kg·m²), e, b (body thrust and heading axes), kx (N/m), kv (N·s/m),
    kR (1/s²), kW (1/s), known forces/torques, thrust_bandwidth ω_t (rad/s)."""

    mass: object
    inertia: object
    e: object
    b: object
    kx: object
    kv: object
    kR: object
    kW: object
    forces: tuple
    torques: tuple
    thrust_bandwidth: object


@pytree_dataclass
class ProjectionParams:
    """mass, inertia, e, b as in SE3Params; K (3×6) N/m | N·s/m; kR (1/s²), kW (1/s)."""

    mass: object
    inertia: object
    e: object
    b: object
    K: object
    kR: object
    kW: object
    forces: tuple
    torques: tuple
    thrust_bandwidth: object


def desired_frame(e, b, F, h):
    """R_d mapping the body triad (b, e × b, e) to (b1_d, b3_d × b1_d, b3_d), b3_d = F/‖F‖,
    b1_d = normalised projection of h on the plane ⟂ b3_d (h ∦ F required)."""
    b3 = F / jnp.linalg.norm(F)
    hp = h - (b3 @ h) * b3
    b1 = hp / jnp.linalg.norm(hp)
    world = jnp.stack([b1, jnp.cross(b3, b1), b3], axis=1)
    body = jnp.stack([b, jnp.cross(e, b), e], axis=1)
    return world @ body.T


def _attitude_error(R, Rd):
    """e_R = ½ vee(R_dᵀR − RᵀR_d) (Lee et al. 2010, eq. 10)."""
    return 0.5 * so3.vee(Rd.T @ R - R.T @ Rd)


def _thrust_filter(params, u_star, ext):
    wt = params.thrust_bandwidth
    return wt * wt * (u_star - ext.u) - 2.0 * wt * ext.u_dot


def _force(params, p, v):
    return total_force(params.forces, p, v, params.mass)


def _diagnostics(params, ref, state, z0, g, gd, Rd):
    zero3 = jnp.zeros(3, dtype=g.dtype)
    z1 = g - gd
    psi = 0.5 * jnp.trace(jnp.eye(3, dtype=g.dtype) - Rd.T @ state.R)   # Lee's attitude error function Ψ ∈ [0, 2]
    V = 0.5 * z0 @ z0 + psi
    phi, _ = heading_error(params.e, params.b, 1e-3, ref.h, state.R)
    return Diagnostics(V=V, W=jnp.zeros_like(V), z0=z0, z1=z1, z2=zero3, residuals=jnp.zeros(4, dtype=g.dtype),
                       heading_error=phi, V_heading=0.5 * phi * phi, heading_singular=jnp.zeros((), dtype=bool), g_d=gd)


def se3_desired_force(params, ref, state):
    """F = m p̈_d − k_x e_x − k_v e_v − f(x) (3,) N, world: the SE(3) law's desired force."""
    p, v = state.p, state.v
    return params.mass * ref.p[2] - params.kx * (p - ref.p[0]) - params.kv * (v - ref.p[1]) - _force(params, p, v)


def projection_desired_force(params, ref, state):
    """g_d = m p̈_d − K z0 − f(x) (3,) N, world: the projection law's desired force (eq. 22)."""
    p, v = state.p, state.v
    z0 = jnp.concatenate([p - ref.p[0], v - ref.p[1]])
    return params.mass * ref.p[2] - params.K @ z0 - _force(params, p, v)


def se3_law(params, state, ext, ref, disturbance=None):
    """The geometric SE(3) tracking controller (Lee, Leok, McClamroch 2010), with yaw.

    F = m p̈_d − k_x e_x − k_v e_v − f(x), u* = (Re)ᵀF, R_d = desired_frame(F, h_d),
    M = J(−k_R e_R − k_Ω e_Ω) + Ω × JΩ − J(Ω̂RᵀR_dΩ_d − RᵀR_dΩ̇_d) − f_ω,
    e_Ω = Ω − RᵀR_dΩ_d. Ω_d and Ω̇_d are those of the feedforward frame
    R_ff(t) = desired_frame(m p̈_d − f(p_d, ṗ_d), h_d) of the reference (its jerk and
    snap, by forward-mode differentiation of the reference's Taylor polynomial):
    at zero tracking error R_d = R_ff. ``disturbance`` is ignored (no residuals).
    """
    m, J, e, b = params.mass, params.inertia, params.e, params.b
    p, v, R, w = state
    ex = p - ref.p[0]
    ev = v - ref.p[1]
    F = se3_desired_force(params, ref, state)
    u_star = (R @ e) @ F
    h = ref.h[0]
    Rd = desired_frame(e, b, F, h)

    def R_ff(s):
        pd = taylor(ref.p, s, 0)
        vd = taylor(ref.p, s, 1)
        Ff = m * taylor(ref.p, s, 2) - _force(params, pd, vd)
        hs = ref.h[0] + ref.h[1] * s + 0.5 * ref.h[2] * s * s
        return desired_frame(e, b, Ff, hs)

    def omega_d(s):
        Rf, dRf = jax.jvp(R_ff, (s,), (jnp.ones_like(s),))
        return so3.vee(Rf.T @ dRf)

    s0 = jnp.zeros((), dtype=p.dtype)
    Wd, Wd_dot = jax.jvp(omega_d, (s0,), (jnp.ones_like(s0),))
    RtRd = R.T @ Rd
    eR = _attitude_error(R, Rd)
    eW = w - RtRd @ Wd
    M = (J @ (-params.kR * eR - params.kW * eW) + jnp.cross(w, J @ w)
         - J @ (jnp.cross(w, RtRd @ Wd) - RtRd @ Wd_dot)
         - total_torque(params.torques, p, v, R, w))
    u_ddot = _thrust_filter(params, u_star, ext)
    z0 = jnp.concatenate([ex, ev])
    diag = _diagnostics(params, ref, state, z0, R @ e * ext.u, F, Rd)
    return Command(torque=M, thrust_ddot=u_ddot, ext_rate=ExtRate(ext.u_dot, u_ddot, None)), diag


def projection_law(params, state, ext, ref, disturbance=None):
    """The static projection u* = (Re)ᵀg_d of eq. (22), g_d = m p̈_d − K z0 − f(x), with a PD
    attitude loop toward R_d = desired_frame(g_d, h_d): τ = J(−k_R e_R − k_Ω ω) + ω × Jω − f_ω."""
    m, J, e, b = params.mass, params.inertia, params.e, params.b
    p, v, R, w = state
    z0 = jnp.concatenate([p - ref.p[0], v - ref.p[1]])
    gd = projection_desired_force(params, ref, state)
    u_star = (R @ e) @ gd
    Rd = desired_frame(e, b, gd, ref.h[0])
    eR = _attitude_error(R, Rd)
    torque = (J @ (-params.kR * eR - params.kW * w) + jnp.cross(w, J @ w)
              - total_torque(params.torques, p, v, R, w))
    u_ddot = _thrust_filter(params, u_star, ext)
    diag = _diagnostics(params, ref, state, z0, R @ e * ext.u, gd, Rd)
    return Command(torque=torque, thrust_ddot=u_ddot, ext_rate=ExtRate(ext.u_dot, u_ddot, None)), diag


class _Baseline:
    """Common construction and host helpers of the baselines."""

    law = None            # set by subclasses: the module-level pure law
    desired_force = None  # and its desired force (params, ref, state) -> (3,) N

    def _common(self, body, trajectory, forces, torques, kR, kW, thrust_bandwidth, heading_axis):
        require_float64(type(self).__name__)
        if not isinstance(body, RigidBody):
            raise ParameterError("body", "must be a tt.RigidBody", body)
        if not hasattr(trajectory, "reference"):
            raise ParameterError("trajectory", "must be a thrusttrack trajectory (with reference(t))", trajectory)
        self.body = body
        self.trajectory = trajectory
        self.forces = check_forces("forces", forces)
        self.torques = check_forces("torques", torques)
        e = np.asarray(body.thrust_axis)
        bax = heading_axis_for(e, heading_axis)
        wt = finite_scalar("thrust_bandwidth", thrust_bandwidth, positive=True)
        return dict(mass=jnp.asarray(float(body.mass)), inertia=jnp.asarray(body.inertia), e=jnp.asarray(e),
                    b=jnp.asarray(bax), kR=jnp.asarray(per_axis("kR", kR, positive=True)),
                    kW=jnp.asarray(per_axis("kW", kW, positive=True)), forces=self.forces, torques=self.torques,
                    thrust_bandwidth=jnp.asarray(wt))

    def evaluate(self, t, state, ext, disturbance=None, *, backend=Backend.AUTO) -> Evaluation:
        """The law at (t, state, (u, u̇)): inputs checked in NumPy, one compiled call
        (laws/evaluation.py); ``disturbance`` is ignored by these laws (no residuals).
        ``backend``: tt.Backend (AUTO: the generated C when it can be built, else JAX)."""
        return evaluate(self, t, state, ext, disturbance, backend=backend)

    def initial_ext(self, t, state) -> Ext:
        """(u, u̇) = (u*, 0): the static thrust (Re)ᵀF at (t, state)."""
        state = validate_state(state)
        return start_ext(type(self).desired_force, self.params, self.trajectory, jnp.asarray(finite_scalar("t", t)), state)


class SE3(_Baseline):
    """The geometric SE(3) controller of Lee, Leok and McClamroch (2010), with yaw.

    Parameters
    ----------
    body : RigidBody;  trajectory : a thrusttrack trajectory (its heading gives b1_d)
    forces, torques : known forces f(p, v) (world, N) and torques (body, N·m)
    kx, kv : float or (3,) > 0, N/m and N·s/m (position and velocity gains)
    kR, kW : float or (3,) > 0, 1/s² and 1/s (attitude and rate gains, normalised by J)
    thrust_bandwidth : rad/s, the filter that makes thrusttrack's thrust state follow u*
    heading_axis : the body axis steered toward the heading (default: the one ⟂ e, as Backstepping)
    """

    law = staticmethod(se3_law)
    desired_force = staticmethod(se3_desired_force)

    def __init__(self, body, trajectory, *, forces=None, torques=None, kx, kv, kR, kW,
                 thrust_bandwidth=50.0, heading_axis=None):
        common = self._common(body, trajectory, forces, torques, kR, kW, thrust_bandwidth, heading_axis)
        self.params = SE3Params(kx=jnp.asarray(per_axis("kx", kx, positive=True)),
                                kv=jnp.asarray(per_axis("kv", kv, positive=True)), **common)


class Projection(_Baseline):
    """The static projection u = (Re)ᵀg_d of the paper's eq. (22) with a PD attitude loop.

    Parameters
    ----------
    body, trajectory, forces, torques : as SE3
    kp, kd : float or (3,) > 0, N/m and N·s/m; g_d = m p̈_d − [diag(kp) diag(kd)] z0 − f
    kR, kW : float or (3,) > 0, 1/s² and 1/s (attitude loop, normalised by J; no feedforward)
    thrust_bandwidth, heading_axis : as SE3
    """

    law = staticmethod(projection_law)
    desired_force = staticmethod(projection_desired_force)

    def __init__(self, body, trajectory, *, forces=None, torques=None, kp, kd, kR, kW,
                 thrust_bandwidth=50.0, heading_axis=None):
        common = self._common(body, trajectory, forces, torques, kR, kW, thrust_bandwidth, heading_axis)
        self.params = ProjectionParams(K=jnp.asarray(gain_matrix(kp, kd)), **common)

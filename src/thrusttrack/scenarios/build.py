"""The objects of a resolved scenario: controller, plant, initial state and the options
of :func:`thrusttrack.simulate` (imported by the loader only when a scenario is built,
so that listing, showing and validating scenarios does not import JAX)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import so3, trajectories
from ..body import RigidBody, State
from ..disturbances import WIND_NEEDS_DRAG, BandLimited, Constant, Sinusoids, Sum, Wind
from ..errors import ParameterError
from ..forces import Gravity, LinearDrag, QuadraticDrag
from ..laws import Backstepping, Heading, Observer, Redesign
from ..plant import Limits, Plant
from .schema import ScenarioError, bare_message
from .setup import Setup

__all__ = ["build_setup"]


class _section:
    """Re-raise a library ParameterError as a ScenarioError under ``key``."""

    def __init__(self, key: str):
        self.key = key

    def __enter__(self):
        return self

    def __exit__(self, typ, exc, tb):
        if exc is not None and isinstance(exc, ParameterError) and not isinstance(exc, ScenarioError):
            raise ScenarioError(self.key, f"{exc.field}: {bare_message(exc)}", exc.value) from None
        return False


def _forces(gravity, linear, quadratic) -> list:
    out = []
    if gravity > 0:
        out.append(Gravity(gravity))
    if np.any(np.asarray(linear) > 0):
        out.append(LinearDrag(linear))
    if quadratic > 0:
        out.append(QuadraticDrag(quadratic))
    return out


def _heading(ref: dict):
    if "yaw_deg" in ref:
        return trajectories.ConstantYaw(math.radians(ref["yaw_deg"]))
    if "heading" in ref:
        return trajectories.Direction(ref["heading"])
    return None


def _trajectory(ref: dict):
    h = _heading(ref)
    shape = ref["shape"]
    T = trajectories
    with _section("reference"):
        if shape == "setpoint":
            return T.Setpoint(ref["point"], heading=h)
        if shape == "circle":
            return T.Circle(ref["radius"], ref["period"], ref["center"], heading=h)
        if shape == "helix":
            return T.Helix(ref["radius"], ref["period"], ref["climb"], ref["center"], heading=h)
        if shape == "figure_eight":
            return T.FigureEight(a=ref["a"], b=ref["b"], period=ref["period"], center=ref["center"], c=ref["c"], heading=h)
        if shape == "lissajous":
            return T.Lissajous(ref["amplitude"], ref["omega"], ref["phase"], ref["center"], ref["velocity"], heading=h)
        if shape == "waypoints":
            return T.MinimumSnap(ref["waypoints"], ref["times"], heading=h)
    raise AssertionError(shape)  # the schema allows only the shapes above


def _disturbance(cfg: dict, plant_quadratic_drag: float):
    d = cfg.get("disturbance", {})
    parts = []
    with _section("disturbance"):
        if "constant" in d:
            parts.append(Constant(d["constant"]["force"], d["constant"]["torque"]))
        if "sinusoids" in d:
            s = d["sinusoids"]
            parts.append(Sinusoids(s["amplitudes"], s["frequencies"], s.get("phases"), s.get("torque_amplitudes")))
        if "band_limited" in d:
            b = d["band_limited"]
            parts.append(BandLimited(bound=b["bound"], band=tuple(b["band"]), seed=b["seed"], n_modes=b["n_modes"],
                                     rms=b["rms"], torque_bound=b["torque_bound"]))
        if "wind" in d:
            if not plant_quadratic_drag > 0:
                raise ScenarioError("disturbance.wind", f"{WIND_NEEDS_DRAG}: set forces.quadratic_drag > 0 "
                                    "(the controller's model and the plant; plant.quadratic_drag for the plant alone)",
                                    related=("forces.quadratic_drag", "plant.quadratic_drag"))
            w = d["wind"]
            parts.append(Wind(plant_quadratic_drag, w["steady"], w["gust_rms"], tuple(w["gust_band"]), w["seed"]))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else Sum(tuple(parts))


def _redesign(ctl: dict, dist):
    rd = ctl.get("redesign")
    if rd is None:
        return None
    eta = rd["eta"]
    if eta == "bound":
        if dist is None:
            eta = [0.0, 0.0, 0.0, 0.0]
        else:
            rho_w = float(getattr(dist, "rho_w", 0.0))
            rho = float(getattr(dist, "rho", math.inf))
            if math.isfinite(rho):
                eta = [rho, rho, rho, rho_w]
            else:  # a state-dependent bound (wind): η_i(p, v)
                fn = dist.rho_at
                eta = [lambda p, v: fn(p, v)] * 3 + [rho_w]
    with _section("controller.redesign"):
        return Redesign(eta=tuple(eta), eps=rd["eps"])


def _observer(ctl: dict, lim: dict):
    """The [controller.observer] (None when absent or disabled). A torque estimate integrates
    the torque the actuators deliver: clip(τ, ±limits.torque_max) when the plant limits it."""
    ob = ctl.get("observer")
    if ob is None or not ob["enabled"]:
        return None
    tg = ob.get("torque_gain")
    with _section("controller.observer"):
        return Observer(gain=ob["gain"], torque_gain=tg,
                        torque_max=lim.get("torque_max") if tg is not None else None)


@jax.jit
def _start(traj, rpy, axis, angle):
    """p_d(0), ṗ_d(0), and R from roll/pitch/yaw and from axis-angle (one compiled call, not ~70 eager ops)."""
    ref = traj.reference(jnp.zeros(())).p
    R_rpy = so3.rot_z(rpy[2]) @ so3.rot_y(rpy[1]) @ so3.rot_x(rpy[0])
    return ref[0], ref[1], R_rpy, so3.from_axis_angle(axis, angle)


def _initial_state(ini: dict, traj) -> State:
    rpy = np.radians(ini.get("rpy_deg", [0.0, 0.0, 0.0]))
    axis = np.asarray(ini.get("axis", [1.0, 0.0, 0.0]), dtype=float)
    angle = math.radians(ini.get("angle_deg", 0.0))
    pd0, vd0, R_rpy, R_axis = (np.asarray(a) for a in _start(traj, jnp.asarray(rpy), jnp.asarray(axis), jnp.asarray(angle)))
    if "position" in ini:
        p = np.asarray(ini["position"], dtype=float)
    else:
        p = pd0 + np.asarray(ini.get("position_offset", [0.0, 0.0, 0.0]), dtype=float)
    if "velocity_offset" in ini:
        v = vd0 + np.asarray(ini["velocity_offset"], dtype=float)
    else:
        v = np.asarray(ini.get("velocity", [0.0, 0.0, 0.0]), dtype=float)
    if "attitude" in ini:
        R = np.asarray(ini["attitude"], dtype=float)
    else:
        R = R_axis if "axis" in ini else R_rpy
    return State(p, v, R, np.asarray(ini["angular_velocity"], dtype=float))


def build_setup(cfg: dict):
    """The :class:`~thrusttrack.scenarios.Setup` of a resolved scenario ``cfg``."""
    veh, frc, ctl = cfg["vehicle"], cfg["forces"], cfg["controller"]
    with _section("vehicle"):
        body = RigidBody(veh["mass"], veh["inertia"], veh["thrust_axis"])
    forces = _forces(frc["gravity"], frc["linear_drag"], frc["quadratic_drag"])
    traj = _trajectory(cfg["reference"])

    truth = cfg.get("plant", {})
    if "mass" in truth or "inertia" in truth:
        with _section("plant"):
            pbody = RigidBody(truth.get("mass", veh["mass"]), truth.get("inertia", veh["inertia"]), veh["thrust_axis"])
    else:
        pbody = body  # the same body (and its checks and warnings once, not twice)
    pq = truth.get("quadratic_drag", frc["quadratic_drag"])
    pforces = _forces(truth.get("gravity", frc["gravity"]), truth.get("linear_drag", frc["linear_drag"]), pq)
    dist = _disturbance(cfg, pq)

    heading = None
    if "heading" in ctl:
        with _section("controller.heading"):
            heading = Heading(kphi=ctl["heading"]["kphi"], ks=ctl["heading"]["ks"])
    lim = cfg.get("limits", {})
    with _section("controller"):
        controller = Backstepping(body, traj, forces=forces, kp=ctl["kp"], kd=ctl["kd"], k1=ctl["k1"], k2=ctl["k2"],
                                  Q=ctl.get("Q"), redesign=_redesign(ctl, dist), heading=heading,
                                  rate_damping=ctl["rate_damping"], heading_axis=ctl.get("heading_axis"),
                                  observer=_observer(ctl, lim))

    # Always a Limits object (no [limits]: unbounded, ±inf), so that bounded and unbounded
    # runs of one vehicle have one pytree structure and share one compiled program.
    with _section("limits"):
        limits = Limits(torque_max=lim.get("torque_max"), thrust_min=lim.get("thrust_min"),
                        thrust_max=lim.get("thrust_max"))
    with _section("plant"):
        plant = Plant(body=pbody, forces=tuple(pforces), disturbance=dist, limits=limits)

    state0 = _initial_state(cfg["initial"], traj)
    s = cfg["simulation"]
    sim = dict(t_final=s["t_final"], dt=s["dt"], record_every=s["record_every"], control_rate=s.get("control_rate"))
    governor = None
    if "governor" in cfg:
        controller, governor, sim["ext0"] = _governed(cfg, controller, limits, state0)
    return Setup(controller, plant, state0, sim, governor)


def _governed(cfg, controller, limits, state0):
    """The guaranteed mode: the governor's plan for state0 (docs/bounded.md)."""
    from ..laws.governor import Governor

    lim, gv = cfg.get("limits", {}), cfg["governor"]
    for key in ("torque_max", "thrust_min", "thrust_max"):
        if key not in lim:
            raise ScenarioError(f"limits.{key}", "is required by the guaranteed mode ([governor]): the bounds it "
                                "certifies the commands within")
    sig = np.arange(gv["sigma_max"], gv["sigma_min"] - 0.5 * gv["sigma_step"], -gv["sigma_step"])
    with _section("governor"):
        governor = Governor(limits, sigmas=tuple(float(x) for x in np.round(sig, 12)), u0=gv.get("u0"))
        if gv.get("replan"):   # a sequence of certified plans (docs/bounded.md §4.1)
            from ..laws.schedule import ScheduledGovernor
            governor = ScheduledGovernor(governor, tuple(gv["replan"]))
        plan = governor.plan(controller, state0)
    return plan.controller, governor, plan.ext0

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
        if shape == "steps":
            return T.Steps(ref["points"], ref["times"], heading=h)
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
    veh, frc = cfg["vehicle"], cfg["forces"]
    with _section("vehicle"):
        body = RigidBody(veh["mass"], veh["inertia"], veh["thrust_axis"])
    forces = _forces(frc["gravity"], frc["linear_drag"], frc["quadratic_drag"])
    traj = _trajectory(cfg["reference"])

    truth = cfg.get("plant", {})
    if "rotors" in truth:
        return _rotor_setup(cfg, body, forces, traj)
    if "mass" in truth or "inertia" in truth:
        with _section("plant"):
            pbody = RigidBody(truth.get("mass", veh["mass"]), truth.get("inertia", veh["inertia"]), veh["thrust_axis"])
    else:
        pbody = body  # the same body (and its checks and warnings once, not twice)
    pq = truth.get("quadratic_drag", frc["quadratic_drag"])
    pforces = _forces(truth.get("gravity", frc["gravity"]), truth.get("linear_drag", frc["linear_drag"]), pq)
    dist = _disturbance(cfg, pq)

    lim = cfg.get("limits", {})
    controller = _controller(cfg, body, forces, traj, dist, lim)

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


def _controller(cfg, body, forces, traj, dist, lim):
    ctl = cfg["controller"]
    heading = None
    if "heading" in ctl:
        with _section("controller.heading"):
            heading = Heading(kphi=ctl["heading"]["kphi"], ks=ctl["heading"]["ks"])
    with _section("controller"):
        return Backstepping(body, traj, forces=forces, kp=ctl["kp"], kd=ctl["kd"], k1=ctl["k1"], k2=ctl["k2"],
                            Q=ctl.get("Q"), redesign=_redesign(ctl, dist), heading=heading,
                            rate_damping=ctl["rate_damping"], heading_axis=ctl.get("heading_axis"),
                            observer=_observer(ctl, lim))


def _rotor_setup(cfg, body, forces, traj):
    """A scenario with [plant.rotors] (the schema refused [limits], [disturbance], [governor]
    and the rigid-body plant's keys): the scenario's controller flown on the rotor plant."""
    from .rotor_build import build_rotors

    controller = _controller(cfg, body, forces, traj, None, {})
    plant, run = build_rotors(cfg, controller)
    s = cfg["simulation"]
    sim = dict(t_final=s["t_final"], dt=s["dt"], record_every=s["record_every"])
    return Setup(controller, plant, _initial_state(cfg["initial"], traj), sim, None, run)


def _governed(cfg, controller, limits, state0):
    """The guaranteed mode: the governor's plan for state0 (docs/bounded.md)."""
    from ..laws.governor import Governor

    lim, gv = cfg.get("limits", {}), cfg["governor"]
    for key in ("torque_max", "thrust_min", "thrust_max"):
        if key not in lim:
            raise ScenarioError(f"limits.{key}", "is required by the guaranteed mode ([governor]): the bounds it "
                                "certifies the commands within")
    if "erg" in gv:
        return _feedback(cfg, controller, limits, gv["erg"])
    sig = np.arange(gv["sigma_max"], gv["sigma_min"] - 0.5 * gv["sigma_step"], -gv["sigma_step"])
    obs = controller.params.observer
    with _section("governor"):
        governor = Governor(limits, sigmas=tuple(float(x) for x in np.round(sig, 12)), u0=gv.get("u0"))
        if gv.get("replan"):   # a sequence of certified plans (docs/bounded.md §4.1)
            if "uncertainty" in gv:
                raise ScenarioError("governor.replan", "is not certified with [governor.uncertainty] (docs/bounded.md "
                                    "§12 certifies one plan with the observer): give one or the other", gv["replan"])
            from ..laws.schedule import ScheduledGovernor
            governor = ScheduledGovernor(governor, tuple(gv["replan"]))
        plan = governor.plan(controller if obs is None else controller.with_params(observer=None), state0)
    if "uncertainty" not in gv:
        return plan.controller, governor, plan.ext0
    if obs is None:
        raise ScenarioError("governor.uncertainty", "is certified with the observer in the loop: enable "
                            "[controller.observer] (docs/bounded.md §12)")
    return _observed(gv["uncertainty"], plan, obs, limits, governor, state0), governor, plan.ext0


def _observed(un, plan, obs, limits, governor, state0, tries=6):
    """The plan's start flown with the observer, at the fastest σ (the nominal plan's, then slower ones,
    ×1/1.5 each, up to ``tries``) that :func:`~thrusttrack.laws.integral.certify_observed` certifies
    under [governor.uncertainty]; refused (ScenarioError) when none is."""
    from ..laws.integral import certify_observed
    from ..laws.uncertainty import Uncertainty

    base = plan.controller.with_params(observer=None)
    sigmas = [s for s in governor.sigmas if s <= plan.sigma]
    picked = []
    for k in range(tries):
        want = plan.sigma / 1.5 ** k
        s = min(sigmas, key=lambda x: abs(x - want))
        if s not in picked:
            picked.append(s)
    with _section("governor.uncertainty"):
        unc = Uncertainty(force=un["force"], torque=un["torque"], mass=tuple(un["mass"]), inertia=tuple(un["inertia"]))
        for sigma in picked:
            ref = governor.reference(base, state0, sigma=sigma, u0=float(plan.ext0.u))
            ctrl = base.with_params(trajectory=ref, observer=obs)
            cert = certify_observed(ctrl, limits, ref, unc, rate=un["rate"], torque_rate=un["torque_rate"],
                                    points=governor.points)
            if cert.level > 0:
                return ctrl
    raise ScenarioError("governor.uncertainty", f"not certified with the observer at σ = "
                        f"{', '.join(f'{s:g}' for s in picked)} 1/s (at σ = {picked[-1]:g}: {cert.reason})")


def _feedback(cfg, controller, limits, erg):
    """[governor.erg]: the feedback governor (docs/bounded.md §11); its state starts on the vehicle
    (simulate's default ext0). Returns (controller, None, None)."""
    from ..laws.erg import erg_params, governed
    from ..laws.extension import ERG_HELD
    from ..laws.uncertainty import Uncertainty

    if "control_rate" in cfg["simulation"]:
        raise ScenarioError("simulation.control_rate", f"is not allowed with [governor.erg]: {ERG_HELD}",
                            cfg["simulation"]["control_rate"])
    if controller.params.observer is not None:
        raise ScenarioError("controller.observer", "the feedback governor ([governor.erg]) does not cover the observer "
                            "(docs/bounded.md §11.3): set controller.observer.enabled = false")
    unc = None
    if "uncertainty" in cfg["governor"]:   # one declared set for both forms: here the robust threshold (§11.2)
        u = cfg["governor"]["uncertainty"]
        with _section("governor.uncertainty"):
            unc = Uncertainty(u["force"], u["torque"], tuple(u["mass"]), tuple(u["inertia"]))
    with _section("governor.erg"):
        ep = erg_params(controller, limits, sigma=erg["sigma"], v_max=erg["v_max"], eta=erg["eta"], spin=erg["spin"],
                        uncertainty=unc)
        return governed(controller, ep), None, None

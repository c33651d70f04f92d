"""A spacecraft hub, the effector and the module in one Basilisk simulation:
:func:`build`, :func:`simulate` (the result as a :class:`thrusttrack.SimResult`) and
:func:`run_scenario`."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from ..._validate import finite_scalar
from ...backend import Backend
from ...body import validate_state
from ...checks import check_reference, check_step
from ...errors import ParameterError
from ...laws.extension import coerce_ext
from ...plant import Limits, Plant
from ...result import SimResult
from ...simulate import RunSpec, default_plant
from .frames import NS, R_to_mrp, mrp_to_R
from .module import TrackingModule

__all__ = ["BasiliskRun", "build", "simulate", "run_scenario", "DEFAULT_CONTROL_RATE"]

DEFAULT_CONTROL_RATE = 10.0  # Hz, when a scenario has no simulation.control_rate


class BasiliskRun(NamedTuple):
    """The pieces of a Basilisk simulation built by :func:`build` (add recorders to ``task``)."""

    sim: object          # SimulationBaseClass.SimBaseClass
    task: str            # the one task: spacecraft (priority 300), module (200), effector (100)
    spacecraft: object   # spacecraft.Spacecraft
    effector: object     # extForceTorque.ExtForceTorque
    module: TrackingModule
    step_ns: int         # the task period = the RK4 step, ns


def _check_plant(plant: Plant) -> None:
    """The Basilisk path flies a force-free hub: refuse what it would silently drop."""
    if plant.forces:
        names = ", ".join(type(f).__name__ for f in plant.forces)
        raise ParameterError("plant.forces", f"the Basilisk plant has no gravity body and no drag; "
                             f"remove the known forces ({names}) or use the built-in plant")
    if plant.torques:
        raise ParameterError("plant.torques", "the Basilisk plant has no known torques; remove them")
    if plant.disturbance is not None:
        raise ParameterError("plant.disturbance", "the Basilisk plant carries no disturbance; remove it "
                             "or use the built-in plant")


def build(controller, state0, *, dt, control_rate, plant: Plant | None = None, limits=None,
          record_every: int = 1, ext0=None, backend=Backend.AUTO) -> BasiliskRun:
    """A Basilisk simulation of ``controller`` flying a ``Spacecraft`` hub.

    The hub has the plant's mass and inertia (about its centre of mass, B = C), the
    initial state ``state0``, no gravity body, and RK4 (``svIntegratorRK4``) with the
    step ``dt``. An ``ExtForceTorque`` effector applies the module's body force and
    torque. The module runs in the same task, every step, with ``substeps`` =
    1/(control_rate·dt) (a whole number).
    """
    from Basilisk.simulation import extForceTorque, spacecraft, svIntegrators
    from Basilisk.utilities import SimulationBaseClass

    state0 = validate_state(state0, "state0")
    dt = finite_scalar("dt", dt, positive=True)
    rate = finite_scalar("control_rate", control_rate, positive=True)
    ratio = 1.0 / (rate * dt)
    n_sub = int(round(ratio))
    if n_sub < 1 or abs(ratio - n_sub) > 1e-6 * ratio:
        raise ParameterError("control_rate", f"the control period 1/rate must be a whole number of steps "
                             f"dt = {dt:g} s (1/(rate·dt) = {ratio:.6g})", control_rate)
    step_ns = int(round(dt * NS))
    if abs(step_ns - dt * NS) > 1e-3:
        raise ParameterError("dt", "must be a whole number of nanoseconds (Basilisk's clock)", dt)
    if plant is None:
        plant = default_plant(controller, limits=limits)
    elif limits is not None:
        raise ParameterError("plant", "give limits inside the Plant, or omit plant")
    _check_plant(plant)
    lim = plant.limits if plant.limits is not None else Limits()

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("thrusttrack")
    task = "dynamics"
    proc.addTask(sim.CreateNewTask(task, step_ns))

    sc = spacecraft.Spacecraft()
    sc.ModelTag = "spacecraft"
    sc.hub.mHub = float(plant.body.mass)
    sc.hub.r_BcB_B = [[0.0], [0.0], [0.0]]
    sc.hub.IHubPntBc_B = np.asarray(plant.body.inertia, dtype=float).tolist()
    sc.hub.r_CN_NInit = np.asarray(state0.p, dtype=float).reshape(3, 1).tolist()
    sc.hub.v_CN_NInit = np.asarray(state0.v, dtype=float).reshape(3, 1).tolist()
    sc.hub.sigma_BNInit = R_to_mrp(state0.R).reshape(3, 1).tolist()
    sc.hub.omega_BN_BInit = np.asarray(state0.w, dtype=float).reshape(3, 1).tolist()
    sc.setIntegrator(svIntegrators.svIntegratorRK4(sc))

    eff = extForceTorque.ExtForceTorque()
    eff.ModelTag = "thrust_and_torque"
    sc.addDynamicEffector(eff)

    mod = TrackingModule(controller, n_sub * dt, substeps=n_sub, limits=lim, ext0=ext0, backend=backend,
                         record_every=record_every)
    mod.scStateInMsg.subscribeTo(sc.scStateOutMsg)
    eff.cmdForceBodyInMsg.subscribeTo(mod.cmdForceOutMsg)
    eff.cmdTorqueInMsg.subscribeTo(mod.cmdTorqueOutMsg)

    # within a tick: integrate to t_k, then the law reads the state, then the effector reads the command
    sim.AddModelToTask(task, sc, 300)
    sim.AddModelToTask(task, mod, 200)
    sim.AddModelToTask(task, eff, 100)
    return BasiliskRun(sim=sim, task=task, spacecraft=sc, effector=eff, module=mod, step_ns=step_ns)


def simulate(controller, state0, *, t_final, dt, control_rate=DEFAULT_CONTROL_RATE, plant: Plant | None = None,
             limits=None, record_every: int = 1, ext0=None, progress=None) -> SimResult:
    """Fly ``controller`` in Basilisk; the same arguments and result as :func:`thrusttrack.simulate`
    in sampled-data mode (horizon rounded up to whole records, ``record_every`` counted
    in control samples), from t = 0.

    Parameters
    ----------
    controller : a thrusttrack controller
    state0 : State at t = 0
    t_final, dt : s; dt is the RK4 step of the Basilisk task, and 1/(control_rate·dt)
        must be a whole number
    control_rate : Hz (default 10)
    plant : the truth (mass, inertia, limits); no forces, torques or disturbance
    limits : tt.Limits, if ``plant`` is not given
    record_every : record every k-th control sample
    ext0 : (u, u_dot) or Ext, the thrust states at t = 0 (default ``controller.initial_ext``;
        with a pair an observer starts from d̂ = 0), checked as in :func:`thrusttrack.simulate`
    progress : optional callable(fraction), called after each of about 20 chunks

    Returns
    -------
    SimResult (``meta["plant"] == "basilisk"``). ``thrust`` is the thrust written at each
    sample (the mean over the coming step), ``delta``/``delta_w`` are zero.
    """
    spec = RunSpec.make(0.0, t_final, dt, control_rate, record_every)
    dt = float(dt)
    state0 = validate_state(state0, "state0")
    if ext0 is not None:  # as thrusttrack.simulate: a pair starts the observer (if any) at d̂ = 0
        obs0 = None if getattr(controller.params, "observer", None) is None else controller.initial_ext(0.0, state0).obs
        ext0 = coerce_ext(ext0, controller.params, field="ext0", obs0=obs0)
    check_reference(controller.trajectory, 0.0, float(t_final))
    check_step(controller.params, dt, control_rate)
    run = build(controller, state0, dt=dt, control_rate=control_rate, plant=plant, limits=limits,
                record_every=record_every, ext0=ext0)
    mod = run.module
    plant = plant if plant is not None else default_plant(controller, limits=limits)

    # compile the law before the clock starts (the first call would otherwise pay for it)
    tic = time.perf_counter()
    mrp_to_R(R_to_mrp(state0.R))
    mod.precompile(0.0, state0)
    compile_time = time.perf_counter() - tic

    samples = spec.n_records * spec.record_every
    end_ns = samples * mod.period_ns
    n_chunks = spec.n_chunks() if progress is not None else 1
    tic = time.perf_counter()
    try:
        run.sim.InitializeSimulation()
        for c in range(1, n_chunks + 1):
            run.sim.ConfigureStopTime(end_ns * c // n_chunks)
            run.sim.ExecuteSimulation()
            if progress is not None:
                progress(c / n_chunks)
            if mod.t_fail is not None:
                break
    except RuntimeError:
        if mod.error is not None:
            raise mod.error from None
        raise
    run_time = time.perf_counter() - tic

    recs = mod.records()
    n = recs["t"].shape[0]
    recs["delta"] = np.zeros((n, 3))
    recs["delta_w"] = np.zeros((n, 3))
    alive = mod.t_fail is None
    import Basilisk
    return SimResult.from_records(recs, alive=alive, t_fail=float("nan") if alive else float(mod.t_fail),
                                  plant=plant, compile_time=compile_time, run_time=run_time, dt=dt,
                                  control_rate=float(control_rate),
                                  meta={"thrust_axis": np.asarray(plant.body.thrust_axis).tolist(),
                                        "plant": "basilisk", "basilisk_version": getattr(Basilisk, "__version__", None),
                                        "integrator": "svIntegratorRK4", "substeps": mod.substeps,
                                        "record_every": int(record_every)})


def run_scenario(scenario, *, control_rate=None, progress=None) -> SimResult:
    """Fly a scenario (``thrusttrack.scenarios.load(...)``) in Basilisk.

    The control rate is ``control_rate`` if given, else the scenario's
    ``simulation.control_rate``, else :data:`DEFAULT_CONTROL_RATE` (10 Hz); the RK4
    step is ``simulation.dt``. Records: with a ``simulation.control_rate`` in the
    file, every ``record_every``-th control sample (as the built-in plant does);
    without one, the built-in plant's record interval ``record_every·dt`` is kept,
    rounded to whole control periods (at least one). The scenario's plant must be
    force-free and undisturbed (the Basilisk hub has no gravity body and no drag);
    otherwise ``ParameterError`` names the key.
    """
    from ...scenarios import ScenarioError

    setup = scenario.build()
    s = scenario.config["simulation"]
    file_rate = s.get("control_rate")
    rate = control_rate if control_rate is not None else (file_rate if file_rate is not None else DEFAULT_CONTROL_RATE)
    try:
        rate = finite_scalar("control_rate", rate, positive=True)
        if file_rate is not None:
            record_every = int(s["record_every"])
        else:
            record_every = max(1, int(round(s["record_every"] * s["dt"] * rate)))
        return simulate(setup.controller, setup.state0, t_final=s["t_final"], dt=s["dt"], control_rate=rate,
                        plant=setup.plant, record_every=record_every, progress=progress,
                        ext0=setup.sim.get("ext0"))  # a guaranteed scenario's planned thrust state
    except ScenarioError:
        raise
    except ParameterError as err:
        key = {"plant.forces": "forces", "plant.torques": "forces", "plant.disturbance": "disturbance",
               "t_final": "simulation.t_final", "dt": "simulation.dt",
               "control_rate": "simulation.control_rate"}.get(err.field, err.field)
        msg = str(err)
        prefix = f"{err.field}: "
        msg = msg[len(prefix):] if msg.startswith(prefix) else msg
        raise ScenarioError(key, f"(--plant basilisk) {msg}", source=scenario.source) from None

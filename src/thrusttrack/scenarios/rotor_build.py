"""The rotor plant of a scenario ([plant.rotors], [plant.mocap_noise]): its
:class:`thrusttrack.rotors.RotorParams`, the :class:`~thrusttrack.rotors.RotorPlant`, and
the scenario's controller for it (the law of [controller] with the RotorPy adapter's
controller step: :func:`thrusttrack.rotors.rotor_control`). No RotorPy is needed unless
``plant.rotors.params`` names a RotorPy vehicle."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..errors import ParameterError
from ..rotors.control import Consts
from ..rotors.loop import RotorPlant, rotor_control
from ..rotors.noise import MocapNoise
from ..rotors.params import RotorParams
from .schema import ScenarioError, bare_message
from .setup import RotorRun

__all__ = ["rotor_params", "rotor_consts", "build_rotors"]

PARAM_KEYS = ("mass", "inertia", "rotor_pos", "rotor_dir", "k_eta", "k_m", "k_d", "k_z", "k_h", "k_flap", "c_d",
              "tau_m", "speed_min", "speed_max")


def _scenario_error(exc: ParameterError) -> ScenarioError:
    """A RotorParams / MocapNoise error (field ``rotors.k_eta``, ``mocap_noise.pos``) under its scenario key."""
    f = exc.field
    key = "plant." + f if f.startswith(("rotors.", "mocap_noise.")) else "plant.rotors"
    msg = bare_message(exc) if key != "plant.rotors" else f"{f}: {bare_message(exc)}"
    return ScenarioError(key, msg, exc.value)


def rotor_params(r: dict) -> RotorParams:
    """The RotorParams of a resolved [plant.rotors]: RotorPy's vehicle ``params`` (needs
    RotorPy) with the keys given replacing its values, or the keys alone."""
    given = {k: (np.diag(r[k]) if k == "inertia" and np.ndim(r[k]) == 1 else r[k]) for k in PARAM_KEYS if k in r}
    try:
        if "params" in r:
            base = RotorParams.from_rotorpy(r["params"])
            return dataclasses.replace(base, **given) if given else base
        return RotorParams(**given)
    except ParameterError as exc:
        raise _scenario_error(exc) from None


def rotor_consts(params: RotorParams, sample_rate: float, body) -> Consts:
    """The controller step's constants for ``params`` at ``sample_rate`` (as RotorPyController
    builds them from RotorPy's dict): the period, motor lag, rotor speed and thrust ranges,
    the allocation, and the controller's inertia and mass (``body``)."""
    try:
        f_to_TM, TM_to_f = params.allocation()
    except ParameterError as exc:
        raise _scenario_error(exc) from None
    speed = (float(params.speed_min), float(params.speed_max))
    k_eta = float(params.k_eta)
    f_range = (k_eta * speed[0] ** 2, k_eta * speed[1] ** 2)
    thrust = tuple(x * f_to_TM[0].sum() for x in f_range)
    J = np.asarray(body.inertia, dtype=float)
    vals = (1.0 / sample_rate, float(params.tau_m), k_eta, *speed, *f_range, *thrust, f_to_TM, TM_to_f, J,
            np.linalg.inv(J), float(body.mass))
    return Consts(*(jnp.asarray(v, dtype=jnp.float64) for v in vals))


def build_rotors(cfg: dict, controller):
    """(RotorPlant, RotorRun) of a resolved scenario with [plant.rotors]; ``controller``
    is the scenario's (its law, parameters and model of the vehicle)."""
    plant_cfg = cfg["plant"]
    r = plant_cfg["rotors"]
    params = rotor_params(r)
    body = controller.body
    for key, mine in (("mass", body.mass), ("inertia", body.inertia)):   # with params: its values, checked here
        if not np.array_equal(np.asarray(mine, dtype=float), np.asarray(getattr(params, key))):
            theirs = np.asarray(getattr(params, key))
            shown = float(theirs) if theirs.ndim == 0 else (np.diag(theirs).tolist() if np.count_nonzero(
                theirs - np.diag(np.diag(theirs))) == 0 else theirs.tolist())
            raise ScenarioError(f"vehicle.{key}", f"must equal the rotor vehicle's {key} = {shown} (plant.rotors."
                                f"{'params' if key not in r else key}; the controller's model of the rotor vehicle)",
                                cfg["vehicle"][key], related=(f"plant.rotors.{key}", "plant.rotors.params"))
    mn = plant_cfg.get("mocap_noise")
    noise = None
    if mn is not None and mn["enabled"]:
        try:
            noise = MocapNoise(pos=mn["pos"], vel=mn["vel"], att=mn["att"], rate=mn["rate"])
        except ParameterError as exc:
            raise _scenario_error(exc) from None
    plant = RotorPlant(params, wind=r["wind"], noise=noise)
    consts = rotor_consts(params, r["sample_rate"], body)
    control = rotor_control(controller, consts, sample_rate=r["sample_rate"], lag_compensation=r["lag_compensation"],
                            feedback=True)
    return plant, RotorRun(control, int(mn["seed"]) if mn is not None else 0)

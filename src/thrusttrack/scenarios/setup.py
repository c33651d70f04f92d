"""What a built scenario hands to :func:`thrusttrack.simulate` (no JAX here)."""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["Setup", "RotorRun"]


class RotorRun(NamedTuple):
    """What a rotor-plant scenario ([plant.rotors]) adds: the controller for the rotor
    plant (``thrusttrack.rotors.RotorControl``: the scenario's law with the RotorPy
    adapter's step) and the motion-capture noise's seed (``plant.mocap_noise.seed``).
    The run is ``simulate_rotors(control, controller.trajectory, plant, state0, seed=seed, **sim)``."""

    control: Any
    seed: int = 0


class Setup(NamedTuple):
    """Everything a run needs: ``simulate(controller, state0, plant=plant, **sim)``.

    rotors : a :class:`RotorRun` when the scenario has [plant.rotors] (``plant`` is then a
    ``thrusttrack.rotors.RotorPlant``), else None.
    governor : the ``thrusttrack.laws.governor.Governor`` of a guaranteed scenario (a
    ``thrusttrack.laws.schedule.ScheduledGovernor`` with ``governor.replan``; its
    controller then tracks the governed reference of ``state0`` and ``sim`` has its ext0),
    or None. Other initial states need their own plan (``governor.plan``).
    """

    controller: Any   # thrusttrack.Backstepping
    plant: Any        # thrusttrack.Plant
    state0: Any       # thrusttrack.State
    sim: dict
    governor: Any = None
    rotors: Any = None

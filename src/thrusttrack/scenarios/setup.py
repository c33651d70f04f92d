"""What a built scenario hands to :func:`thrusttrack.simulate` (no JAX here)."""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["Setup"]


class Setup(NamedTuple):
    """Everything a run needs: ``simulate(controller, state0, plant=plant, **sim)``.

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

"""Optional integrations with other simulators (each needs its extra: thrusttrack[basilisk], thrusttrack[rotorpy]).

* :mod:`thrusttrack.integrations.rotorpy` — RotorPy: ``RotorPyController`` (RotorPy's
  controller interface around thrusttrack's law), trajectories both ways.
* :mod:`thrusttrack.integrations.basilisk` — Basilisk.

Nothing is imported here: importing a submodule without its extra raises an
``ImportError`` that names the extra to install.
"""

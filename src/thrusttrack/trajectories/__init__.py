"""Reference trajectories (p_d … p_d⁽⁴⁾ and a heading) for the tracking laws."""

from .analytic import Circle, FigureEight, Helix, Hover, Lissajous, Setpoint
from .base import Differentiation, Reference, Trajectory, taylor_derivatives
from .function import FromFunction
from .heading import ConstantYaw, Direction, DirectionFunction, Yaw
from .minsnap import MinimumSnap
from .steps import Steps

__all__ = [
    "Reference", "Trajectory", "Differentiation", "taylor_derivatives",
    "Setpoint", "Hover", "Circle", "Helix", "FigureEight", "Lissajous",
    "FromFunction", "MinimumSnap", "Steps",
    "ConstantYaw", "Yaw", "Direction", "DirectionFunction",
]

"""Tracking laws. ``law`` is the one pure function; ``Backstepping`` wraps it."""

from .backstepping import Command, Diagnostics, Ext, law, n_eps
from .controller import Backstepping, Evaluation, Guarantee
from .observer import Observer, ObserverState
from .params import Heading, LawParams, Redesign

__all__ = ["law", "Ext", "Command", "Diagnostics", "n_eps", "Backstepping", "Evaluation", "Guarantee",
           "Heading", "LawParams", "Redesign", "Observer", "ObserverState"]

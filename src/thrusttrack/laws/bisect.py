"""The largest certified value of a one-parameter family: bisection on a log scale.

Every ``largest_*`` search of the certificates (the sample period, the uncertainty's
multiple, the observed uncertainty's multiple, the sampled map's period) asks the same
question of a monotone predicate: true up to a threshold, false beyond it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["largest_true"]


def largest_true(ok: Callable[[float], bool], lo: float, hi: float, iterations: int) -> float:
    """The largest x in [lo, hi] found with ``ok(x)`` true, for ``ok`` true below a threshold and
    false above it: ``hi`` if ok(hi), 0 if not ok(lo), else the lower end of the bracket after
    ``iterations`` halvings of log(hi/lo) (so ok holds at the value returned)."""
    lo, hi = float(lo), float(hi)
    if ok(hi):
        return hi
    if not ok(lo):
        return 0.0
    for _ in range(int(iterations)):
        mid = float(np.sqrt(lo * hi))
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo

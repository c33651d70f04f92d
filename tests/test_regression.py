"""Behaviour unchanged: the closed loops of the built-in scenarios and one robust run
against the values recorded from the code before the house refactor (issue 12).

tests/data/regression_before.json was written by tests/data/record_regression.py from
the pristine tree (its commit is in the file); the runs are defined in that script, so
the test re-runs exactly what was recorded.

Tolerance: a refactor that only moves code reproduces every operation, and the numbers
agree bit for bit; one that reorders a sum (a split function, a fused kernel) changes
results by a few ulps per step, which the contracting closed loop does not amplify:
over a few thousand RK4 steps they stay ~1e-14 of a quantity's size. So each recorded
field is compared to 1e-12 of its size over the run (the largest magnitude of that
field at the recorded times, so components and errors that pass through zero are
judged on the quantity's scale, not their own). A larger difference is a change of
behaviour: find its cause, do not widen this.
"""

import importlib.util
import json
import math
import os

import numpy as np
import pytest

from thrusttrack import Backend

HERE = os.path.dirname(os.path.abspath(__file__))
_spec = importlib.util.spec_from_file_location("record_regression", os.path.join(HERE, "data", "record_regression.py"))
rec = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rec)

with open(os.path.join(HERE, "data", "regression_before.json")) as fh:
    BEFORE = json.load(fh)["runs"]

RTOL = 1e-12


def _close(name, new, old, scale):
    new, old = np.asarray(new, dtype=float), np.asarray(old, dtype=float)
    assert new.shape == old.shape, f"{name}: shape {new.shape} != recorded {old.shape}"
    assert np.array_equal(np.isnan(new), np.isnan(old)), f"{name}: nan at other places ({new} vs {old})"
    ok = ~np.isnan(old)
    err = np.max(np.abs(new[ok] - old[ok]), initial=0.0)
    assert err <= RTOL * scale, f"{name}: differs by {err:.3g} (scale {scale:.3g}, allowed {RTOL * scale:.3g})"


@pytest.mark.parametrize("backend", [Backend.JAX, Backend.C])
@pytest.mark.parametrize("name", list(rec.RUNS))
def test_closed_loop_unchanged(name, backend):
    """XLA (what was recorded) and the generated C (simulate's default): the C prints the
    same jaxpr, so it differs from XLA as a reordered sum does, by the C library's and
    XLA's last bits (sin, cos, sqrt ...) per operation, within the same RTOL."""
    old = BEFORE[name]
    res = rec.run_case(name, backend)
    assert res.backend == backend.value
    new = rec.snapshot(res)
    assert new["n_records"] == old["n_records"]
    assert new["t"] == old["t"]
    for f in rec.STATE_FIELDS:
        _close(f"{name}.{f}", new[f], old[f], float(np.max(np.abs(np.asarray(old[f], dtype=float)))) or 1.0)
    s_new, s_old = new["summary"], old["summary"]
    err_scale = s_old["max_position_error_m"]
    for k in rec.SUMMARY_FIELDS:
        a, b = s_new[k], s_old[k]
        if isinstance(b, (str, bool)) or b is None:
            assert a == b, f"{name}.summary.{k}: {a!r} != recorded {b!r}"
        elif k.endswith("position_error_m"):
            _close(f"{name}.summary.{k}", a, b, err_scale)
        elif k == "V_max_rise":  # a rise of V is judged against V's size
            _close(f"{name}.summary.{k}", a, b, s_old["V_initial"])
        elif k == "final_heading_error_rad" and backend is Backend.C:
            # In robust-readme the heading error starts at exactly 0 and nothing excites
            # yaw: its ~2e-12 rad is made of rounding alone, so against its own size it is a
            # bit-identity check (XLA's path above keeps it). Another rounding (the C
            # library's) is judged on an angle's scale, 1 rad (measured: 3e-17 rad apart).
            _close(f"{name}.summary.{k}", a, b, 1.0)
        else:
            scale = float(np.max(np.abs(np.asarray(b, dtype=float)))) if not (isinstance(b, float) and math.isnan(b)) else 1.0
            _close(f"{name}.summary.{k}", a, b, scale or 1.0)

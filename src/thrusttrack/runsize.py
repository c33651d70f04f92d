"""How much memory a run's records need, checked before anything is compiled.

A run keeps ``n_records + 1`` records of every series (:class:`thrusttrack.SimResult`):
about :data:`RECORD_FLOATS` float64 numbers each, held a few times over while they are
gathered and converted (:data:`COPIES`). :func:`check_run_size` compares that with the
memory this machine has available and refuses a run that cannot fit, naming
``t_final``, ``dt`` and ``record_every`` and the largest horizon that fits, instead of
letting XLA fail (or the machine swap) after the compile.

:func:`output_bytes` bounds the size of the files ``thrusttrack run`` writes from the
record count alone (checked against the free disk space before the run).
"""

from __future__ import annotations

import os

from .errors import ParameterError

__all__ = ["RECORD_FLOATS", "COPIES", "available_memory", "record_bytes", "check_run_size", "check_spec", "plan",
           "CSV_COLUMNS", "output_bytes", "size_text"]

RECORD_FLOATS = 64   # t, p, v, R, ω, u, u̇, thrust, τ, τ_cmd, ü, V, W, heading, V_heading, p_d, v_d, δ, δ_ω, g_d (49) + observer (12)
COPIES = 3           # the device buffer, the unpacked series, the host arrays


def available_memory() -> int | None:
    """Bytes this process can still allocate without swapping (Linux ``MemAvailable``;
    elsewhere the free physical pages), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def record_bytes(n_records: int, batch: int = 1) -> int:
    """Bytes the records of a run (or of ``batch`` runs) take, copies included."""
    return (int(n_records) + 1) * RECORD_FLOATS * 8 * COPIES * int(batch)


def _gb(n: float) -> str:
    return f"{n / 1e9:.3g} GB" if n >= 1e8 else f"{n / 1e6:.3g} MB"


def size_text(n: float) -> str:
    """A byte count as people read it: ``750 MB``, ``1.2 GB``, ``31 kB``."""
    return _gb(n) if n >= 1e6 else f"{max(n, 0) / 1e3:.3g} kB"


CSV_COLUMNS = 55          # scalar columns of timeseries.csv: 49, and 6 more with an observer (d̂, d̂_ω)
CSV_NUMBER_BYTES = 25     # the longest shortest-repr of a float64 ("-1.2345678901234567e-100") and its comma
FIGURE_BYTES = 1_000_000  # an allowance per PNG (they are 0.1–0.4 MB at 150 dpi)
SMALL_BYTES = 100_000     # summary.json, scenario.toml


def output_bytes(records: int, columns: int = CSV_COLUMNS) -> dict:
    """An upper bound of the size of each file ``thrusttrack run`` writes for ``records``
    stored samples (bytes): the CSV at its longest numbers, the NPZ uncompressed (it is
    compressed: typically half of that; the CSV typically two thirds). ``columns``: the
    CSV's scalar columns (a rotor-plant run has 2 per rotor more: its speeds and commands)."""
    n, c = int(records), int(columns)
    return {"timeseries.npz": n * c * 8 + 10_000, "timeseries.csv": n * c * CSV_NUMBER_BYTES + 1_000,
            "path3d.png": FIGURE_BYTES, "histories.png": FIGURE_BYTES, "summary.json": SMALL_BYTES,
            "scenario.toml": SMALL_BYTES}


def check_run_size(*, n_records: int, steps_per_record: int, t0: float, t_final: float, dt: float,
                   record_every: int, batch: int = 1, records: bool = True, available: int | None = None) -> None:
    """Raise :class:`thrusttrack.ParameterError` (field ``t_final``) if the records of this run
    would not fit in the memory available (``available`` bytes; default: measured now).

    The message names ``t_final``, ``dt`` and ``record_every``, what the run would need,
    what is available, and the largest ``t_final`` that fits at this ``dt`` and
    ``record_every``. Nothing is checked when ``records`` is False (a summary-only run
    keeps nothing per step)."""
    if not records:
        return
    avail = available_memory() if available is None else int(available)
    if avail is None:
        return
    need = record_bytes(n_records, batch)
    if need <= avail:
        return
    per_record = record_bytes(1, batch) / 2          # bytes of one more record
    fit = max(int(avail // per_record) - 1, 0)       # records that fit
    t_max = t0 + fit * steps_per_record * dt
    runs = f" × {batch} runs" if batch > 1 else ""
    raise ParameterError(
        "t_final",
        f"the records of this run would need {_gb(need)} ({n_records + 1:,} records{runs} of t_final = {t_final:g} s "
        f"at dt = {dt:g} s, record_every = {record_every}) but {_gb(avail)} of memory is available; "
        f"the largest t_final that fits is {t_max:.4g} s at this dt and record_every "
        f"(or record less often: a larger record_every)", t_final)


def check_spec(spec, t0, t_final, dt, batch: int = 1) -> None:
    """:func:`check_run_size` for a run specification (``n_records``, ``record_every``,
    ``n_sub``, ``records``), as ``simulate`` and ``simulate_batch`` call it on entry."""
    check_run_size(n_records=spec.n_records, steps_per_record=spec.record_every * max(spec.n_sub, 1),
                   t0=float(t0), t_final=float(t_final), dt=float(dt), record_every=spec.record_every,
                   batch=batch, records=spec.records)


def plan(t_final: float, dt: float, control_rate: float | None = None, record_every: int = 1,
         t0: float = 0.0) -> dict:
    """What a run of these options integrates, by the rules of :func:`thrusttrack.simulate`:

    the horizon is first rounded to a whole number of steps, ``round((t_final − t0)/dt)``
    (sampled: of control periods), then up to whole records of ``record_every`` steps
    (periods). Returns ``steps`` (RK4 steps run), ``records`` (n_records + 1 stored
    samples) and ``t_end`` (the time the run ends at, s; may differ from t_final)."""
    n_steps = int(round((t_final - t0) / dt))
    if control_rate is None:
        n_sub, units = 1, n_steps
    else:
        n_sub = int(round(1.0 / (control_rate * dt)))
        units = max(1, int(round(n_steps / n_sub)))
    n_records = -(-units // int(record_every))
    steps = n_records * int(record_every) * n_sub
    return {"steps": steps, "records": n_records + 1, "t_end": t0 + steps * dt, "n_records": n_records,
            "steps_per_record": int(record_every) * n_sub}

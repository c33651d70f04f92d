"""The ``thrusttrack`` command: run scenarios, list and show them, sweep and compare.

One concept: the command line (argument parsing, and the wiring of each command to the
public API: scenario in, outputs and exit code out).

    thrusttrack run [SCENARIO|FILE] [--out DIR] [--set KEY=VALUE ...] [--quiet] [--no-cache]
                    [--progress auto|always|never] [--plant builtin|basilisk] [--outputs npz,csv,png,json]
    thrusttrack scenarios
    thrusttrack show [SCENARIO|FILE] [--set KEY=VALUE ...]
    thrusttrack sweep SCENARIO [--n N] [--seed S] [--out DIR] [--replay CASE] [--progress ...] ...
    thrusttrack compare [SCENARIO] [--controllers a,b,...] [--plant builtin|rotorpy] [--out DIR]
    thrusttrack crazyflie sil --firmware PATH [--scenario crazyflie] [--out DIR] [--cases ...]

Exit codes: 0 the run ended with status OK; 1 the run finished but its status is a
failure (THRUST_REVERSED, NONFINITE, …; the outputs are written); 2 bad input (one
line on stderr naming the file, the key and what is allowed; nothing written), an
``--out`` that is not a folder or cannot be one (a file, a path through a file, a
folder of other files) included; 3 the file system refuses the outputs (no
permission, a read-only file system, not enough free space: checked before the run,
by doing what the write does); 130 interrupted (Ctrl-C, also while XLA compiles or
runs; nothing written).

This module only wires the public API: :mod:`thrusttrack.scenarios` loads and runs,
:class:`thrusttrack.SimResult` exports and plots. ``--help``, ``scenarios`` and
``show`` do not import JAX; ``run`` imports it when it builds and simulates, and draws
its figures in a second process started before the run (:mod:`thrusttrack.figure_process`:
matplotlib is imported there, on another core, while this process simulates).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings

from .exitcodes import EXIT_BAD_INPUT, EXIT_FAILED_RUN, EXIT_INTERRUPTED, EXIT_OK, EXIT_OUTPUT  # noqa: F401

__all__ = ["main", "OUTPUT_FILES", "COMMANDS"]

OUTPUT_FILES = ("path3d.png", "histories.png", "timeseries.npz", "timeseries.csv", "summary.json", "scenario.toml")
OUTPUT_KINDS = {"npz": ("timeseries.npz",), "csv": ("timeseries.csv",), "png": ("path3d.png", "histories.png"),
                "json": ("summary.json",)}   # --outputs; scenario.toml is always written
CSV_DEFAULT_MAX_BYTES = 100e6  # without --outputs, a timeseries.csv larger than this is left out (said in the log)
WRITING_NOTE_BYTES = 10e6      # outputs at least this large are announced before they are written
PROGRESS_MIN_STEPS = 10_000    # "auto" shows the bar for runs of at least this many RK4 steps
ANNOUNCE_MIN_STEPS = 100_000   # runs at least this long say what is compiled and how long the run is
SET_HELP = ("override a scenario key, value in TOML syntax (e.g. controller.kp=5, reference.center=[0,0,2], "
            "simulation.t_final=30); repeatable")
PROGRESS_HELP = "progress on stderr: auto = on a terminal, for long jobs; always (plain lines when not a terminal); never"


def install_hint(extra: str) -> str:
    """How to install an optional extra from the checkout (the package is not on PyPI yet)."""
    return f"pip install '.[{extra}]' (in the thrusttrack checkout)"


class _UsageError(Exception):
    """Bad command-line usage (argparse); reported in one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(f"{message} (see `{self.prog} --help`)")


def _common(p, default_scenario: str | None, what: str) -> None:
    if default_scenario is None:
        p.add_argument("scenario", help=f"a built-in name (see `thrusttrack scenarios`) or a .toml file; {what}")
    else:
        p.add_argument("scenario", nargs="?", default=default_scenario,
                       help=f"a built-in name (see `thrusttrack scenarios`) or a .toml file; default: {default_scenario}")
    p.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[], help=SET_HELP)


def _add_run(sub):
    r = sub.add_parser("run", help="simulate a scenario and write figures, data and a summary")
    _common(r, "quadrotor", "")
    r.add_argument("--out", metavar="DIR", help="output folder (default: ./thrusttrack-out/<scenario>)")
    r.add_argument("--quiet", action="store_true", help="no progress and no summary table")
    r.add_argument("--no-cache", action="store_true", help="do not use the persistent JAX compilation cache")
    r.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                   help=f"{PROGRESS_HELP} (auto: runs of ≥ {PROGRESS_MIN_STEPS} steps)")
    r.add_argument("--plant", choices=("builtin", "basilisk"), default="builtin",
                   help="the simulator: thrusttrack's own plant (default) or Basilisk (needs the basilisk extra: "
                        f"{install_hint('basilisk')}; sampled at simulation.control_rate, default 10 Hz)")
    r.add_argument("--outputs", metavar="KINDS",
                   help="the files to write, comma-separated from npz, csv, png, json (scenario.toml is always "
                        f"written); default: all, but no timeseries.csv over {CSV_DEFAULT_MAX_BYTES / 1e6:g} MB")


def _add_scenarios(sub):
    sub.add_parser("scenarios", help="list the built-in scenarios")


def _add_show(sub):
    s = sub.add_parser("show", help="print a scenario with every default filled in (validated against the schema)")
    _common(s, "quadrotor", "")


def _add_sweep(sub):
    w = sub.add_parser("sweep", help="Monte Carlo robustness sweep around a scenario (crash-safe, resumable)")
    _common(w, None, "e.g. quadrotor-hover")
    w.add_argument("--n", type=int, default=1000, help="number of cases (default 1000)")
    w.add_argument("--seed", type=int, default=0, help="case i is drawn from the seed and i alone (default 0)")
    w.add_argument("--chunk", type=int, default=250,
                   help="cases per batched chunk, the unit of resumption (default 250; at most --n)")
    w.add_argument("--max-attitude-deg", type=float, default=180.0,
                   help="initial attitude error bound in degrees; 180 = uniform on SO(3) (default)")
    w.add_argument("--position-error", type=float, default=1.0, help="radius of the initial position error ball, m (default 1)")
    w.add_argument("--velocity-error", type=float, default=0.0, help="radius of the initial velocity error ball, m/s (default 0)")
    w.add_argument("--body-rate", type=float, default=0.0,
                   help="radius of the ball of initial body rates around the scenario's, rad/s, uniform (default 0)")
    w.add_argument("--disturbance", type=float, default=0.0,
                   help="bound of a band-limited random unknown force per case, N (default 0: none)")
    w.add_argument("--tol", type=float, default=0.01, help="converged: final position error below this, m (default 0.01)")
    w.add_argument("--out", metavar="DIR", help="the sweep's store (default ./thrusttrack-out/<scenario>-sweep-n<N>-seed<S>)")
    w.add_argument("--replay", type=int, metavar="CASE",
                   help="run this one case alone and write its figures, data and a scenario.toml that repeats it")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the chunks on a Dask cluster: tcp://HOST:PORT of a `dask scheduler`, or local:N "
                        f"for a local cluster of N workers (needs the dask extra: {install_hint('dask')}); "
                        "default: here, in this process")
    w.add_argument("--quiet", action="store_true", help="no progress and no summary")
    w.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                   help=f"{PROGRESS_HELP} (auto: sweeps of more than one chunk)")
    w.add_argument("--no-cache", action="store_true", help="do not use the persistent JAX compilation cache")


def _add_compare(sub):
    from .compare import CONTROLLERS, PLANTS

    c = sub.add_parser("compare", help="several controllers on one scenario (same reference, start and disturbance): "
                       "a table and overlay plots")
    _common(c, "quadrotor", "")
    c.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help=f"comma-separated, from {', '.join(CONTROLLERS)} (default: all)")
    c.add_argument("--plant", choices=PLANTS, default="builtin",
                   help="thrusttrack's own plant (default) or RotorPy's Multirotor (needs the rotorpy extra: "
                        f"{install_hint('rotorpy')})")
    c.add_argument("--vehicle", default="crazyflie", help="RotorPy vehicle with --plant rotorpy (default crazyflie)")
    c.add_argument("--observer-gain", type=float, metavar="L", help="observer gain, 1/s (default 2√(kp/m))")
    c.add_argument("--attitude-bandwidth", type=float, metavar="W",
                   help="the baselines' attitude loop, rad/s (default 4√(kp/m))")
    c.add_argument("--rms-from", type=float, default=0.0, metavar="T", help="RMS error over t ≥ T s (default 0)")
    c.add_argument("--settle-tol", type=float, default=0.01, metavar="M", help="settle tolerance, m (default 0.01)")
    c.add_argument("--out", metavar="DIR", help="output folder (default: ./thrusttrack-out/<scenario>-compare, or "
                   "<scenario>-compare-rotorpy-<vehicle> with --plant rotorpy)")
    c.add_argument("--quiet", action="store_true", help="no progress and no table")
    c.add_argument("--progress", choices=("auto", "always", "never"), default="auto", help=PROGRESS_HELP)
    c.add_argument("--no-cache", action="store_true", help="do not use the persistent JAX compilation cache")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="thrusttrack", description="Trajectory tracking of underactuated rigid bodies: "
                "run the paper's scenarios or your own TOML files.")
    from . import __version__
    p.add_argument("--version", action="version", version=f"thrusttrack {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add, _ in COMMANDS.values():
        add(sub)
    return p


# ----------------------------------------------------------------------------
# the persistent compilation cache, progress, the summary table
# ----------------------------------------------------------------------------

def _configure_cache(enabled: bool, err) -> None:
    """The persistent compilation cache on (every program, before the first compile) or off."""
    from . import cache

    if enabled:
        cache.enable(min_compile_time_s=0.0, warn=lambda m: print(f"thrusttrack: warning: {m}", file=err))
    else:
        cache.disable()


def _fmt(x, unit: str = "", spec: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:{spec}}{' ' + unit if unit else ''}"


RESOLUTION = 1e-9   # a vector's components below this fraction of its largest print as 0 (rounding noise)


def _components(values, scale: float = 1.0, spec: str = ".3g") -> list[str]:
    """The components of a vector as text, those below :data:`RESOLUTION` × the largest
    printed as 0 (a component that is zero but for float64 rounding, e.g. 4e-16 mN·m)."""
    big = max((abs(v) for v in values), default=0.0)
    return ["0" if abs(v) <= RESOLUTION * big else _fmt(scale * v, "", spec) for v in values]


def _horizon_text(cfg: dict, summary: dict, ran: dict) -> str:
    sim = cfg["simulation"]
    rate = summary["control_rate_hz"]
    text = (f"t_final {_fmt(sim['t_final'], 's', 'g')}, dt = {_fmt(summary['dt_s'], 's', 'g')}: "
            f"ran {ran['steps']} steps to t = {ran['t_end']:.6g} s ({ran['records']} records), "
            + (f"control sampled at {rate:g} Hz" if rate else "continuous control"))
    if abs(ran["t_end"] - sim["t_final"]) > 1e-9 * max(1.0, abs(sim["t_final"])):
        text += " (the horizon is rounded to whole steps, then up to whole records)"
    if summary["t_fail"] is not None:
        what = "thrust reversed" if summary["status"] == "THRUST_REVERSED" else "stopped"
        text += f"; {what} at t = {summary['t_fail']:g} s"
    return text


def _table(scn, summary: dict, dest: str, wall: float, ran: dict, written=OUTPUT_FILES) -> str:
    s = summary
    sat = s["saturation"]
    if sat:
        parts = []
        if "torque" in sat:
            parts.append("torque x/y/z " + " / ".join(f"{100 * f:.1f} %" for f in sat["torque"])
                         + f" (any {100 * sat['torque_any']:.1f} %)")
        if "thrust_min" in sat:
            parts.append(f"thrust at min {100 * sat['thrust_min']:.1f} %, at max {100 * sat['thrust_max']:.1f} %")
        sat_text = "; ".join(parts) + " of the records"
    elif "rotors" in s:
        r = s["rotors"]
        sat_text = (f"mixer active at {100 * r['saturation_fraction']:.1f} % of the control samples; rotor speeds "
                    f"{r['speed_min_rad_s']:.4g} to {r['speed_max_rad_s']:.4g} rad/s (range "
                    f"{r['speed_range_rad_s'][0]:g} to {r['speed_range_rad_s'][1]:g})")
    else:
        sat_text = "no actuator limits"
    rows = [
        ("scenario", f"{scn.name}  ({scn.source}{', --set ' + ' '.join(scn.overrides) if scn.overrides else ''})"),
        ("status", s["status"] + ("" if s["ok"] else f": {s['message']}")),
        ("horizon", _horizon_text(scn.config, s, ran)),
        ("position error", f"final {_fmt(s['final_position_error_m'], 'm')}, RMS {_fmt(s['rms_position_error_m'], 'm')}, "
                           f"max {_fmt(s['max_position_error_m'], 'm')}"),
        ("settle time", f"{_fmt(s['settle_time_s'], 's', '.4g')} (error < {s['settle_tol_m'] * 100:g} cm from then on)"
         if s["settle_time_s"] is not None and not math.isnan(s["settle_time_s"])
         else f"never (the error is ≥ {s['settle_tol_m'] * 100:g} cm at the end)"),
        ("thrust u", f"min {_fmt(s['min_thrust_N'], 'N')}, peak {_fmt(s['peak_thrust_N'], 'N')}"),
        ("peak torque", "x/y/z " + " / ".join(_components(s["peak_torque_Nm"], 1e3)) + " mN·m"),
        ("saturation", sat_text),
        ("Lyapunov V", f"{_fmt(s['V_initial'])} → {_fmt(s['V_final'])}, non-increasing: "
                       + ("yes" if s["V_monotone"] else f"no (largest rise {_fmt(s['V_max_rise'])})")),
        ("time", f"compile {s['compile_time_s']:.1f} s, simulate {s['run_time_s']:.1f} s, total {wall:.1f} s"),
        ("outputs", f"{dest}{os.sep}  ({', '.join(written)})"),
    ]
    if "feedback_governor" in s:
        g = s["feedback_governor"]
        rows.insert(-2, ("feedback gov.", f"margin Δ min {_fmt(g['margin_min'])} (threshold Γ_c ≥ {_fmt(g['threshold_min'])}"
                                          f"), V2 max {_fmt(g['V2_max'])}; target w at the end "
                                          f"{_fmt(g['w_to_desired_final_m'], 'm')} from p_d"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def _erg_summary(result) -> dict:
    """The feedback governor's numbers of a run (summary.json ``feedback_governor``): the least
    recorded margin Δ and threshold Γ_c, the largest V2, and the target's final distance to p_d."""
    import numpy as np

    return {"margin_min": float(np.min(result.erg_margin)), "threshold_min": float(np.min(result.erg_threshold)),
            "V2_max": float(np.max(result.V)), "w_final": [float(x) for x in result.erg_w[-1]],
            "w_to_desired_final_m": float(np.linalg.norm(result.erg_w[-1] - result.p_d[-1]))}


def _initial_state(result) -> dict:
    """The recorded initial state (what the run started from), for summary.json."""
    return {"p": [float(x) for x in result.p[0]], "v": [float(x) for x in result.v[0]],
            "R": [[float(x) for x in row] for row in result.R[0]], "w": [float(x) for x in result.w[0]],
            "u": float(result.u[0]), "u_dot": float(result.u_dot[0])}


def _write_outputs(dest: str, scenario_toml: str, result, summary: dict, title: str, figures=None,
                   files=OUTPUT_FILES) -> None:
    """The ``files`` (of OUTPUT_FILES) into a temporary folder, then moved into place
    (:func:`thrusttrack.outputs.atomic_folder`).

    ``figures``: a :class:`thrusttrack.figure_process.FigureProcess` started before the
    run; it draws the PNGs while this process writes the data files. Without it they are
    drawn here, after the data."""
    from .outputs import atomic_folder
    from .result import jsonable

    pngs = "path3d.png" in files

    def fill(tmp):
        try:
            if figures is not None and pngs:
                figures.draw(result, tmp, title)
            if "timeseries.npz" in files:
                result.to_npz(os.path.join(tmp, "timeseries.npz"))
            if "timeseries.csv" in files:
                result.to_csv(os.path.join(tmp, "timeseries.csv"))
            if "summary.json" in files:
                with open(os.path.join(tmp, "summary.json"), "w", encoding="utf-8") as fh:
                    json.dump(jsonable(summary), fh, indent=2, ensure_ascii=False)
                    fh.write("\n")
            with open(os.path.join(tmp, "scenario.toml"), "w", encoding="utf-8") as fh:
                fh.write(scenario_toml)
            if not pngs:
                pass
            elif figures is not None:
                figures.wait()
            else:
                import matplotlib.pyplot as plt

                for fig in result.plot(tmp, title=title).values():
                    plt.close(fig)
        except BaseException:
            if figures is not None:  # it may be writing into tmp: ended before tmp is removed
                figures.close()
            raise

    atomic_folder(dest, fill)


def _figure_process():
    """The process that draws the figures while the run simulates (figure_process.py);
    None, with a warning, if it cannot be started (the figures are then drawn after the run)."""
    from .figure_process import FigureProcess

    try:
        return FigureProcess()
    except OSError as exc:
        warnings.warn(f"cannot start a process for the figures ({exc}); drawing them after the run",
                      RuntimeWarning, stacklevel=2)
        return None


def _prepare(dest: str, allowed=OUTPUT_FILES) -> None:
    """Before any work: refuse a bad --out (exit 2) and an unwritable one (exit 3)."""
    from .outputs import check_destination, check_writable

    check_destination(dest, allowed)
    check_writable(dest)


def _announce(err, name: str, cfg: dict, ran: dict, quiet: bool) -> None:
    from .progress import echo

    if quiet or ran["steps"] < ANNOUNCE_MIN_STEPS:
        return
    sim = cfg["simulation"]
    law = "robust" if "redesign" in cfg["controller"] else "nominal"
    echo(f"thrusttrack: {name}: compiling the closed loop ({law} law, RK4, "
         + (f"control at {_control_rate(cfg):g} Hz" if _control_rate(cfg) else "continuous control")
         + (", the rotor plant" if _rotors(cfg) is not None else "")
         + f"; the first run of a new shape compiles for a while, later runs load it from the cache), then "
         f"{ran['steps']:,} steps of dt = {sim['dt']:g} s to t = {ran['t_end']:g} s, {ran['records']:,} records", err)


def _chosen_outputs(text: str | None, ran: dict, err, quiet: bool) -> tuple[str, ...]:
    """The files to write: ``--outputs`` (kinds of OUTPUT_KINDS), or by default all but a
    timeseries.csv over CSV_DEFAULT_MAX_BYTES (said on stderr). scenario.toml always."""
    from .errors import ParameterError
    from .progress import echo
    from .runsize import output_bytes, size_text

    if text is not None:
        kinds = [k.strip() for k in text.split(",") if k.strip()]
        bad = [k for k in kinds if k not in OUTPUT_KINDS]
        if bad or not kinds:
            raise ParameterError("--outputs", f"must be a comma-separated list of {', '.join(OUTPUT_KINDS)} "
                                 "(scenario.toml is always written)", text)
        chosen = {f for k in kinds for f in OUTPUT_KINDS[k]}
        return tuple(f for f in OUTPUT_FILES if f in chosen or f == "scenario.toml")
    csv_bytes = output_bytes(ran["records"], ran["columns"])["timeseries.csv"]
    if csv_bytes <= CSV_DEFAULT_MAX_BYTES:
        return OUTPUT_FILES
    if not quiet:
        echo(f"thrusttrack: timeseries.csv left out: at {ran['records']:,} records it would take up to "
             f"{size_text(csv_bytes)} (the default writes it up to {size_text(CSV_DEFAULT_MAX_BYTES)}); "
             "the same data is in timeseries.npz; --outputs npz,csv,png,json writes it", err)
    return tuple(f for f in OUTPUT_FILES if f != "timeseries.csv")


def _check_space(dest: str, files, ran: dict) -> dict:
    """Before the run: the free space where the outputs go against an upper bound of their
    size (exit 3, naming the folder and both sizes). Returns the sizes of ``files``."""
    from .outputs import check_space
    from .runsize import output_bytes

    sizes = {f: b for f, b in output_bytes(ran["records"], ran["columns"]).items() if f in files}
    check_space(dest, sizes)
    return sizes


def _say_writing(err, dest: str, sizes: dict, quiet: bool) -> None:
    from .progress import echo
    from .runsize import size_text

    if quiet or sum(sizes.values()) < WRITING_NOTE_BYTES:
        return
    echo(f"thrusttrack: writing {', '.join(f'{f} (up to {size_text(b)})' for f, b in sizes.items())} to {dest}", err)


def _rotors(cfg: dict) -> dict | None:
    """The scenario's [plant.rotors] (the rotor plant), or None (the rigid-body plant)."""
    return cfg.get("plant", {}).get("rotors")


def _control_rate(cfg: dict):
    """The rate the controller is sampled at (None: continuous): the rotor plant's
    plant.rotors.sample_rate, else simulation.control_rate."""
    r = _rotors(cfg)
    return r["sample_rate"] if r is not None else cfg["simulation"].get("control_rate")


def _rotor_summary(result, cfg: dict, plant) -> dict:
    """summary.json's "rotors" of a rotor-plant run: the mixer's saturation, the rotor speeds."""
    speeds = result.meta["rotor_speeds"]
    mn = cfg["plant"].get("mocap_noise")
    return {"saturation_fraction": result.meta["rotor_saturation"],
            "speed_min_rad_s": float(speeds.min()), "speed_max_rad_s": float(speeds.max()),
            "speed_range_rad_s": [float(plant.params.speed_min), float(plant.params.speed_max)],
            "mocap_noise": bool(mn is not None and mn["enabled"]),
            "noise_seed": int(mn["seed"]) if mn is not None and mn["enabled"] else None}


def _refuse_rotors(scn, command: str) -> None:
    """``compare`` and ``codegen`` work on the rigid-body plant's objects: a rotor-plant
    scenario is bad input for them (exit 2), with the reason."""
    if _rotors(scn.config) is not None:
        from .errors import ParameterError

        raise ParameterError("scenario", f"{scn.source} has [plant.rotors]: `thrusttrack {command}` works on the "
                             "rigid-body plant (its [limits] and plant); run or sweep the rotor plant, or remove "
                             "[plant.rotors]", scn.name)


def _ran(scn) -> dict:
    """What the run will integrate; a run whose records cannot fit in memory is bad input
    (``simulation.t_final``), found before anything is compiled."""
    from .errors import ParameterError
    from .runsize import CSV_COLUMNS, check_run_size, plan
    from .scenarios import ScenarioError
    from .scenarios.schema import bare_message

    s = scn.config["simulation"]
    ran = plan(s["t_final"], s["dt"], _control_rate(scn.config), s["record_every"])
    # the rotor plant's CSV: its rotor speeds and commands besides (RotorParams: 4 rotors, the mixer's)
    ran["columns"] = CSV_COLUMNS + (8 if _rotors(scn.config) is not None else 0)
    try:
        check_run_size(n_records=ran["n_records"], steps_per_record=ran["steps_per_record"], t0=0.0,
                       t_final=s["t_final"], dt=s["dt"], record_every=s["record_every"])
    except ParameterError as err:
        raise ScenarioError("simulation.t_final", bare_message(err), err.value, scn.blame("simulation.t_final")) from None
    return ran


# ----------------------------------------------------------------------------
# commands
# ----------------------------------------------------------------------------

def _run(args, out, err) -> int:
    from .progress import Progress, wanted
    from .scenarios import load

    tic = time.perf_counter()
    scn = load(args.scenario, args.overrides, build=False)
    basilisk = args.plant == "basilisk"
    if basilisk and _rotors(scn.config) is not None:
        from .errors import ParameterError

        raise ParameterError("--plant", f"basilisk flies the rigid-body plant; {scn.source} has [plant.rotors] "
                             "(the rotor plant, flown by thrusttrack itself): run it without --plant", args.plant)
    if basilisk:
        try:
            from .integrations.basilisk import run_scenario as run_in_basilisk
        except ImportError:
            print(f"thrusttrack: error: --plant basilisk needs Basilisk: {install_hint('basilisk')}", file=err)
            return EXIT_BAD_INPUT
    name = f"{scn.name}-basilisk" if basilisk else scn.name
    dest = args.out if args.out else os.path.join("thrusttrack-out", name)
    _prepare(dest)
    ran = _ran(scn)
    files = _chosen_outputs(args.outputs, ran, err, args.quiet)
    sizes = _check_space(dest, files, ran)
    bar = Progress(err, wanted(args.progress, err, args.quiet, ran["steps"] >= PROGRESS_MIN_STEPS,
                               long=ran["steps"] >= ANNOUNCE_MIN_STEPS), f"{scn.name}")
    # it imports matplotlib on another core while this one simulates
    figures = _figure_process() if "path3d.png" in files else None
    try:
        return _run_and_write(args, out, err, scn, basilisk, dest, ran, bar, figures, tic, files, sizes)
    finally:
        if figures is not None:
            figures.close()


def _run_and_write(args, out, err, scn, basilisk, dest, ran, bar, figures, tic, files, sizes) -> int:
    from . import __version__
    from .interrupt import run_interruptible

    if basilisk:
        from .integrations.basilisk import run_scenario as run_in_basilisk

    def work():
        _configure_cache(not args.no_cache, err)
        scn.build()
        _announce(err, scn.name, scn.config, ran, args.quiet)
        # the bar is passed even when it is not shown: the run is then split into the same
        # chunks either way, and the numbers do not depend on the display (a replay does the same)
        return run_in_basilisk(scn, progress=bar) if basilisk else scn.simulate(progress=bar)

    try:
        result = run_interruptible(work, err=err)
    finally:
        bar.close()
    if result.ok:
        ran = dict(ran, t_end=float(result.t[-1]))
    rotors = _rotors(scn.config) is not None
    summary = {"scenario": scn.name, "source": scn.source, "overrides": list(scn.overrides),
               "plant": "rotors" if rotors else args.plant,
               "thrusttrack_version": __version__, **result.summary(),
               "steps": ran["steps"], "initial_state": _initial_state(result)}
    if rotors:
        summary["rotors"] = _rotor_summary(result, scn.config, scn.build().plant)
    if result.erg_margin is not None:
        summary["feedback_governor"] = _erg_summary(result)
    title = (f"{scn.name} (Basilisk)" if basilisk else scn.name) + ("" if result.ok else f": {result.status.name}")
    _say_writing(err, dest, sizes, args.quiet)
    _write_outputs(dest, scn.to_toml(), result, summary, title, figures, files)
    wall = time.perf_counter() - tic
    if not args.quiet:
        print(_table(scn, summary, dest, wall, ran, files), file=out)
    if not result.ok:
        where = "" if summary["t_fail"] is None else f" at t = {summary['t_fail']:g} s"
        print(f"thrusttrack: run failed: {result.status.name}{where}: {result.status.message} "
              f"(min u = {summary['min_thrust_N']:.4g} N); outputs written to {dest}", file=err)
        return EXIT_FAILED_RUN
    return EXIT_OK


def _scenarios(args, out, err) -> int:
    import tomllib

    from .scenarios import builtin_names, builtin_text

    names = builtin_names()
    w = max(len(n) for n in names)
    for n in names:  # the description only: nothing is built
        print(f"{n:<{w}}  {tomllib.loads(builtin_text(n)).get('description', '')}", file=out)
    return EXIT_OK


def _show(args, out, err) -> int:
    from .scenarios import load

    out.write(load(args.scenario, args.overrides, build=False).to_toml())
    return EXIT_OK


def _sweep(args, out, err) -> int:
    from .interrupt import run_interruptible
    from .scenarios import load
    from .sweep import SweepSpec

    spec = SweepSpec(n=args.n, seed=args.seed, chunk=args.chunk, max_attitude_deg=args.max_attitude_deg,
                     position_error=args.position_error, velocity_error=args.velocity_error,
                     disturbance=args.disturbance, tol=args.tol, body_rate=args.body_rate)
    if args.replay is not None and not 0 <= args.replay < spec.n:
        from .errors import ParameterError

        raise ParameterError("--replay", f"must be a case index in [0, {spec.n - 1}]", args.replay)
    scn = load(args.scenario, args.overrides, build=False)
    from .sweep import check_rotor_spec

    check_rotor_spec(scn, spec)
    if args.replay is not None:
        return _replay(args, out, err, scn, spec)
    if args.scheduler is not None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            print(f"thrusttrack: error: --scheduler: sweeps on a Dask cluster need dask.distributed: "
                  f"{install_hint('dask')}", file=err)
            return EXIT_BAD_INPUT
    dest = args.out or os.path.join("thrusttrack-out", f"{scn.name}-sweep-n{spec.n}-seed{spec.seed}")
    from .outputs import check_writable

    check_writable(os.path.join(dest, "chunks"))
    tic = time.perf_counter()
    from .progress import Progress, echo, wanted

    bar = Progress(err, wanted(args.progress, err, args.quiet, spec.n_chunks > 1, long=spec.n_chunks > 1), "sweep",
                   total=spec.n,
                   unit="case", unit_scale=False)

    def progress(done, total):
        bar.update_to(min(done * spec.chunk, spec.n))

    def report(message):
        if not args.quiet:
            echo(f"thrusttrack: {message}", err)

    def work():
        from .outputs import OutputError
        from .sweep import run_sweep

        _configure_cache(not args.no_cache, err)
        scn.build()
        try:
            return run_sweep(scn, spec, dest, progress=progress, scheduler=args.scheduler, report=report)
        except OutputError:
            raise
        except OSError as exc:  # the store cannot be written: exit 3, naming the folder given
            raise OutputError(dest, exc.strerror or str(exc)) from None

    def cleanup():  # a chunk being written: its temporary file
        chunks = os.path.join(dest, "chunks")
        for d in (dest, chunks):
            if os.path.isdir(d):
                for f in os.listdir(d):
                    if f.startswith(".tmp-"):
                        try:
                            os.unlink(os.path.join(d, f))
                        except OSError:
                            pass

    try:
        result = run_interruptible(work, cleanup=cleanup, err=err,
                                   message=f"thrusttrack: interrupted; the finished chunks are kept in {dest} "
                                           "(the same command resumes)")
    finally:
        bar.close()
    s = result.summary()
    if not args.quiet:
        tm = result.timing
        split = ", ".join(f"{k} {tm[k]:.1f} s" for k in ("compile", "simulate", "rows", "write", "cluster") if k in tm)
        print(f"sweep           {scn.name}: {s['n']} cases, seed {s['seed']}, {time.perf_counter() - tic:.1f} s\n"
              f"time            {split}\n"
              f"converged       {s['converged_fraction']:.2%} (final error < {s['tol_m']:g} m, finite, u ≥ 0)\n"
              f"{_sweep_lines(s)}"
              f"thrust reversed {s['thrust_reversed_fraction']:.2%}; ended at a thrust limit {s['ended_at_thrust_limit_fraction']:.2%}\n"
              f"non-finite      {s['nonfinite_count']}\n"
              f"worst case      {s['worst'][0]['case']} (final error {s['worst'][0]['final_error_m']:.3g} m); "
              f"replay: thrusttrack sweep {args.scenario} --n {spec.n} --seed {spec.seed} --replay {s['worst'][0]['case']}\n"
              f"outputs         {dest}/ (summary.json, results.npz, worst.csv, basin.png, chunks/)", file=out)
    return EXIT_OK if s["nonfinite_count"] == 0 else EXIT_FAILED_RUN


def _sweep_lines(s) -> str:
    """The sweep summary's settle, clip and violation lines (every step, not only records)."""
    q = lambda d, unit: (f"median {d['median']:.4g} / 90 % {d['p90']:.4g} / max {d['max']:.4g} {unit}"  # noqa: E731
                         if d.get("count") else "none")
    c, v = s["clip_time_s"], s["unclipped_command_violations"]
    settle = q(s["settle_time_s"], "s") if s["settle_time_s"].get("count") else "never (no case settled)"
    lines = [f"settled         {s['settled_fraction']:.2%}; settle time {settle}",
             f"RMS error       {q(s['rms_error_m'], 'm')}",
             f"clip active     {c.get('cases_clipping', 0)} cases; time {q(c, 's')}",
             f"unclipped cmd   outside the limits at {v['torque_steps']} steps (torque), {v['thrust_steps']} (thrust), "
             f"in {v['cases']} cases"]
    if "rotors" in s:
        r = s["rotors"]
        f = r["saturation_fraction"]
        lines.append(f"rotor plant     mixer active at median {100 * f['median']:.1f} % / 90 % {100 * f['p90']:.1f} % / "
                     f"max {100 * f['max']:.1f} % of the recorded samples; rotor speeds {r['speed_min_rad_s']:.4g} to "
                     f"{r['speed_max_rad_s']:.4g} rad/s")
    if "governor" in s:
        g = s["governor"]
        lines.append(f"governor        {g['not_planned']} cases not planned; sigma {q(g['sigma_1_per_s'], '1/s')}")
    return "".join(line + "\n" for line in lines)


def _replay(args, out, err, scn, spec) -> int:
    from .interrupt import run_interruptible
    from .sweep import case_scenario

    dest = args.out or os.path.join("thrusttrack-out", f"{scn.name}-seed{spec.seed}-case{args.replay}")
    _prepare(dest)

    from .progress import Progress, wanted

    ran = _ran(scn)
    files = _chosen_outputs(None, ran, err, args.quiet)
    sizes = _check_space(dest, files, ran)
    bar = Progress(err, wanted(args.progress, err, args.quiet, ran["steps"] >= PROGRESS_MIN_STEPS,
                               long=ran["steps"] >= ANNOUNCE_MIN_STEPS), f"case {args.replay}")

    def work():
        _configure_cache(not args.no_cache, err)
        scn.build()
        case = case_scenario(scn, spec, args.replay)
        return case, case.simulate(progress=bar)  # as `thrusttrack run` its scenario.toml does

    try:
        case, result = run_interruptible(work, err=err)
    finally:
        bar.close()
    import dataclasses

    summary = {"scenario": scn.name, "case": args.replay, "seed": spec.seed, "sweep_spec": dataclasses.asdict(spec),
               **result.summary(), "initial_state": _initial_state(result)}
    _say_writing(err, dest, sizes, args.quiet)
    _write_outputs(dest, case.to_toml(), result, summary, f"{scn.name}: case {args.replay} (seed {spec.seed})",
                   files=files)
    if not args.quiet:
        print(f"case {args.replay}: {result.status.name}, final error {summary['final_position_error_m']:.3g} m, "
              f"min u {summary['min_thrust_N']:.3g} N; outputs in {dest} (its scenario.toml repeats the case: "
              f"thrusttrack run {os.path.join(dest, 'scenario.toml')})", file=out)
    return EXIT_OK if result.ok else EXIT_FAILED_RUN


def _compare(args, out, err) -> int:
    from .compare import FILES, compare, parse_controllers
    from .interrupt import run_interruptible
    from .outputs import atomic_folder
    from .progress import Progress, wanted
    from .scenarios import load

    tic = time.perf_counter()
    names = parse_controllers(args.controllers)
    scn = load(args.scenario, args.overrides, build=False)
    _refuse_rotors(scn, "compare")
    dest = args.out or os.path.join("thrusttrack-out", f"{scn.name}-compare"
                                    + (f"-rotorpy-{args.vehicle}" if args.plant == "rotorpy" else ""))
    _prepare(dest, FILES)
    if args.plant == "rotorpy":
        try:
            import rotorpy  # noqa: F401
        except ImportError:
            print(f"thrusttrack: error: --plant rotorpy needs RotorPy: {install_hint('rotorpy')}", file=err)
            return EXIT_BAD_INPUT
    bar = Progress(err, wanted(args.progress, err, args.quiet, True), "compare", total=len(names), unit="run")

    def progress(name, i, n):
        bar.update_to(i)
        bar.note(name)

    def work():
        _configure_cache(not args.no_cache, err)
        scn.build()
        from .errors import ParameterError
        from .scenarios import ScenarioError
        from .scenarios.schema import bare_message

        try:
            return compare(scn, names, plant=args.plant, observer_gain=args.observer_gain,
                           attitude_bandwidth=args.attitude_bandwidth, vehicle=args.vehicle, settle_tol=args.settle_tol,
                           rms_from=args.rms_from, progress=progress)
        except ScenarioError:
            raise
        except ParameterError as exc:  # a scenario key (disturbance.wind.gust_rms, …): name the file, and its --set
            if "." in exc.field and not exc.field.startswith("-"):
                raise ScenarioError(exc.field, bare_message(exc), exc.value, scn.blame(exc.field)) from None
            raise

    try:
        cmp = run_interruptible(work, err=err)
        bar.update_to(len(names))
    finally:
        bar.close()
    atomic_folder(dest, lambda tmp: cmp.write(tmp, cmp.scenario_toml))
    if not args.quiet:
        print(cmp.table(), file=out)
        print(f"time {time.perf_counter() - tic:.1f} s; outputs {dest}{os.sep}  ({', '.join(FILES)})", file=out)
    failed = [r for r in cmp.runs if not r.result.ok]
    if failed:
        print("thrusttrack: compare: " + "; ".join(f"{r.name} failed: {r.result.status.name}" for r in failed)
              + f"; outputs written to {dest}", file=err)
        return EXIT_FAILED_RUN
    return EXIT_OK


# name -> (adds its subparser, runs it). A new command registers here.
def _add_codegen(sub):
    c = sub.add_parser("codegen", help="write the scenario's controller as C99 (law and controller step)")
    _common(c, "quadrotor", "")
    c.add_argument("--out", metavar="DIR", help="output folder (default: ./thrusttrack-out/<scenario>-c)")
    c.add_argument("--precision", choices=("float64", "float32"), default=None,
                   help="float64 (double) or float32 (float only: for single-precision FPUs); default float64 "
                        "(the crazyflie target: float32 only)")
    c.add_argument("--name", default=None, help="prefix of the files, types and functions (a C identifier); "
                                                "default tt (the crazyflie target: tt_law)")
    c.add_argument("--target", choices=("c", "crazyflie"), default="c",
                   help="c: the law's C files (default); crazyflie: a Crazyflie firmware app folder with the "
                        "law as its out-of-tree controller (docs/crazyflie.md)")


def _codegen(args, out, err) -> int:
    from .scenarios import load

    _refuse_rotors(load(args.scenario, args.overrides, build=False), "codegen")
    if args.target == "crazyflie":
        from .crazyflie.cli import command  # the firmware app (crazyflie/cli.py)
    else:
        from .codegen.cli import command  # the logic lives in codegen/cli.py (it imports JAX)

    return command(args, out, err)


def _add_crazyflie(sub):
    c = sub.add_parser("crazyflie", help="the Crazyflie firmware: software in the loop (docs/crazyflie.md)")
    csub = c.add_subparsers(dest="crazyflie_command", metavar="SUBCOMMAND", parser_class=_Parser)
    sil = csub.add_parser("sil", help="fly the generated controller beside the firmware's own in its Python bindings")
    from .crazyflie.sil_cli import add_arguments

    add_arguments(sil)


def _crazyflie(args, out, err) -> int:
    if getattr(args, "crazyflie_command", None) is None:
        raise _UsageError("choose a subcommand: sil (see `thrusttrack crazyflie --help`)")
    from .crazyflie.sil_cli import command

    return command(args, out, err)


COMMANDS = {
    "run": (_add_run, _run),
    "scenarios": (_add_scenarios, _scenarios),
    "show": (_add_show, _show),
    "sweep": (_add_sweep, _sweep),
    "compare": (_add_compare, _compare),
    "codegen": (_add_codegen, _codegen),
    "crazyflie": (_add_crazyflie, _crazyflie),
}


LIGHT_COMMANDS = ("scenarios", "show")  # validate and print only: no JAX


def _float64() -> None:
    """thrusttrack computes in float64: the command line is its own process, so it turns
    JAX's 64-bit mode on for the whole process (the library leaves that to the user and
    raises Float64Required without it). Without importing JAX: JAX reads JAX_ENABLE_X64
    when it is first imported (a command refused on bad input never imports it); if it
    already is imported, its configuration is updated. Called in the main thread before
    any work thread starts, so the work sees it."""
    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_enable_x64", True)
    else:
        os.environ["JAX_ENABLE_X64"] = "1"


def main(argv=None) -> int:
    """Entry point of ``thrusttrack``; returns the exit code."""
    out, err = sys.stdout, sys.stderr
    from .errors import ParameterError
    from .outputs import OutputError

    seen = set()

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if text not in seen:  # each warning once, on a line of its own (never after a progress bar)
            seen.add(text)
            from .progress import echo

            echo(f"thrusttrack: warning: {text}", err)

    with warnings.catch_warnings():
        warnings.showwarning = one_line_warning
        try:
            args = _parser().parse_args(argv)
            if args.command is None:
                names = list(COMMANDS)
                raise _UsageError(f"choose a command: {', '.join(names[:-1])} or {names[-1]} (see `thrusttrack --help`)")
            if args.command not in LIGHT_COMMANDS:
                _float64()
            return COMMANDS[args.command][1](args, out, err)
        except _UsageError as exc:
            print(f"thrusttrack: error: {exc}", file=err)
            return EXIT_BAD_INPUT
        except ParameterError as exc:  # ScenarioError included: names the file and the key
            print(f"thrusttrack: error: {exc}", file=err)
            return EXIT_BAD_INPUT
        except OutputError as exc:
            print(f"thrusttrack: error: {exc}", file=err)
            return EXIT_OUTPUT
        except KeyboardInterrupt:
            print("thrusttrack: interrupted; nothing written", file=err)
            return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Every command in README.md and docs/*.md works as written (issue 13, defect 2).

The fenced ``bash``/``sh``/``console`` blocks (and lines starting with ``thrusttrack`` in
plain blocks) are extracted and run in a temporary folder, in the order written, with
small horizons (``--set simulation.t_final=…`` appended; sweeps get a few cases):

* ``thrusttrack …``: run in a subprocess; exit code as the docs say (0, or 1 where the
  next output line says ``exit code 1``), no traceback; identical commands run once.
* ``pip install …`` and ``python3 -m venv …``: checked for shape (the project itself,
  with extras that pyproject.toml defines), not run; nor is the test suite itself.
* ``dask scheduler/worker …`` and ``python examples/… [options]`` synopses: run with
  ``--help`` (they would start servers or fly for minutes).
* a command needing an extra that is not installed is skipped, naming the extra.

The README's library example runs too, with its horizon shortened.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXTRAS = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
T_SHORT = "0.3"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _commands(path: Path):
    """(lineno, text, expected exit code) of every command in the fenced blocks of ``path``."""
    text = path.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        lang, body = m.group(1), m.group(2)
        first = text.count("\n", 0, m.start(2)) + 1
        if lang not in ("bash", "sh", "shell", "console", ""):
            continue
        lines = body.splitlines()
        i = 0
        while i < len(lines):
            line, no = lines[i], first + i
            i += 1
            if lang == "console" or line.startswith("$ "):
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            elif lang == "" and not line.startswith("thrusttrack "):
                continue
            while line.rstrip().endswith("\\") and i < len(lines):
                line = line.rstrip()[:-1] + " " + lines[i].strip()
                i += 1
            if not line.strip():
                continue
            follow = lines[i] if i < len(lines) else ""
            expect = 1 if "exit code 1" in follow else 0
            out.append((no, line.strip(), expect))
    return out


ALL = [(p.relative_to(ROOT).as_posix(), no, cmd, rc) for p in DOCS for no, cmd, rc in _commands(p)]


def _argv(cmd: str) -> list[str]:
    return shlex.split(cmd, comments=True)


def _needs(argv) -> str | None:
    """The extra a thrusttrack command needs, or None."""
    s = " ".join(argv)
    if "--plant basilisk" in s:
        return "basilisk"
    if "--plant rotorpy" in s or "crazyflie-rotors" in argv:   # the built-in is RotorPy's vehicle
        return "rotorpy"
    if "--scheduler" in s or argv[:1] == ["dask"]:
        return "dask"
    return None


_MODULE = {"basilisk": "Basilisk", "rotorpy": "rotorpy", "dask": "distributed"}


def _small(argv: list[str]) -> list[str]:
    """A thrusttrack command with a small horizon and few cases; placeholders made local."""
    args = list(argv[1:])
    sub = args[0] if args else ""
    if sub == "sweep":
        opts = dict(zip(args[2::2], args[3::2])) if len(args) > 2 else {}
        n = int(opts.get("--n", 1000))
        replay = opts.get("--replay")
        small_n = str(int(replay) + 1 if replay is not None else min(n, 16))
        out = []
        it = iter(range(len(args)))
        for k in it:
            a = args[k]
            if a == "--n":
                out += ["--n", small_n]
                next(it)
            elif a == "--chunk":
                out += ["--chunk", str(min(int(args[k + 1]), 8))]
                next(it)
            elif a == "--scheduler" and "HOST" in args[k + 1]:
                out += ["--scheduler", "local:1"]
                next(it)
            elif a == "--out" and args[k + 1].startswith("/"):
                out += ["--out", os.path.basename(args[k + 1])]
                next(it)
            else:
                out.append(a)
        if "--chunk" not in out and replay is None:
            out += ["--chunk", "8"]
        args = out
    if sub in ("run", "sweep", "compare"):
        args += ["--set", f"simulation.t_final={T_SHORT}", "--quiet"]
    return args


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One folder for the commands of all documents, run in order (a file made by one command
    is used by the next), with its own compilation cache."""
    d = tmp_path_factory.mktemp("readme")
    env = dict(os.environ, THRUSTTRACK_CACHE_DIR=str(d / ".cache"))
    return d, env, set()


def _pip_shape(parts: list[str]) -> None:
    assert parts[:2] == ["pip", "install"] or parts[0].endswith("/pip") and parts[1] == "install", parts
    for a in parts[2:]:
        m = re.fullmatch(r"\.(?:\[([a-z,]+)\])?", a)
        assert m, f"{a!r}: install the checkout (. or '.[extra]'); the package is not on PyPI yet"
        for extra in (m.group(1) or "").split(","):
            assert not extra or extra in EXTRAS, f"no extra {extra!r} in pyproject.toml ({sorted(EXTRAS)})"


def _run_one(argv, d, env, expect, where):
    head = os.path.basename(argv[0])
    if head == "thrusttrack":
        cmd = [sys.executable, "-m", "thrusttrack", *_small(["thrusttrack", *argv[1:]])]
    elif head in ("python", "python3") and argv[1:2] == ["-m"] and argv[2:3] == ["pytest"]:
        return  # the suite itself: this is it
    elif head in ("python", "python3") and len(argv) > 1 and argv[1].endswith(".py"):
        cmd = [sys.executable, str(ROOT / argv[1]), "--help"]
    elif head == "dask":
        cmd = [sys.executable, "-m", "distributed.cli.dask_" + argv[1], "--help"]
    else:
        pytest.fail(f"{where}: no rule to run {' '.join(argv)!r}")
    redirect = None
    if ">" in cmd:
        k = cmd.index(">")
        redirect, cmd = d / cmd[k + 1], cmd[:k]
    p = subprocess.run(cmd, cwd=d, env=env, capture_output=True, text=True, timeout=900)
    assert "Traceback" not in p.stderr, f"{where}: {' '.join(argv)}\n{p.stderr[-2000:]}"
    assert p.returncode == expect, f"{where}: {' '.join(argv)} exited {p.returncode}\n{p.stderr[-2000:]}"
    if redirect is not None:
        redirect.write_text(p.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("doc, lineno, command, expect", ALL, ids=[f"{a}:{b}" for a, b, _, _ in ALL])
def test_documented_command_runs(work, doc, lineno, command, expect):
    d, env, done = work
    where = f"{doc}:{lineno}"
    for part in command.split("&&"):
        argv = _argv(part)
        if not argv:
            continue
        if argv[:3] in (["python3", "-m", "venv"], ["python", "-m", "venv"]):
            assert len(argv) == 4, f"{where}: python3 -m venv DIR"
            continue
        if "pip" in argv[0] and argv[1:2] == ["install"]:
            _pip_shape(argv)
            continue
        extra = _needs(argv)
        if extra is not None and importlib.util.find_spec(_MODULE[extra]) is None:
            pytest.skip(f"needs the {extra} extra")
        key = tuple(_small(argv)) if argv[0].endswith("thrusttrack") else tuple(argv)
        if key in done:
            continue
        done.add(key)
        _run_one(argv, d, env, expect, where)


def test_every_document_has_its_commands_found():
    """The extraction sees the commands (so the test above cannot pass by finding none)."""
    docs = {doc for doc, *_ in ALL}
    assert {"README.md", "docs/scenarios.md", "docs/reliability.md", "docs/dask.md"} <= docs
    readme = [c for doc, _, c, _ in ALL if doc == "README.md"]
    assert any(c.startswith("thrusttrack run my_vehicle.toml") and "simulation.t_final" in c for c in readme)
    assert _small(["thrusttrack", "sweep", "x", "--n", "10000", "--seed", "1", "--replay", "42"])[:3] == \
        ["sweep", "x", "--n"]


@pytest.mark.slow
def test_readme_library_example_runs(tmp_path):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = [m.group(2) for m in FENCE.finditer(text) if m.group(1) == "python"]
    assert blocks, "the README has a library example"
    code = blocks[0]
    short = re.sub(r"t_final=[0-9.]+", "t_final=0.3", code)
    assert short != code  # the horizon was found and shortened
    env = dict(os.environ, THRUSTTRACK_CACHE_DIR=str(tmp_path / ".cache"))
    p = subprocess.run([sys.executable, "-c", short], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert (tmp_path / "figures" / "histories.png").exists() and (tmp_path / "run.csv").exists()
    # the explicit record rate keeps the CSV small: 100 Hz, not every step
    assert sum(1 for _ in open(tmp_path / "run.csv")) == 1 + 31

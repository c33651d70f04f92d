"""Load a scenario (a built-in name or a TOML file), apply overrides, validate, and
build the objects that :func:`thrusttrack.simulate` takes.

Parsing and validation need no JAX; building the objects (:mod:`.build`) does, and is
imported only then (``load(..., build=False)`` validates without building).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.resources
import os
import tomllib

from ..errors import ParameterError
from .schema import ScenarioError, bare_message, validate, variant_of
from .setup import Setup
from .tomlio import apply_overrides, dumps, parse_override

__all__ = ["Scenario", "Setup", "load", "loads", "builtin_names", "builtin_text"]

BUILTINS = ("quadrotor", "nanosat", "nanosat-bounded", "nanosat-guaranteed", "quadrotor-hover", "quadrotor-guaranteed",
            "crazyflie", "crazyflie-rotors", "quadrotor-erg")


def builtin_names() -> tuple[str, ...]:
    """The names of the scenarios shipped with thrusttrack."""
    return BUILTINS


def builtin_text(name: str) -> str:
    """The TOML text of a built-in scenario (with its comments)."""
    if name not in BUILTINS:
        raise ScenarioError("", f"unknown built-in scenario; the built-ins are {', '.join(BUILTINS)}", name,
                            source="scenario")
    return importlib.resources.files(__package__).joinpath(f"{name}.toml").read_text(encoding="utf-8")


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    name : the scenario's name (the built-in name, or the file's stem)
    source : where it came from, as shown in messages (``quadrotor.toml (built-in)`` or the path)
    config : the resolved scenario, every default filled in (a nested dict)
    overrides : the ``--set`` texts that were applied, in order
    """

    name: str
    source: str
    config: dict
    overrides: tuple = ()
    setup: Setup | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def description(self) -> str:
        return self.config.get("description", "")

    def to_toml(self) -> str:
        """The resolved scenario as TOML (reads back to the same scenario)."""
        head = f"thrusttrack scenario '{self.name}', resolved from {self.source}"
        if self.overrides:
            head += "\nwith --set " + " --set ".join(self.overrides)
        head += "\nevery default is filled in; beside each key its unit and allowed range; what each means: docs/scenarios.md"
        return dumps(self.config, header=head)

    def build(self) -> Setup:
        """The controller, plant, initial state and simulate() options (built once: they are immutable)."""
        if self.setup is not None:
            return self.setup
        from .build import build_setup

        try:
            setup = build_setup(self.config)
        except ScenarioError as err:
            raise err.with_source(self.blame(err.field, err.related)) from None
        object.__setattr__(self, "setup", setup)
        return setup

    def simulate(self, progress=None, backend=None):
        """Run the scenario; returns a :class:`thrusttrack.SimResult`. ``backend``: a
        :class:`thrusttrack.Backend` for :func:`thrusttrack.simulate` (None: its default)."""
        from ..simulate import simulate

        setup = self.build()
        extra = {} if backend is None else {"backend": backend}
        try:
            if setup.rotors is not None:
                return _simulate_rotors(setup, progress, backend)
            return simulate(setup.controller, setup.state0, plant=setup.plant, progress=progress, **setup.sim, **extra)
        except ScenarioError:
            raise
        except ParameterError as err:
            key = f"simulation.{err.field}" if err.field in ("t_final", "dt", "control_rate", "record_every") else err.field
            raise ScenarioError(key, bare_message(err), err.value, self.blame(key)) from None

    def blame(self, key: str, related=()) -> str:
        """Where an error about ``key`` comes from, as messages name it: the source, and the
        ``--set`` that touched ``key`` (or one of the ``related`` keys that cause the error) if one did."""
        texts = list(self.overrides)
        return _label(self.source, key, texts, [parse_override(o) for o in texts], related)


def _simulate_rotors(setup: Setup, progress, backend):
    """A [plant.rotors] scenario's run: :func:`thrusttrack.rotors.simulate_rotors` of the
    setup's objects (one compiled call: ``progress(fraction)`` is told its end)."""
    from ..rotors.loop import simulate_rotors

    extra = {} if backend is None else {"backend": backend}
    res = simulate_rotors(setup.rotors.control, setup.controller.trajectory, setup.plant, setup.state0,
                          seed=setup.rotors.seed, **setup.sim, **extra)
    if progress is not None:
        progress(1.0)
    return res


def load(name_or_path, overrides=(), *, build: bool = True) -> Scenario:
    """Load a built-in scenario by name (``"quadrotor"``) or a TOML file by path.

    A bare name is a built-in; a name with a path separator or ending in ``.toml``
    is a file. ``overrides`` are ``"key=value"`` texts (as ``--set`` takes them).
    Raises :class:`ScenarioError` (a ``ParameterError``) naming the file and key.
    ``build=False`` validates against the schema only (no objects, no JAX); the
    objects are then built by :meth:`Scenario.build` when needed.
    """
    text = str(name_or_path)
    is_path = os.sep in text or (os.altsep and os.altsep in text) or text.endswith(".toml")
    if not is_path:
        if text not in BUILTINS:
            if os.path.isfile(text + ".toml"):
                hint = f" (did you mean the file {text}.toml here? give its name with .toml)"
            else:
                near = difflib.get_close_matches(text, BUILTINS, n=1, cutoff=0.6)
                hint = f" (did you mean {near[0]}?)" if near else ""
            raise ScenarioError("", f"unknown scenario{hint}; the built-ins are {', '.join(BUILTINS)}, "
                                    "or give the path of a .toml file", text, source="scenario")
        return loads(builtin_text(text), name=text, source=f"{text}.toml (built-in)", overrides=overrides, build=build)
    try:
        with open(text, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ScenarioError("", f"cannot read the scenario file ({exc.strerror})", source=text) from None
    try:
        body = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("", "is not UTF-8 text (a TOML file must be UTF-8)", source=text) from None
    stem = os.path.splitext(os.path.basename(text))[0]
    return loads(body, name=stem, source=text, overrides=overrides, build=build)


def loads(text: str, *, name: str = "scenario", source: str = "<string>", overrides=(), build: bool = True) -> Scenario:
    """Parse, override and validate scenario TOML ``text`` (and build its objects, unless ``build=False``)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"is not valid TOML: {exc}", source=source) from None
    parsed = [parse_override(o) for o in overrides]
    try:
        raw = apply_overrides(raw, parsed)
    except ScenarioError as err:
        raise err.with_source(source + f" ({err.source})") from None
    try:
        config = validate(raw)
        setup = None
        if build:  # every object constructs: fail here, not mid-run
            from .build import build_setup

            setup = build_setup(config)
    except ScenarioError as err:
        raise err.with_source(_label(source, err.field, overrides, parsed, err.related)) from None
    return Scenario(name=name, source=source, config=config, overrides=tuple(overrides), setup=setup)


def _label(source: str, key: str, texts, parsed, related=()) -> str:
    """The file, and the --set that touched ``key`` if one did: the key itself, a table
    above or below it, or the key that selects its table's variant (``--set
    reference.shape=circle`` leaves the file's other ``reference`` keys stray); else the
    --set of one of the ``related`` keys, whose values cause the error (``--set
    forces.quadratic_drag=0`` for the wind that needs the drag)."""
    pairs = list(zip(reversed(list(texts)), reversed(parsed)))
    for name in (key, *related):
        for text, (k, _) in pairs:
            if name == k or name.startswith(k + ".") or k.startswith(name + "."):
                return f"{source} (--set {text})"
    table = key.rsplit(".", 1)[0] if "." in key else ""
    selector = variant_of(table) if table else None
    for text, (k, _) in pairs:
        if selector is not None and k == selector:
            return f"{source} (--set {text})"
    return source

"""Run setup: the stage registry, a trial's run inputs, the run configuration, the demo.

`marionette run`/`status` (`pipeline.cli`) and every `marionette batch` worker
(`pipeline.batch`) set a run up the same way, through this module; neither imports the other
for it.

The stage registry is a module, by default `pipeline.stages`, imported only when a command
needs it. It provides `STAGES` (StageDef sequence in dependency order) and may provide
`load_trial(path, *, units, up)` (default `mocap.io.trial.read_trial`),
`load_marker_set(name_or_path)` (default `mocap.load_marker_set`),
`character_input(name_or_path) -> RunInput` (needed when a stage reads "character"),
`DEFAULT_CHARACTER` (used when no character is given), `load_skeleton(path)` (default: an
`actor_skeleton.json` read by `mocap.io.artifact`), `OPTIONAL_INPUTS` (stage name -> the run
inputs it reads only when a run is given them: "skeleton" for `--skeleton`, "static" for
`--static`; they join its `depends_on`, and so its key, only then, so a run without them keeps
its keys) and `CALIBRATE_STAGES` (the stage list of `marionette calibrate`, which reads the run
inputs "trials", "marker_set" and optionally "static"; see `calibrate_inputs`).

The demo (`marionette run --demo`) runs the CMU sample that a source checkout carries in
`examples/data/`. The sample is not installed with the package (it is 1.8 MB of data the
pipeline does not need); outside a source checkout `demo()` says so and names what to give
instead.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import Any

from mocap.errors import FileFormatError, MarkerSetError, PipelineError, format_choices
from mocap.markers import builtin_marker_set_names, load_marker_set
from pipeline.config import load_config
from pipeline.engine import RunInput, StageDef

__all__ = [
    "DEFAULT_MARKER_SET",
    "REGISTRY",
    "Demo",
    "calibrate_inputs",
    "calibrate_stages",
    "config_stages",
    "demo",
    "demo_markers",
    "load_registry",
    "load_run_config",
    "load_skeleton_file",
    "registry_name",
    "registry_stages",
    "run_inputs",
]

REGISTRY = "pipeline.stages"
DEFAULT_MARKER_SET = "cmu"

# The demo's sample, where a source checkout has it (relative to the checkout's root).
SOURCE_ROOT = Path(__file__).resolve().parents[1]
DEMO_MARKERS_REL = Path("examples") / "data" / "cmu" / "01_01.c3d"
DEMO_MARKER_SET = "cmu"
DEMO_CHARACTER = "toon"
DEMO_OUT = Path("runs") / "demo"


# --- the registry ---------------------------------------------------------------------------

def load_registry(name: str = REGISTRY) -> ModuleType:
    """The stage registry module (`pipeline.stages`, or another module with the same hooks).

    Raises:
        PipelineError: the module does not exist.
    """
    try:
        registry = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        if name == REGISTRY:
            raise PipelineError("this installation has no stage registry (pipeline/stages.py); "
                                "only `inspect` and `clean` work without it") from None
        raise PipelineError(f"stage registry {name!r}: no such module") from None
    return registry


def registry_stages(registry: ModuleType, inputs: Sequence[RunInput] | None = None
                    ) -> tuple[StageDef, ...]:
    """The registry's stage list (`STAGES`), in dependency order; with the run's `inputs`,
    each stage also reads the optional inputs (`OPTIONAL_INPUTS`) the run was given."""
    stages = tuple(registry.STAGES)
    return stages if inputs is None else _with_optional(stages, inputs, registry)


def calibrate_stages(registry: ModuleType, inputs: Sequence[RunInput] | None = None
                     ) -> tuple[StageDef, ...]:
    """The registry's `marionette calibrate` stage list (`CALIBRATE_STAGES`), with the
    optional inputs the run was given (as `registry_stages`).

    Raises:
        PipelineError: the registry has no calibrate stages.
    """
    stages = getattr(registry, "CALIBRATE_STAGES", None)
    if not stages:
        raise PipelineError(f"stage registry {getattr(registry, '__name__', registry)!r} has "
                            "no CALIBRATE_STAGES: it cannot calibrate a subject")
    stages = tuple(stages)
    return stages if inputs is None else _with_optional(stages, inputs, registry)


# The command-line option of each optional run input (for messages).
_OPTION = {"skeleton": "--skeleton", "static": "--static"}


def _with_optional(stages: tuple[StageDef, ...], inputs: Sequence[RunInput],
                   registry: ModuleType) -> tuple[StageDef, ...]:
    optional = getattr(registry, "OPTIONAL_INPUTS", {})
    given = {i.name for i in inputs}
    out = []
    for stage in stages:
        extra = tuple(n for n in optional.get(stage.name, ())
                      if n in given and n not in stage.depends_on)
        out.append(dataclasses.replace(stage, depends_on=stage.depends_on + extra)
                   if extra else stage)
    read = {n for s in out for n in s.depends_on}
    unread = sorted(n for n in given & set(_OPTION) if n not in read)
    if unread:
        raise PipelineError(
            f"{', '.join(_OPTION[n] for n in unread)}: no stage of this run reads it "
            f"(stages: {', '.join(s.name for s in out)})")
    return tuple(out)


def registry_name(registry: Any) -> str:
    """The name workers import a registry module by (`pipeline.stages`, or the module a test
    put in its place).

    Raises:
        PipelineError: the module has no name it can be imported by.
    """
    name = getattr(registry, "__name__", None)
    if not isinstance(name, str) or name == "__main__":
        raise PipelineError(f"stage registry {registry!r} has no importable module name; "
                            "workers import it by name")
    try:
        importlib.import_module(name)
    except ImportError:
        raise PipelineError(f"stage registry {name!r} cannot be imported by name; workers "
                            "import it by name") from None
    return name


# --- run inputs and config ------------------------------------------------------------------

def _default_load_trial(path: Path, *, units: str | None, up: str | None) -> Any:
    from mocap.io.trial import read_trial

    return read_trial(path, units=units, up=up)


def _builtin_marker_set_file(name: str) -> Path:
    return Path(str(resources.files("mocap") / "data" / f"{name}.markers.toml"))


def load_skeleton_file(path: str | Path) -> Any:
    """An actor skeleton from an `actor_skeleton.json` (as a run or `calibrate` writes it).

    Raises:
        FileFormatError: not a readable skeleton description.
    """
    from mocap.io.artifact import load_json, skeleton_from_dict

    path = Path(path)
    try:
        doc = load_json(path)
    except ValueError as exc:
        raise FileFormatError(f"--skeleton {path}: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"--skeleton {path}: not a skeleton description (an "
                              "actor_skeleton.json)")
    return skeleton_from_dict(doc, str(path))


def _marker_set_input(marker_set: str | None, registry: ModuleType) -> RunInput:
    spec = marker_set or DEFAULT_MARKER_SET
    load_set = functools.partial(getattr(registry, "load_marker_set", load_marker_set), spec)
    if spec in builtin_marker_set_names():
        return RunInput("marker_set", load_set, (_builtin_marker_set_file(spec),),
                        {"builtin": spec})
    if Path(spec).is_file():
        return RunInput("marker_set", load_set, (Path(spec),), {})
    raise MarkerSetError(
        f"--marker-set {spec!r}: not a built-in marker set ("
        f"{format_choices(builtin_marker_set_names())}) and no such file")


def _static_input(static: str | Path, units: str | None, up: str | None,
                  registry: ModuleType) -> RunInput:
    static = Path(static)
    if not static.is_file():
        raise FileFormatError(f"--static {static}: no such file")
    load_trial = getattr(registry, "load_trial", _default_load_trial)
    return RunInput("static", functools.partial(load_trial, static, units=units, up=up),
                    (static,), {"units": units, "up": up})


def run_inputs(markers: str | Path, *, marker_set: str | None, character: str | None,
               units: str | None, up: str | None, registry: ModuleType,
               skeleton: str | Path | None = None, static: str | Path | None = None
               ) -> list[RunInput]:
    """The run inputs of one trial: "trial", "marker_set", (when needed) "character", and
    "skeleton" / "static" when given.

    Nothing is loaded here; the engine calls each input's `load` only when a stage that reads
    it must run. `marionette run` and every `marionette batch` worker build them this way.

    Args:
        markers: the marker file.
        marker_set: a built-in marker set name or a marker-set TOML (None: the default).
        character: a character name or file (None: the registry's DEFAULT_CHARACTER, if any).
        units, up: how to read the marker file (None: from the file / detected).
        registry: the stage registry module (its load_trial, load_marker_set,
            character_input and load_skeleton hooks are used when it has them).
        skeleton: an actor skeleton file (`--skeleton`: the estimate fits none, pass one on
            it); its content enters the estimate's key.
        static: a static trial (`--static`); its content enters the estimate's key.

    Raises:
        FileFormatError: the marker, skeleton or static file does not exist.
        MarkerSetError: the marker set is neither built in nor a file.
        PipelineError: a character was asked for and the registry cannot load characters.
    """
    markers = Path(markers)
    if not markers.is_file():
        raise FileFormatError(f"--markers {markers}: no such file")
    load_trial = getattr(registry, "load_trial", _default_load_trial)
    inputs = [RunInput("trial", functools.partial(load_trial, markers, units=units, up=up),
                       (markers,), {"units": units, "up": up})]

    inputs.append(_marker_set_input(marker_set, registry))
    if skeleton is not None:
        skeleton = Path(skeleton)
        if not skeleton.is_file():
            raise FileFormatError(f"--skeleton {skeleton}: no such file")
        load = getattr(registry, "load_skeleton", load_skeleton_file)
        inputs.append(RunInput("skeleton", functools.partial(load, skeleton), (skeleton,), {}))
    if static is not None:
        inputs.append(_static_input(static, units, up, registry))

    character = character or getattr(registry, "DEFAULT_CHARACTER", None)
    if character:
        make = getattr(registry, "character_input", None)
        if make is None:
            raise PipelineError(f"--character {character!r}: this stage registry cannot load "
                                "characters (pipeline.stages has no character_input)")
        inputs.append(make(str(character)))
        robot = getattr(registry, "robot_input", None)  # a robot's own MJCF, for simulate
        extra = robot(str(character)) if robot is not None else None
        if extra is not None:
            inputs.append(extra)
    return inputs


def calibrate_inputs(markers: Sequence[str | Path], *, marker_set: str | None,
                     units: str | None, up: str | None, registry: ModuleType,
                     static: str | Path | None = None) -> list[RunInput]:
    """The run inputs of `marionette calibrate`: "trials" (every marker file, each once, in
    the order of their absolute paths, so the same set of files has the same key however it
    was listed), "marker_set" and "static" when given.

    Raises:
        FileFormatError: a marker or static file does not exist.
        PipelineError: no marker file.
        MarkerSetError: the marker set is neither built in nor a file.
    """
    if not markers:
        raise PipelineError("calibrate needs at least one marker file (--markers)")
    paths = []
    for m in markers:
        path = Path(m)
        if not path.is_file():
            raise FileFormatError(f"--markers {path}: no such file")
        paths.append(path.absolute())
    paths = sorted(set(paths), key=str)
    load_trial = getattr(registry, "load_trial", _default_load_trial)
    inputs = [RunInput("trials", functools.partial(_load_trials, load_trial, tuple(paths),
                                                   units, up),
                       tuple(paths), {"units": units, "up": up}),
              _marker_set_input(marker_set, registry)]
    if static is not None:
        inputs.append(_static_input(static, units, up, registry))
    return inputs


def _load_trials(load_trial: Any, paths: tuple[Path, ...], units: str | None, up: str | None
                 ) -> tuple[Any, ...]:
    return tuple(load_trial(p, units=units, up=up) for p in paths)


def load_run_config(source: str | Path | Any, overrides: Sequence[str],
                    stages: Sequence[StageDef],
                    defaults: Mapping[str, Mapping[str, Any]] | None = None) -> Any:
    """The run configuration (section -> config instance) for these stages: `--config`
    (a TOML path, a parsed mapping, or None) with the `--set` overrides on top, and
    `defaults` (section -> {key: value}) where neither sets a key."""
    sections = {s.config_section: s.config_type for s in stages}
    return load_config(source, sections, overrides, defaults)


def config_stages(registry: ModuleType) -> tuple[StageDef, ...]:
    """Every stage whose config section a `--config` file may hold: the run's and those of
    `marionette calibrate` (one file serves both commands)."""
    stages = registry_stages(registry)
    sections = {s.config_section for s in stages}
    extra = tuple(s for s in getattr(registry, "CALIBRATE_STAGES", ())
                  if s.config_section not in sections)
    return stages + extra


# --- the demo -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Demo:
    """What `--demo` runs: the sample trial, its marker set and character, and its OUT."""

    markers: Path
    marker_set: str
    character: str
    out: Path


def demo_markers() -> Path:
    """Where a source checkout holds the demo's sample (it may be absent; see `demo`)."""
    return SOURCE_ROOT / DEMO_MARKERS_REL


def demo() -> Demo:
    """The demo run's settings.

    Raises:
        PipelineError: the sample is not there, as in an installed package (the sample ships
            only with a source checkout).
    """
    markers = demo_markers()
    if not markers.is_file():
        raise PipelineError(
            f"--demo runs the sample {DEMO_MARKERS_REL.as_posix()} of a source checkout, and "
            f"{markers} is missing (an installed package does not carry it); run it in a "
            "clone of the repository, or give --markers FILE --out DIR")
    return Demo(markers, DEMO_MARKER_SET, DEMO_CHARACTER, DEMO_OUT)

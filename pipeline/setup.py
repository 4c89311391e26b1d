"""Run setup: the stage registry, a trial's run inputs, the run configuration, the demo.

`marionette run`/`status` (`pipeline.cli`) and every `marionette batch` worker
(`pipeline.batch`) set a run up the same way, through this module; neither imports the other
for it.

The stage registry is a module, by default `pipeline.stages`, imported only when a command
needs it. It provides `STAGES` (StageDef sequence in dependency order) and may provide
`load_trial(path, *, units, up)` (default `mocap.io.trial.read_trial`),
`load_marker_set(name_or_path)` (default `mocap.load_marker_set`),
`character_input(name_or_path) -> RunInput` (needed when a stage reads "character") and
`DEFAULT_CHARACTER` (used when no character is given).

The demo (`marionette run --demo`) runs the CMU sample that a source checkout carries in
`examples/data/`. The sample is not installed with the package (it is 1.8 MB of data the
pipeline does not need); outside a source checkout `demo()` says so and names what to give
instead.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Sequence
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
    "demo",
    "demo_markers",
    "load_registry",
    "load_run_config",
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


def registry_stages(registry: ModuleType) -> tuple[StageDef, ...]:
    """The registry's stage list (`STAGES`), in dependency order."""
    return tuple(registry.STAGES)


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


def run_inputs(markers: str | Path, *, marker_set: str | None, character: str | None,
               units: str | None, up: str | None, registry: ModuleType) -> list[RunInput]:
    """The run inputs of one trial: "trial", "marker_set" and (when needed) "character".

    Nothing is loaded here; the engine calls each input's `load` only when a stage that reads
    it must run. `marionette run` and every `marionette batch` worker build them this way.

    Args:
        markers: the marker file.
        marker_set: a built-in marker set name or a marker-set TOML (None: the default).
        character: a character name or file (None: the registry's DEFAULT_CHARACTER, if any).
        units, up: how to read the marker file (None: from the file / detected).
        registry: the stage registry module (its load_trial, load_marker_set and
            character_input hooks are used when it has them).

    Raises:
        FileFormatError: the marker file does not exist.
        MarkerSetError: the marker set is neither built in nor a file.
        PipelineError: a character was asked for and the registry cannot load characters.
    """
    markers = Path(markers)
    if not markers.is_file():
        raise FileFormatError(f"--markers {markers}: no such file")
    load_trial = getattr(registry, "load_trial", _default_load_trial)
    inputs = [RunInput("trial", functools.partial(load_trial, markers, units=units, up=up),
                       (markers,), {"units": units, "up": up})]

    spec = marker_set or DEFAULT_MARKER_SET
    load_set = functools.partial(getattr(registry, "load_marker_set", load_marker_set), spec)
    if spec in builtin_marker_set_names():
        inputs.append(RunInput("marker_set", load_set, (_builtin_marker_set_file(spec),),
                               {"builtin": spec}))
    elif Path(spec).is_file():
        inputs.append(RunInput("marker_set", load_set, (Path(spec),), {}))
    else:
        raise MarkerSetError(
            f"--marker-set {spec!r}: not a built-in marker set ("
            f"{format_choices(builtin_marker_set_names())}) and no such file")

    character = character or getattr(registry, "DEFAULT_CHARACTER", None)
    if character:
        make = getattr(registry, "character_input", None)
        if make is None:
            raise PipelineError(f"--character {character!r}: this stage registry cannot load "
                                "characters (pipeline.stages has no character_input)")
        inputs.append(make(str(character)))
    return inputs


def load_run_config(source: str | Path | Any, overrides: Sequence[str],
                    stages: Sequence[StageDef]) -> Any:
    """The run configuration (section -> config instance) for these stages: `--config`
    (a TOML path, a parsed mapping, or None) with the `--set` overrides on top."""
    sections = {s.config_section: s.config_type for s in stages}
    return load_config(source, sections, overrides)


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

"""The registry of the real stages: estimate -> retarget -> simulate, with their exports.

Run setup (`pipeline.setup`, for the CLI and `marionette batch`) imports this module lazily and
reads `STAGES` (in dependency order), `character_input`, `DEFAULT_CHARACTER`,
`OPTIONAL_INPUTS` (estimate reads "skeleton" with `--skeleton`, "static" with `--static`) and
`CALIBRATE_STAGES` (`marionette calibrate`: calibrate -> export_calibration, which writes
`actor_skeleton.json`).

Importing it is light: the stage packages give their version, config type and headline
without their code, and each StageDef's `run`, `build_inputs`, `output_type` and
`debug_images` import the stage's code (scipy, casadi, mujoco, cv2) on first use, so
`marionette status`, `show` and a fully cached `run` import none of it.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Mapping
from typing import Any

import estimate
import retarget
import simulate
from mocap import human_template
from mocap.io import character
from pipeline import export
from pipeline.engine import RunInput, StageDef

__all__ = ["CALIBRATE_STAGES", "DEFAULT_CHARACTER", "OPTIONAL_INPUTS", "STAGES",
           "character_input", "load_character", "robot_input"]

DEFAULT_CHARACTER = "actor"


def _later(module: str, name: str) -> Callable[..., Any]:
    """`module.name`, a function, imported on its first call."""
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"{module}.{name}, imported on its first call."
    return call


class _LaterType:
    """An output class, `module.name`, imported when a cached output is first read."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    def resolve(self) -> type[Any]:
        cls: type[Any] = getattr(importlib.import_module(self.module), self.name)
        return cls

    def from_artifact(self, arrays: Mapping[str, Any], doc: Any) -> Any:
        return self.resolve().from_artifact(arrays, doc)

    def __repr__(self) -> str:
        return f"<{self.module}.{self.name}, imported on first use>"


def _estimate_inputs(deps: Mapping[str, Any]) -> estimate.EstimateInputs:
    return estimate.EstimateInputs(trial=deps["trial"], marker_set=deps["marker_set"],
                                   template=human_template(), skeleton=deps.get("skeleton"),
                                   static=deps.get("static"))


def _calibrate_inputs(deps: Mapping[str, Any]) -> estimate.CalibrateInputs:
    return estimate.CalibrateInputs(trials=deps["trials"], marker_set=deps["marker_set"],
                                    template=human_template(), static=deps.get("static"))


def _retarget_inputs(deps: Mapping[str, Any]) -> retarget.RetargetInputs:
    est = deps["estimate"]
    return retarget.RetargetInputs(actor=est.skeleton, actor_motion=est.motion,
                                   actor_landmarks_m=est.landmarks_m, trial=deps["trial"],
                                   character=deps["character"])


def _simulate_inputs(deps: Mapping[str, Any]) -> simulate.SimulateInputs:
    rt = deps["retarget"]
    weights = {m.name: m.weight for m in deps["marker_set"].markers
               if m.name in rt.character.landmark_names}
    return simulate.SimulateInputs(character=rt.character, targets=rt.targets,
                                   marker_weights=weights, planted=rt.planted,
                                   floor_height_m=rt.floor_height_m, robot=deps.get("robot"))


def _pass_through(deps: Mapping[str, Any]) -> Mapping[str, Any]:
    return deps


STAGES: tuple[StageDef, ...] = (
    StageDef(
        name="estimate", version=estimate.STAGE_VERSION, config_section="estimate",
        config_type=estimate.EstimateConfig, depends_on=("trial", "marker_set"),
        build_inputs=_estimate_inputs, run=_later("estimate", "run"),
        output_type=_LaterType("estimate", "EstimateOutput"),
        debug_images=_later("pipeline.debug_images", "estimate_images"),
        headline=estimate.headline,
    ),
    StageDef(
        name="export_actor", version=export.EXPORT_ACTOR_VERSION, config_section="export_actor",
        config_type=export.ActorExportConfig, depends_on=("estimate",),
        build_inputs=_pass_through, run=export.run_export_actor, writes_files=True,
    ),
    StageDef(
        name="retarget", version=retarget.STAGE_VERSION, config_section="retarget",
        config_type=retarget.RetargetConfig, depends_on=("estimate", "trial", "character"),
        build_inputs=_retarget_inputs, run=_later("retarget", "run"),
        output_type=_LaterType("retarget", "RetargetOutput"),
        debug_images=_later("pipeline.debug_images", "retarget_images"),
        headline=retarget.headline,
    ),
    StageDef(
        name="simulate", version=simulate.STAGE_VERSION, config_section="simulate",
        config_type=simulate.SimulateConfig, depends_on=("retarget", "marker_set"),
        build_inputs=_simulate_inputs, run=_later("simulate", "run"),
        output_type=_LaterType("simulate", "SimulateOutput"),
        debug_images=_later("pipeline.debug_images", "simulate_images"),
        headline=simulate.headline,
    ),
    StageDef(
        name="export", version=export.EXPORT_VERSION, config_section="export",
        config_type=export.ExportConfig, depends_on=("retarget", "simulate"),
        build_inputs=_pass_through, run=export.run_export, writes_files=True,
    ),
)


# Run inputs a stage reads only when the run is given them (`pipeline.setup`).
# "robot": a character from the user's own MJCF (`robot_input`), simulated on that model.
OPTIONAL_INPUTS: Mapping[str, tuple[str, ...]] = {"estimate": ("skeleton", "static"),
                                                  "calibrate": ("static",),
                                                  "simulate": ("robot",)}

# `marionette calibrate`: one skeleton over a subject's trials, and its file. The calibrate
# stage reads the estimate's settings ([estimate]) and changes with the estimate's version.
CALIBRATE_STAGES: tuple[StageDef, ...] = (
    StageDef(
        name="calibrate", version=estimate.STAGE_VERSION, config_section="estimate",
        config_type=estimate.EstimateConfig, depends_on=("trials", "marker_set"),
        build_inputs=_calibrate_inputs, run=_later("estimate", "calibrate"),
        output_type=_LaterType("estimate", "CalibrateOutput"),
        headline=_later("estimate", "calibrate_headline"),
    ),
    StageDef(
        name="export_calibration", version=export.EXPORT_CALIBRATION_VERSION,
        config_section="export_calibration", config_type=export.CalibrationExportConfig,
        depends_on=("calibrate",), build_inputs=_pass_through,
        run=export.run_export_calibration, writes_files=True,
    ),
)


def load_character(name_or_path: str) -> Any:
    """A character spec or skeleton: a built-in name, a TOML spec, an MJCF or a BVH file."""
    return character.load_character(name_or_path)


def character_input(name_or_path: str) -> RunInput:
    """The run input "character": its file enters the cache keys (built-ins too)."""
    source = character.locate_character(name_or_path)
    params: dict[str, Any] = {"builtin": source.builtin} if source.builtin else {}
    return RunInput("character", functools.partial(load_character, name_or_path), source.files,
                    params)


def _load_robot(path: str) -> Any:
    from mocap.io.robot_mjcf import load_robot  # mujoco: only for a robot

    return load_robot(path)


def robot_input(name_or_path: str) -> RunInput | None:
    """The run input "robot" for a character from the user's own MJCF (`.xml`/`.mjcf`): the
    simulate stage runs on that model. None for the other characters."""
    source = character.locate_character(name_or_path)
    if source.kind != "mjcf":
        return None
    return RunInput("robot", functools.partial(_load_robot, str(source.path)), source.files, {})

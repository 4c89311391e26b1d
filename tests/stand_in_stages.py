"""Small stand-in stages for testing the pipeline: scale -> offset -> export.

They follow the stage contract (frozen configs, outputs with to_artifact/from_artifact, reports
with to_dict) and do trivial numpy work on a small text file of numbers, so the tests measure
the engine and not the stages. `CALLS` counts how often each stage actually ran in this
process. Two environment variables let subprocess tests catch a stage mid-run:
`STAND_IN_SLEEP="offset:2.0"` makes that stage sleep, and `STAND_IN_STARTED=PATH` makes every
stage append its name to PATH when it starts (before sleeping).

The module is also a stage registry like `pipeline.stages` (STAGES, load_trial), so CLI tests
can put it in `sys.modules["pipeline.stages"]`. The offset stage has a headline.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.errors import PipelineError
from mocap.report import Figure, number
from pipeline.engine import RunInput, StageDef

CALLS: Counter[str] = Counter()


def _started(name: str) -> None:
    CALLS[name] += 1
    marker = os.environ.get("STAND_IN_STARTED")
    if marker:
        with open(marker, "a", encoding="utf-8") as f:
            f.write(name + "\n")
    stage, _, seconds = os.environ.get("STAND_IN_SLEEP", "").partition(":")
    if stage == name:
        time.sleep(float(seconds))


# --- configs ----------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class ScaleConfig:
    factor: float = 2.0
    tags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not np.isfinite(self.factor) or self.factor == 0:
            raise ValueError(f"factor must be finite and non-zero; got {self.factor}")


@dataclass(frozen=True, kw_only=True)
class OffsetConfig:
    offset_m: float = 1.0
    mode: Literal["add", "subtract"] = "add"
    weights: Mapping[str, float] = field(default_factory=dict)
    window: tuple[int, int] = (0, 0)


@dataclass(frozen=True, kw_only=True)
class ExportConfig:
    decimals: int = 6


# --- outputs and reports ----------------------------------------------------------------------

@dataclass(frozen=True)
class Values:
    values: np.ndarray
    label: str

    def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return {"values": np.asarray(self.values)}, {"label": self.label}

    @classmethod
    def from_artifact(cls, arrays: Mapping[str, np.ndarray], doc: Mapping[str, Any]) -> Values:
        return cls(arrays["values"], doc["label"])


@dataclass(frozen=True)
class Report:
    n: int
    mean: float

    def to_dict(self) -> dict[str, Any]:
        return {"n": self.n, "mean": self.mean}


# --- stages -----------------------------------------------------------------------------------

def load_trial(path: str | Path, *, units: str | None = None, up: str | None = None) -> np.ndarray:
    """The stand-in "trial": one number per line; units "mm" divides by 1000."""
    try:
        values = np.loadtxt(path, ndmin=1)
    except (OSError, ValueError) as exc:
        raise PipelineError(f"stand-in trial {path}: {exc}") from None
    return values / 1000.0 if units == "mm" else values


def numbers_input(path: Path, units: str | None = None) -> RunInput:
    return RunInput("trial", lambda: load_trial(path, units=units), (path,),
                    {"units": units, "up": None})


def marker_set_input(name: str = "demo-set") -> RunInput:
    return RunInput("marker_set", lambda: name, (), {"builtin": name})


def character_input(spec: str) -> RunInput:
    """The registry hook the CLI calls for --character (stand-in stages read no character)."""
    return RunInput("character", lambda: spec, (), {"builtin": spec})


def run_scale(values: np.ndarray, config: ScaleConfig) -> tuple[Values, Report]:
    _started("scale")
    out = np.asarray(values, dtype=float) * config.factor
    return Values(out, "scaled"), Report(out.size, float(out.mean()))


def run_offset(inputs: tuple[Values, str], config: OffsetConfig) -> tuple[Values, Report]:
    _started("offset")
    scaled, marker_set = inputs
    sign = 1.0 if config.mode == "add" else -1.0
    out = scaled.values + sign * config.offset_m
    return Values(out, f"offset for {marker_set}"), Report(out.size, float(out.mean()))


def run_export(values: Values, config: ExportConfig, out_dir: Path) -> tuple[None, Report]:
    _started("export")
    np.savetxt(out_dir / "values.csv", values.values, fmt=f"%.{config.decimals}f")
    (out_dir / "sub").mkdir()
    (out_dir / "sub" / "summary.json").write_text(
        json.dumps({"label": values.label, "n": int(values.values.size)}, sort_keys=True))
    return None, Report(values.values.size, float("nan"))


def offset_debug_images(output: Values) -> dict[str, np.ndarray]:
    v = np.asarray(output.values, dtype=float)
    span = float(np.ptp(v)) or 1.0
    row = np.round(255 * (v - v.min()) / span).astype(np.uint8)
    return {"values": np.repeat(row[None, :], 8, axis=0)}


def offset_headline(report: Mapping[str, Any]) -> tuple[Figure, ...]:
    """The offset stage's headline: its mean and count, on one line of the run summary (their
    names are also report keys: the batch summary lists each column once)."""
    return (Figure("mean", "mean / count", number(report, "mean"), "", ".2f"),
            Figure("n", "mean / count", number(report, "n")))


SCALE = StageDef("scale", 1, "scale", ScaleConfig, ("trial",), lambda d: d["trial"], run_scale,
                 Values)
OFFSET = StageDef("offset", 1, "offset", OffsetConfig, ("scale", "marker_set"),
                  lambda d: (d["scale"], d["marker_set"]), run_offset, Values,
                  debug_images=offset_debug_images, headline=offset_headline)
EXPORT = StageDef("export", 1, "export", ExportConfig, ("offset",), lambda d: d["offset"],
                  run_export, None, writes_files=True)
STAGES = (SCALE, OFFSET, EXPORT)

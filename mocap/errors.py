"""The error hierarchy: one base class, one subclass per failure domain.

Messages name the file, marker, segment or setting at fault and list what would be valid.
Solver outcomes that are not caused by bad input are returned in reports, never raised.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "CacheError",
    "ConfigError",
    "EstimateError",
    "FileFormatError",
    "MarionetteError",
    "MarkerSetError",
    "MotionError",
    "PipelineError",
    "RetargetError",
    "SimulateError",
    "SkeletonError",
    "TrialError",
    "format_choices",
]


class MarionetteError(Exception):
    """Base class of every error Marionette raises on purpose."""


class FileFormatError(MarionetteError):
    """A file could not be read or written (names the file and what is wrong)."""


class TrialError(MarionetteError):
    """A marker trial is inconsistent (shapes, names, rate)."""


class MarkerSetError(MarionetteError):
    """A marker set does not fit a trial or a skeleton."""


class SkeletonError(MarionetteError):
    """A skeleton is inconsistent (parents, offsets, joint types, landmarks)."""


class MotionError(MarionetteError):
    """A motion does not fit its skeleton, or is malformed."""


class ConfigError(MarionetteError):
    """A configuration key or value is not valid."""


class EstimateError(MarionetteError):
    """The estimate stage cannot run on this input."""


class RetargetError(MarionetteError):
    """The retarget stage cannot run on this input."""


class SimulateError(MarionetteError):
    """The simulate stage cannot run, or diverged beyond recovery."""


class CacheError(MarionetteError):
    """The content-addressed cache cannot be used."""


class PipelineError(MarionetteError):
    """The pipeline was asked for something it cannot do."""


def format_choices(values: Iterable[object], limit: int = 60) -> str:
    """A short, sorted listing of valid values for an error message."""
    items = sorted(str(v) for v in values)
    if len(items) > limit:
        return ", ".join(items[:limit]) + f", ... ({len(items) - limit} more)"
    return ", ".join(items) if items else "(none)"

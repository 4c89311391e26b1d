"""Headline figures: a stage's few fixed, named numbers (and words) that summarise its report.

Each stage package has `headline(report) -> tuple[Figure, ...]`, which reads that stage's
report as stored (the `to_dict()` form, as JSON gives it back from the cache: non-finite
floats are None) and always returns the same figures in the same order; a figure the report
does not hold has value None. The run summary of `marionette run` prints them and the batch
summary has one column per figure, `<stage>.<name>`.

The helpers `number`, `scaled`, `text` and `table` read a stored report defensively: anything
missing or of the wrong type becomes None (or an empty table), never an exception.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from mocap.errors import MarionetteError

__all__ = ["Figure", "number", "scaled", "table", "text"]


@dataclass(frozen=True)
class Figure:
    """One headline figure of a stage.

    Attributes:
        name: its fixed name within the stage, with its unit (`marker_error_mean_mm`); the
            batch summary's column is `<stage>.<name>`. Letters, digits and `_`.
        label: the words before it in the run summary ("marker error mean / p95").
            Consecutive figures of one stage with the same label share a line there, their
            values joined by " / " and the unit written once.
        value: a finite number, a string, or None where the report does not hold it.
        unit: written after the value(s) in the run summary ("mm", "mm/frame"; "" for none).
        fmt: the format spec of the value in the run summary (".1f", ",.0f"; "" as is).
    """

    name: str
    label: str
    value: float | int | str | None
    unit: str = ""
    fmt: str = ""

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c == "_" for c in self.name):
            raise MarionetteError(f"figure name {self.name!r}: use letters, digits and '_'")
        if isinstance(self.value, float) and not math.isfinite(self.value):
            object.__setattr__(self, "value", None)

    def formatted(self) -> str:
        """The value as the run summary writes it (without the unit); "" when None."""
        if self.value is None:
            return ""
        return format(self.value, self.fmt)


def table(report: Mapping[str, Any] | None, key: str) -> Mapping[str, Any]:
    """The nested table `report[key]`, or an empty one."""
    value = report.get(key) if isinstance(report, Mapping) else None
    return value if isinstance(value, Mapping) else {}


def number(report: Mapping[str, Any] | None, key: str) -> float | int | None:
    """The finite number `report[key]` (bools are not numbers), else None."""
    value = report.get(key) if isinstance(report, Mapping) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return value if math.isfinite(value) else None


def scaled(report: Mapping[str, Any] | None, key: str, factor: float) -> float | None:
    """`number(report, key) * factor` as a float (a unit change, m -> mm), else None."""
    value = number(report, key)
    return None if value is None else float(value) * factor


def text(report: Mapping[str, Any] | None, key: str) -> str | None:
    """The string `report[key]`, else None."""
    value = report.get(key) if isinstance(report, Mapping) else None
    return value if isinstance(value, str) else None

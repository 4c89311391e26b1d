"""The retarget stage's headline figures, read from its stored report (`RetargetReport`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mocap.report import Figure, number, scaled, text

__all__ = ["headline"]

_MM_PER_M = 1e3


def headline(report: Mapping[str, Any]) -> tuple[Figure, ...]:
    """The character, the leg-length ratio [-] and the floor height [mm]; None where the
    report does not hold one.

    Args:
        report: the stage's report as stored (`RetargetReport.to_dict()`).
    """
    return (
        Figure("character", "character", text(report, "character")),
        Figure("leg_ratio", "leg-length ratio", number(report, "leg_ratio"), "", ".2f"),
        Figure("floor_height_mm", "floor height", scaled(report, "floor_height_m", _MM_PER_M),
               "mm", ".1f"),
    )

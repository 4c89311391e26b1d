"""The estimate stage's headline figures, read from its stored report (`EstimateReport`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mocap.report import Figure, number, scaled, table, text

__all__ = ["headline"]

_MM_PER_M = 1e3


def headline(report: Mapping[str, Any]) -> tuple[Figure, ...]:
    """Marker residuals (median and p95 of the per-frame RMS, rejected samples left out) [mm],
    how many samples were rejected, the held-out-marker error
    (median over samples) [mm], the skeleton fit's status and pass one's speed [frames/s];
    None where the report does not hold one.

    Args:
        report: the stage's report as stored (`EstimateReport.to_dict()`).
    """
    residuals = table(report, "residuals")
    return (
        Figure("residual_median_frame_rms_mm", "marker residual, median frame RMS",
               scaled(residuals, "median_frame_rms_m", _MM_PER_M), "mm", ".1f"),
        Figure("residual_p95_frame_rms_mm", "marker residual, p95 frame RMS",
               scaled(residuals, "p95_frame_rms_m", _MM_PER_M), "mm", ".1f"),
        Figure("residual_rejected_samples", "marker samples rejected (mislabels, ghosts)",
               number(table(residuals, "rejected"), "samples"), "", ",.0f"),
        Figure("held_out_median_mm", "held-out marker error, median",
               scaled(table(report, "held_out"), "median_m", _MM_PER_M), "mm", ".1f"),
        Figure("fit_status", "skeleton fit", text(table(report, "fit"), "status")),
        Figure("pass_one_frames_per_s", "pass one frames/s",
               number(table(report, "pass_one"), "frames_per_s"), "", ",.0f"),
    )

"""The table `marionette run` ends with: each stage's headline figures from its report."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["format_run_summary", "headline_metrics"]


def _get(report: Mapping[str, Any], path: str) -> Any:
    node: Any = report
    for part in path.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _mm(scale: float = 1.0) -> Callable[[Any], str]:
    return lambda v: f"{float(v) * scale:.1f} mm"


# (stage, label, dotted path in the report, formatter); a missing value is left out.
_HEADLINES: tuple[tuple[str, str, str, Callable[[Any], str]], ...] = (
    ("estimate", "marker residual, median frame RMS", "residuals.median_frame_rms_m", _mm(1e3)),
    ("estimate", "marker residual, p95 frame RMS", "residuals.p95_frame_rms_m", _mm(1e3)),
    ("estimate", "skeleton fit", "fit.status", str),
    ("estimate", "pass one frames/s", "pass_one.frames_per_s", lambda v: f"{v:,.0f}"),
    ("retarget", "character", "character", str),
    ("retarget", "leg-length ratio", "leg_ratio", lambda v: f"{v:.2f}"),
    ("retarget", "floor height", "floor_height_m", _mm(1e3)),
    ("simulate", "method", "method", str),
    ("simulate", "marker error mean / p95",
     "marker_error_mm", lambda v: f"{v['mean']:.1f} / {v['p95']:.1f} mm"),
    ("simulate", "planted-foot skate mean / p95",
     "skate_mm_per_frame", lambda v: f"{v['mean']:.2f} / {v['p95']:.2f} mm/frame"),
    ("simulate", "floor penetration p95 / max",
     "penetration_mm", lambda v: f"{v['p95']:.1f} / {v['max']:.1f} mm"),
    ("simulate", "jitter (landmark jerk)", "jitter_m_per_s3", lambda v: f"{v:,.0f} m/s^3"),
    ("simulate", "frames/s", "frames_per_s", lambda v: f"{v:,.0f}"),
)


def headline_metrics(reports: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, str, str]]:
    """(stage, label, formatted value) for every headline figure the reports hold."""
    rows = []
    for stage, label, path, fmt in _HEADLINES:
        value = _get(reports.get(stage, {}), path)
        if value is None:
            continue
        try:
            rows.append((stage, label, fmt(value)))
        except (TypeError, KeyError, ValueError):
            continue
    knees = _get(reports.get("simulate", {}), "limb_reach_deg")
    if isinstance(knees, Mapping):
        for limb in ("left_knee", "right_knee"):
            entry = knees.get(limb)
            if isinstance(entry, Mapping) and entry.get("output_markers_deg") is not None:
                rows.append(("simulate", f"{limb.replace('_', ' ')} reach (data)",
                             f"{entry['output_markers_deg']:.1f} deg "
                             f"({entry.get('data_markers_deg', float('nan')):.1f})"))
    return rows


def format_run_summary(stage_rows: Sequence[tuple[str, bool, float]],
                       reports: Mapping[str, Mapping[str, Any]]) -> str:
    """A plain-text table: stages (computed/cached, seconds), then the headline figures."""
    lines = []
    for name, cache_hit, seconds in stage_rows:
        lines.append(f"{name:<14} {'cached' if cache_hit else 'computed':<9} {seconds:8.2f} s")
    total = sum(s for _, _, s in stage_rows)
    lines.append(f"{'total':<14} {'':<9} {total:8.2f} s")
    metrics = headline_metrics(reports)
    if metrics:
        width = max(len(label) for _, label, _ in metrics)
        lines.append("")
        for stage, label, value in metrics:
            lines.append(f"{stage:<9} {label:<{width}}  {value}")
    return "\n".join(lines)

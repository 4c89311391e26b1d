"""Stage headlines: the table `marionette run` ends with, and the batch summary's columns.

Each stage may define `headline(report) -> tuple[Figure, ...]` (`StageDef.headline`, see
`mocap.report`). `headlines` applies it to the reports of a run; `format_run_summary` prints
the figures, and `headline_columns` names them `<stage>.<figure>` for `summary.csv`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mocap.report import Figure
from pipeline.engine import StageDef

__all__ = [
    "Headline",
    "estimate_warnings",
    "format_run_summary",
    "headline_columns",
    "headline_lines",
    "headlines",
    "rejected_warning",
    "undetermined_joints",
    "undetermined_warning",
]

# One stage's headline: (stage name, its figures).
Headline = tuple[str, tuple[Figure, ...]]


def headlines(stages: Sequence[StageDef], reports: Mapping[str, Mapping[str, Any]], *,
              all_stages: bool = False) -> list[Headline]:
    """(stage, figures) for each stage with a headline, in stage order.

    Args:
        stages: the stage definitions.
        reports: stage name -> report as stored.
        all_stages: also the stages without a report (their figures are None), so that every
            row of a batch has the same columns; otherwise only the stages in `reports`.
    """
    out: list[Headline] = []
    for stage in stages:
        if stage.headline is None or (stage.name not in reports and not all_stages):
            continue
        out.append((stage.name, tuple(stage.headline(reports.get(stage.name, {})))))
    return out


def headline_columns(heads: Sequence[Headline]) -> dict[str, Any]:
    """`<stage>.<figure name>` -> value (None where the report does not hold it)."""
    return {f"{stage}.{f.name}": f.value for stage, figures in heads for f in figures}


def headline_lines(heads: Sequence[Headline]) -> list[tuple[str, str, str]]:
    """(stage, label, text) per line of the run summary.

    Consecutive figures of a stage with the same label make one line, their values joined by
    " / " and the unit written once ("2.0 / 4.5 mm"); a line is left out when one of its
    values is missing.
    """
    rows = []
    for stage, figures in heads:
        groups: list[list[Figure]] = []
        for f in figures:
            if groups and groups[-1][0].label == f.label:
                groups[-1].append(f)
            else:
                groups.append([f])
        for group in groups:
            if any(f.value is None for f in group):
                continue
            unit = group[-1].unit
            value = " / ".join(f.formatted() for f in group)
            rows.append((stage, group[0].label, f"{value} {unit}" if unit else value))
    return rows


def format_run_summary(stage_rows: Sequence[tuple[str, bool, float]],
                       heads: Sequence[Headline]) -> str:
    """A plain-text table: stages (computed/cached, seconds), then the headline figures."""
    lines = []
    for name, cache_hit, seconds in stage_rows:
        lines.append(f"{name:<14} {'cached' if cache_hit else 'computed':<9} {seconds:8.2f} s")
    total = sum(s for _, _, s in stage_rows)
    lines.append(f"{'total':<14} {'':<9} {total:8.2f} s")
    metrics = headline_lines(heads)
    if metrics:
        width = max(len(label) for _, label, _ in metrics)
        lines.append("")
        for stage, label, value in metrics:
            lines.append(f"{stage:<9} {label:<{width}}  {value}")
    return "\n".join(lines)


# The joints a user reads angles of: segment whose joint it is -> its name.
_KEY_JOINTS = {f"{side}_{segment}": f"{word} {joint}"
               for side, word in (("l", "left"), ("r", "right"))
               for segment, joint in (("thigh", "hip"), ("shank", "knee"), ("foot", "ankle"),
                                      ("upperarm", "shoulder"), ("forearm", "elbow"),
                                      ("hand", "wrist"))}


def undetermined_joints(estimate_report: Mapping[str, Any]) -> list[str]:
    """The hips, knees, ankles, shoulders, elbows and wrists whose centres the data did not
    place (the template decided at least one direction), among those the trial has markers
    for, e.g. ["left knee", "right knee"]."""
    joints = estimate_report.get("joint_centres", {})
    found = []
    for segment, label in _KEY_JOINTS.items():
        entry = joints.get(segment)
        if not isinstance(entry, Mapping) or not entry.get("fell_back"):
            continue
        if "no seen marker" in str(entry.get("detail", "")):
            continue  # the trial has no markers there at all (a lower-body capture's arms)
        found.append(label)
    return found


def rejected_warning(estimate_report: Mapping[str, Any]) -> str | None:
    """One warning line naming the markers with rejected samples (farther from their landmark
    than soft tissue moves a marker: mislabels, swaps, ghosts), or None."""
    rejected = (estimate_report.get("residuals") or {}).get("rejected") or {}
    per_marker = rejected.get("per_marker") or {}
    if not per_marker:
        return None
    worst = sorted(per_marker.items(), key=lambda kv: -kv[1]["samples"])[:10]
    named = ", ".join(
        f"{name} ({row['samples']} in frames "
        f"{' '.join(f'{a}-{b}' if b > a else str(a) for a, b in row['frames'][:3])}"
        f"{' ...' if len(row['frames']) > 3 else ''})" for name, row in worst)
    more = f" and {len(per_marker) - 10} more markers" if len(per_marker) > 10 else ""
    return (f"{rejected['samples']} marker samples lie more than "
            f"{rejected['beyond_m'] * 1e3:.0f} mm from their landmarks and were left out of the "
            f"residual: {named}{more}; likely mislabelled or swapped there (check with "
            "`marionette markers check`)")


def estimate_warnings(estimate_report: Mapping[str, Any]) -> list[str]:
    """The command line's warnings about an estimate or calibrate report."""
    return [w for w in (undetermined_warning(estimate_report), rejected_warning(estimate_report),
                        implausible_warning(estimate_report)) if w]


def implausible_warning(estimate_report: Mapping[str, Any]) -> str | None:
    """One warning line when the skeleton could be no person's (`plausibility.issues`)."""
    plaus = estimate_report.get("plausibility")
    issues = plaus.get("issues") if isinstance(plaus, Mapping) else None
    if not issues:
        return None
    return (f"the estimated skeleton looks like no person's: {'; '.join(issues)}. Check the "
            "marker set against the trial (`marionette markers check SET TRIAL`: markers on "
            "segments they do not move with), the units (--units) and whether the file holds "
            "more than one subject (draft one with `marionette markers draft --prefix`)")


def undetermined_warning(estimate_report: Mapping[str, Any]) -> str | None:
    """One warning line naming the undetermined key joints and the fixes, or None."""
    joints = undetermined_joints(estimate_report)
    if not joints:
        return None
    return (f"the {', '.join(joints)} centre(s) are not fully determined by the data (the "
            "template's proportions decide a direction): give a standing trial with --static, "
            "fit the subject over more trials with `marionette calibrate`, or add a [joints] "
            "rule for them to the marker set (see the README)")


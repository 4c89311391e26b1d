"""The simulate stage's headline figures, read from its stored report (`SimulateReport`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mocap.report import Figure, number, table, text

__all__ = ["headline"]

# The limbs whose reach the headline shows (keys of the report's `limb_reach_deg`).
_REACH_LIMBS = ("left_knee", "right_knee")


def headline(report: Mapping[str, Any]) -> tuple[Figure, ...]:
    """The method; marker error, planted-foot skate and floor penetration (over frames) of the
    soles and of the rest of the body; the
    landmarks' jitter; the speed; each knee's largest extension on the output and in the
    data; and for a robot of the user's own model its checks (frames past a joint limit or
    above the joint-speed limit, self-penetration, frames within the torque ranges). None
    where the report does not hold one.

    Args:
        report: the stage's report as stored (`SimulateReport.to_dict()`).
    """
    error = table(report, "marker_error_mm")
    skate = table(report, "skate_mm_per_frame")
    depth = table(report, "penetration_mm")
    body = table(report, "body_penetration_mm")
    figures = [
        Figure("method", "method", text(report, "method")),
        Figure("marker_error_mean_mm", "marker error mean / p95", number(error, "mean"), "mm",
               ".1f"),
        Figure("marker_error_p95_mm", "marker error mean / p95", number(error, "p95"), "mm",
               ".1f"),
        Figure("skate_mean_mm_per_frame", "planted-foot skate mean / p95",
               number(skate, "mean"), "mm/frame", ".2f"),
        Figure("skate_p95_mm_per_frame", "planted-foot skate mean / p95",
               number(skate, "p95"), "mm/frame", ".2f"),
        Figure("penetration_p95_mm", "floor penetration p95 / max", number(depth, "p95"), "mm",
               ".1f"),
        Figure("penetration_max_mm", "floor penetration p95 / max", number(depth, "max"), "mm",
               ".1f"),
        Figure("body_penetration_max_mm", "whole-body floor penetration max",
               number(body, "max"), "mm", ".1f"),
        Figure("jitter_m_per_s3", "jitter (landmark jerk)", number(report, "jitter_m_per_s3"),
               "m/s^3", ",.0f"),
        Figure("frames_per_s", "frames/s", number(report, "frames_per_s"), "", ",.0f"),
    ]
    reach = table(report, "limb_reach_deg")
    for limb in _REACH_LIMBS:
        entry = table(reach, limb)
        label = f"{limb.replace('_', ' ')} reach, output / data"
        figures += [
            Figure(f"{limb}_reach_deg", label, number(entry, "output_markers_deg"), "deg", ".1f"),
            Figure(f"{limb}_reach_data_deg", label, number(entry, "data_markers_deg"), "deg",
                   ".1f"),
        ]
    # A robot of the user's own model: its checks (None for the other characters).
    robot = table(report, "robot")
    limits, speed = table(robot, "joint_limits"), table(robot, "joint_speed")
    figures += [
        Figure("robot_limit_violation_frames", "robot: frames past a joint limit",
               number(limits, "violation_frames"), "", ",.0f"),
        Figure("robot_fast_joint_frames", "robot: frames above the joint-speed limit",
               number(speed, "frames_above"), "", ",.0f"),
        Figure("robot_self_penetration_max_mm", "robot: self-penetration max",
               number(table(robot, "self_penetration_mm"), "max"), "mm", ".1f"),
        Figure("robot_torque_within_fraction", "robot: frames within the torque ranges",
               number(table(robot, "torque"), "frames_within_fraction"), "", ".0%"),
    ]
    return tuple(figures)

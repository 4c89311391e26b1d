"""Whether an estimated skeleton could be a person's: standing height and left/right symmetry.

A fit can match every marker closely and still be no one's body: markers drafted onto
segments they do not move with, two subjects' markers in one marker set, a file in other
units than it says. c3d.org's ART-Human_2persons, drafted as one body, fits to a few mm as a
person 3.21 m tall with 1.1 m shanks and runs end to end. The estimate does not refuse such a
skeleton (a user may know better), but it says so in the report and on the command line.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mocap.motion import Motion, forward_kinematics
from mocap.skeleton import Skeleton

__all__ = ["ANKLE_BELOW_FOOT_MAX_M", "LEFT_RIGHT_MAX_FRACTION", "LEVEL_MAX_M",
           "PLAUSIBLE_HEIGHT_M", "plausibility"]

# A person's standing height [m]: a toddler who walks (about 0.8 m) to beyond the tallest
# adults on record (2.72 m is the tallest ever measured; 2.5 m leaves only that).
PLAUSIBLE_HEIGHT_M = (0.8, 2.5)
# The most a left and a right bone of one person differ by, as a fraction of their mean: a
# leg-length difference over 2 cm (about 2.5 % of a leg) is already a clinical finding, and the
# fit's symmetry prior keeps a real body's pairs within a few per cent (CMU 01_01: 0.1 %).
LEFT_RIGHT_MAX_FRACTION = 0.10
# The most a left joint sits above or below its right twin at rest, for twins hung on one
# parent (hips in the pelvis, clavicles on the thorax) [m]: regressions place hip centres at
# one height, and a real body's fit keeps them within a centimetre (CMU 01_01: hips 1.4 mm,
# clavicles 0.2 mm); 30 mm over a 17 cm hip width is a pelvis tilted 10 deg. Heights only: a
# drafted set's pelvis frame may be turned about the vertical (c3d.org Eb015: hips 146 mm
# apart front to back, 17 mm in height), which is no body's asymmetry.
LEVEL_MAX_M = 0.03
# The most an ankle (a foot's joint) may sit below the lowest marker on its foot (and toes),
# in height, over the motion (median over frames) [m]: a foot's markers lie on its sole's rim
# and instep, the heel's 3-5 cm and the toe's 6-8 cm below the ankle when the foot is flat
# (CMU 01_01), and a marker's centre sits its radius (7 mm) off the skin. An ankle below them
# is a joint placed from a marker on the wrong bone: drafted gait sets with the ankle marker
# on the foot put it 17 cm ahead of that marker at the floor (c3d.org gait-raw) or 13 cm below
# it (codamotion 1997), and their simulation then misses the markers by 5 cm. (At rest the
# check would read the rest pose's foot, whose tilt a drafted set's frames do not fix.)
ANKLE_BELOW_FOOT_MAX_M = 0.01


def plausibility(skeleton: Skeleton, motion: Motion | None = None) -> dict[str, Any]:
    """The report's `plausibility`: height [m], per left/right pair (keyed by the side-free
    name, "thigh") the difference of their bone lengths over their mean and, for twins on one
    parent, how far the left joint sits above the right at rest [m], with the motion how far
    each ankle sits above the lowest marker on its foot (median over frames) [m], and one
    sentence per thing no person's body has (`issues`, empty when none)."""
    height = skeleton.height_m()
    lengths = skeleton.bone_lengths_m()
    pairs: dict[str, float] = {}
    issues: list[str] = []
    low, high = PLAUSIBLE_HEIGHT_M
    if not low <= height <= high:
        issues.append(f"the actor stands {height:.2f} m tall (a person: {low:g}-{high:g} m)")
    for name, left in lengths.items():
        if not name.startswith("l_") or f"r_{name[2:]}" not in lengths:
            continue
        right = lengths[f"r_{name[2:]}"]
        mean = 0.5 * (left + right)
        if mean <= 0.0:
            continue
        diff = abs(left - right) / mean
        pairs[name[2:]] = diff
        if diff > LEFT_RIGHT_MAX_FRACTION:
            issues.append(f"its left and right {name[2:]} differ by {100 * diff:.0f} % "
                          f"({1e3 * left:.0f} / {1e3 * right:.0f} mm)")
    level: dict[str, float] = {}
    parents = {s.name: s.parent for s in skeleton.segments}
    offsets = {s.name: s.offset_m for s in skeleton.segments}
    for name in lengths:
        twin = f"r_{name[2:]}"
        if not name.startswith("l_") or twin not in parents or parents[name] != parents[twin]:
            continue
        above = float(offsets[name][2] - offsets[twin][2])
        level[name[2:]] = above
        if abs(above) > LEVEL_MAX_M:
            issues.append(f"its left {name[2:]} joint sits {1e3 * abs(above):.0f} mm "
                          f"{'above' if above > 0 else 'below'} the right one at rest")
    ankles = _ankles_above_feet(skeleton, motion) if motion is not None else {}
    for side, (above, marker) in ankles.items():
        if above < -ANKLE_BELOW_FOOT_MAX_M:
            issues.append(f"its {side} ankle sits {-1e3 * above:.0f} mm below {marker}, the "
                          f"lowest marker on its {side} foot (median over the frames)")
    return {"height_m": height, "height_range_m": list(PLAUSIBLE_HEIGHT_M),
            "ankle_above_foot_markers_m": {k: v[0] for k, v in ankles.items()},
            "ankle_below_foot_max_m": ANKLE_BELOW_FOOT_MAX_M,
            "left_right_difference": pairs,
            "left_right_max_fraction": LEFT_RIGHT_MAX_FRACTION,
            "left_above_right_m": level, "level_max_m": LEVEL_MAX_M, "issues": issues}


def _ankles_above_feet(skeleton: Skeleton, motion: Motion) -> dict[str, tuple[float, str]]:
    """Per side ("left", "right") with markers on its foot or toes: the median over frames of
    how far the ankle (the foot's joint) sits above the lowest of them [m], and the marker
    lowest most often."""
    poses = forward_kinematics(skeleton, motion)
    segment_of = [skeleton.index(lm.segment) for lm in skeleton.landmarks]
    out: dict[str, tuple[float, str]] = {}
    for side, prefix in (("left", "l_"), ("right", "r_")):
        foot = f"{prefix}foot"
        if foot not in skeleton.segment_names:
            continue
        on_foot = [i for i, lm in enumerate(skeleton.landmarks)
                   if lm.segment in (foot, f"{prefix}toes")]
        if not on_foot:
            continue
        seg = np.array([segment_of[i] for i in on_foot])
        offsets = np.stack([skeleton.landmarks[i].offset_m for i in on_foot])
        heights = (poses.positions_m[:, seg, 2]
                   + np.einsum("tmj,mj->tm", poses.rotations[:, seg, 2, :], offsets))
        ankle = poses.positions_m[:, skeleton.index(foot), 2]
        lowest = np.argmin(heights, axis=1)
        marker = skeleton.landmarks[on_foot[int(np.bincount(lowest).argmax())]].marker
        out[side] = (float(np.median(ankle - heights.min(axis=1))), marker)
    return out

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

from mocap.skeleton import Skeleton

__all__ = ["LEFT_RIGHT_MAX_FRACTION", "MIRROR_MAX_M", "PLAUSIBLE_HEIGHT_M", "plausibility"]

# A person's standing height [m]: a toddler who walks (about 0.8 m) to beyond the tallest
# adults on record (2.72 m is the tallest ever measured; 2.5 m leaves only that).
PLAUSIBLE_HEIGHT_M = (0.8, 2.5)
# The most a left and a right bone of one person differ by, as a fraction of their mean: a
# leg-length difference over 2 cm (about 2.5 % of a leg) is already a clinical finding, and the
# fit's symmetry prior keeps a real body's pairs within a few per cent (CMU 01_01: 0.1 %).
LEFT_RIGHT_MAX_FRACTION = 0.10
# The farthest a left joint sits from its right twin mirrored across the body's midplane, for
# twins hung on one parent (hips in the pelvis, clavicles on the thorax) [m]: regressions
# place hip centres as mirror images, and a real body's fit keeps them within a centimetre
# (CMU 01_01: hips 1.4 mm, clavicles 5.7 mm); 30 mm over a 17 cm hip width is a pelvis tilted
# 10 deg further on one side than the other.
MIRROR_MAX_M = 0.03


_MIRROR_Y = np.array([1.0, -1.0, 1.0])


def plausibility(skeleton: Skeleton) -> dict[str, Any]:
    """The report's `plausibility`: height [m], per left/right pair (keyed by the side-free
    name, "thigh") the difference of their bone lengths over their mean and, for twins on one
    parent, the distance between their joints with the right one mirrored (y -> -y) [m], and
    one sentence per thing no person's body has (`issues`, empty when none)."""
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
    mirrored: dict[str, float] = {}
    parents = {s.name: s.parent for s in skeleton.segments}
    offsets = {s.name: s.offset_m for s in skeleton.segments}
    for name in lengths:
        twin = f"r_{name[2:]}"
        if not name.startswith("l_") or twin not in parents or parents[name] != parents[twin]:
            continue
        apart = float(np.linalg.norm(offsets[name] - offsets[twin] * _MIRROR_Y))
        mirrored[name[2:]] = apart
        if apart > MIRROR_MAX_M:
            issues.append(f"its left and right {name[2:]} joints sit {1e3 * apart:.0f} mm from "
                          f"mirror images of each other in the {parents[name]}")
    return {"height_m": height, "height_range_m": list(PLAUSIBLE_HEIGHT_M),
            "left_right_difference": pairs,
            "left_right_max_fraction": LEFT_RIGHT_MAX_FRACTION,
            "left_right_mirror_m": mirrored, "mirror_max_m": MIRROR_MAX_M, "issues": issues}

"""A given actor skeleton (`EstimateInputs.skeleton`): its checks, its model and its report.

`run` with a given skeleton (an `actor_skeleton.json` of a run or of `estimate.calibrate`)
fits nothing: it pre-processes the trial and runs pass one on that skeleton. What this module
decides:

- the skeleton's segments must be the template's tree (same names, same parents), else an
  `EstimateError` naming the segments that differ;
- its landmarks must cover the marker set's markers seen in the trial, each on the segment the
  marker set puts it on, else a `MarkerSetError` naming the markers and the fix;
- the output skeleton is the given one with its landmarks in the marker set's order (the
  column order of every landmark array); a marker never seen in the trial that the skeleton
  has no landmark for gets the template's offset scaled by its bone (and a note);
- the model's hinges are the given skeleton's hinge joints.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from estimate._model import RELAY, TIED, Topology, build_topology
from estimate.config import EstimateConfig
from mocap.errors import EstimateError, MarkerSetError
from mocap.markers import MarkerSet
from mocap.skeleton import JointType, Landmark, Skeleton

__all__ = ["GIVEN", "actor_skeleton", "fit_summary", "joint_report", "topology"]

GIVEN = "given"  # the fit's status and every joint's method when the skeleton is given
_FIX_SEGMENTS = ("give an actor_skeleton.json that `marionette run` or `marionette calibrate` "
                 "wrote with this template")


def _check_tree(given: Skeleton, template: Skeleton) -> None:
    parents = {s.name: s.parent for s in given.segments}
    expected = {s.name: s.parent for s in template.segments}
    if parents == expected:
        return
    missing = [n for n in expected if n not in parents]
    extra = [n for n in parents if n not in expected]
    moved = {n: (parents[n], expected[n]) for n in expected
             if n in parents and parents[n] != expected[n]}
    parts = []
    if missing:
        parts.append(f"lacks segments {missing}")
    if extra:
        parts.append(f"has segments the template lacks {extra}")
    if moved:
        parts.append("has other parents (given, template): "
                     + ", ".join(f"{n}: {a} vs {b}" for n, (a, b) in moved.items()))
    raise EstimateError(f"the given skeleton {given.name!r} is not template "
                        f"{template.name!r}'s tree: it {'; it '.join(parts)}; {_FIX_SEGMENTS}")


def actor_skeleton(given: Skeleton, template: Skeleton, marker_set: MarkerSet,
                   seen: tuple[str, ...], template_landmarks: Mapping[str, np.ndarray],
                   source: str) -> tuple[Skeleton, list[str]]:
    """The actor's skeleton for this trial: the given one, landmarks in the marker set's order.

    Args:
        given: the given skeleton.
        template: the template (its tree is the one the given skeleton must have).
        marker_set: the marker set.
        seen: the marker set's markers seen in the trial.
        template_landmarks: every marker's template offset [m] (fallback for unseen markers).
        source: the trial (for messages).

    Returns:
        (the skeleton, notes on what came from the template).

    Raises:
        EstimateError: the segments are not the template's tree.
        MarkerSetError: a marker seen in the trial has no landmark on its segment.
    """
    _check_tree(given, template)
    have = {lm.marker: lm for lm in given.landmarks}
    missing = [n for n in seen if n not in have]
    elsewhere = {n: (have[n].segment, marker_set[n].segment) for n in seen
                 if n in have and have[n].segment != marker_set[n].segment}
    if missing or elsewhere:
        parts = []
        if missing:
            parts.append(f"has no landmark for markers {missing}")
        if elsewhere:
            parts.append("puts markers on other segments (skeleton, marker set): "
                         + ", ".join(f"{n}: {a} vs {b}" for n, (a, b) in elsewhere.items()))
        raise MarkerSetError(
            f"the given skeleton {given.name!r} does not match marker set "
            f"{marker_set.name!r} as seen in {source or 'the trial'}: it "
            f"{'; it '.join(parts)}; re-run `marionette calibrate` with --marker-set "
            f"{marker_set.name}, or give the skeleton calibrated with this marker set")
    notes: list[str] = []
    bones = given.bone_lengths_m()
    template_bones = template.bone_lengths_m()
    landmarks = []
    for spec in marker_set.markers:
        lm = have.get(spec.name)
        if lm is not None and lm.segment == spec.segment:
            landmarks.append(lm)
            continue
        t_len = template_bones[spec.segment]
        factor = bones[spec.segment] / t_len if t_len > 0 else 1.0
        landmarks.append(Landmark(spec.name, spec.segment,
                                  np.asarray(template_landmarks[spec.name]) * factor))
        notes.append(f"marker {spec.name!r} is never seen and the given skeleton has no "
                     "landmark for it: its offset is the template's, scaled by its bone")
    skeleton = given if tuple(landmarks) == given.landmarks else given.with_landmarks(landmarks)
    return skeleton, notes


def topology(skeleton: Skeleton, marker_set: MarkerSet, seen: tuple[str, ...],
             config: EstimateConfig) -> Topology:
    """The model of the given skeleton for the seen markers; its hinges are the skeleton's.

    Raises:
        EstimateError: `config.hinge_joints` names other hinges than the skeleton has.
    """
    hinges = tuple(s.name for s in skeleton.segments if s.joint is JointType.HINGE)
    if config.hinge_joints and set(config.hinge_joints) != set(hinges):
        raise EstimateError(
            f"hinge_joints = {list(config.hinge_joints)}, but the given skeleton "
            f"{skeleton.name!r} has hinges {list(hinges)}; with a given skeleton its joints "
            "decide: leave hinge_joints empty or give the skeleton calibrated with them")
    return build_topology(skeleton, seen, [marker_set[n].segment for n in seen], hinges,
                          RELAY if config.markerless_joints == "free" else TIED)


def fit_summary(skeleton: Skeleton) -> dict[str, Any]:
    """The report's `fit` section when the skeleton is given (nothing fitted)."""
    return {"status": GIVEN, "skeleton": skeleton.name, "iterations": 0, "n_frames": 0,
            "frames": []}


def joint_report(skeleton: Skeleton) -> dict[str, dict[str, Any]]:
    """The report's `joint_centres` when the skeleton is given: every joint is the skeleton's."""
    return {s.name: {"method": GIVEN, "technique": "none",
                     "detail": f"from the given skeleton {skeleton.name!r}",
                     "fell_back": False, "weak_directions": 0, "weak_axes": [],
                     "samples_used": 0}
            for s in skeleton.segments}

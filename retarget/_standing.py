"""Why an actor whose rest pose does not stand on its feet cannot be retargeted, and what to
change.

Retarget finds the actor's feet from its rest pose (`mocap.contacts.feet`: on each side the
lowest leaf, which must come within 5 % of the height of the sole). An estimate gives a rest
pose that does not stand when markers were fitted onto segments they do not move with: c3d.org
sample_02 drafted with its arm clusters on the thighs (one hip 46 mm above the other, the
thighs 399 / 429 mm), sample_04's sub_labels with its foot and toe markers on the shanks
(shanks 232 / 314 mm), sample_00's test1 with its moving right finger on the right thigh (that
hip 253 mm above the other). The same captures with their markers on the right segments stand
and fit to a few mm (2.4, 3.0 and 0.2 mm median frame RMS), so the refusal names the markers
that miss their landmarks most: the ones to look at in the marker set.
"""

from __future__ import annotations

import numpy as np

from mocap.markers import MarkerTrial
from mocap.skeleton import Skeleton
from mocap.units import MM_PER_M

__all__ = ["MARKER_MISS_M", "not_standing_message"]

# A marker on the segment it moves with misses its fitted landmark by a few mm (the worst
# marker's median: 3.2 mm on sample_02 with a hand-made set, 4.6 on sub_labels and 1.0 on test1
# with plug_in_gait, 4.6 on CMU 01_01 with cmu); one fitted onto a segment it does not move
# with by tens of mm (73 mm: sample_02's RFA3 drafted onto the right thigh).
MARKER_MISS_M = 0.015
# The most markers the refusal names.
_MOST_NAMED = 8


def marker_misses_m(actor: Skeleton, fitted_m: np.ndarray, trial: MarkerTrial
                    ) -> dict[str, float]:
    """{marker: median distance between its fitted landmark and the trial's marker [m]} over
    the frames the trial sees it, for the actor's landmarks the trial has."""
    misses = {}
    for i, lm in enumerate(actor.landmarks):
        if lm.marker not in trial.names:
            continue
        d = np.linalg.norm(fitted_m[:, i] - trial.positions_m[:, trial.names.index(lm.marker)],
                           axis=-1)
        d = d[np.isfinite(d)]
        if d.size:
            misses[lm.marker] = float(np.median(d))
    return misses


def not_standing_message(actor: Skeleton, fitted_m: np.ndarray, trial: MarkerTrial | None,
                         reason: str) -> str:
    """The refusal for an actor whose rest pose does not stand (`reason`: the
    `mocap.contacts.feet` error): the file, the legs' joint heights, and the markers that miss
    their landmarks most with their segments, or what to give when none does."""
    source = (trial.source or "the trial") if trial is not None else "the actor"
    head = (f"{source}: the actor's rest pose does not stand on its feet, so retarget cannot "
            f"find them ({reason})")
    if trial is None:
        return (f"{head}. Retarget was given no trial to tell which markers bend the fit; "
                "check the marker set against the trial with `marionette markers check SET "
                "TRIAL`")
    misses = marker_misses_m(actor, fitted_m, trial)
    segment = {lm.marker: lm.segment for lm in actor.landmarks}
    far = sorted((m for m, d in misses.items() if d > MARKER_MISS_M), key=lambda m: -misses[m])
    if not far:
        return (f"{head}. Every marker is within {MARKER_MISS_M * MM_PER_M:.0f} mm of its "
                "landmark (median over the frames seen), so the marker set's segments look "
                "right: the legs' joint centres are what the motion gave; give a standing "
                "trial with --static or [joints] rules for the hips and knees (see the README)")
    named = ", ".join(f"{m} on {segment[m]!r} {misses[m] * MM_PER_M:.0f} mm"
                      for m in far[:_MOST_NAMED])
    more = f" and {len(far) - _MOST_NAMED} more" if len(far) > _MOST_NAMED else ""
    return (f"{head}. Legs like these come from markers fitted onto segments they do not move "
            "with (a drafted marker set's labels, most often); these miss their landmarks by "
            f"more than {MARKER_MISS_M * MM_PER_M:.0f} mm (median over the frames seen; a "
            f"marker on its own segment misses by a few mm): {named}{more}. Check the marker "
            "set against the trial (`marionette markers check SET TRIAL`) and move each to the "
            "segment it moves with, or leave it out of the set")

"""The estimate stage: the actor's skeleton, joint centres and marker offsets from the marker
cloud, and the actor's motion on it (pass one).

`run(EstimateInputs(trial, marker_set, template), EstimateConfig())` returns an
`EstimateOutput` (skeleton with landmarks, motion for every frame, fitted landmark positions)
and an `EstimateReport`. `EstimateInputs(..., skeleton=S)` runs pass one only, on a given
skeleton. `calibrate(CalibrateInputs(trials, marker_set, template), EstimateConfig())` fits one
skeleton over several trials of one subject (`CalibrateOutput`, `CalibrateReport`).
"""

from typing import TYPE_CHECKING

from estimate._headline import headline
from estimate.config import EstimateConfig
from mocap._lazy import lazy_getattr

if TYPE_CHECKING:
    from estimate.calibration import (
        CalibrateInputs,
        CalibrateOutput,
        CalibrateReport,
        calibrate,
        calibrate_headline,
    )
    from estimate.stage import EstimateInputs, EstimateOutput, EstimateReport, Status, run

# The stage's code (scipy, casadi) loads on the first use of one of these names, so reading
# the config, the version or the headline (`marionette status`, a cached run) imports none of
# it.
_LAZY = {**dict.fromkeys(("CalibrateInputs", "CalibrateOutput", "CalibrateReport",
                          "calibrate", "calibrate_headline"), "estimate.calibration"),
         **dict.fromkeys(("EstimateInputs", "EstimateOutput", "EstimateReport", "Status",
                          "run"), "estimate.stage")}


__getattr__ = lazy_getattr(__name__, _LAZY)


# Bumped by hand whenever the stage's results change.
STAGE_VERSION = 9  # 3: knee frames on the flexion axis (cmu), rest poses straightened; 4: stood;
# 5: pass one by moments (round-off), the report's plausibility; 6: hinge-like knees on the
# leg's mechanical axis; 7: the fit also stops on a rejected step that moves the cost by less
# than its tolerance; 8: the report's ankle check; 9: unknown markers' legs at the actor's length

__all__ = [
    "STAGE_VERSION",
    "CalibrateInputs",
    "CalibrateOutput",
    "CalibrateReport",
    "EstimateConfig",
    "EstimateInputs",
    "EstimateOutput",
    "EstimateReport",
    "Status",
    "calibrate",
    "calibrate_headline",
    "headline",
    "run",
]

"""Pass two: the actor's fitted landmarks become marker targets on another character.

The character may be the actor itself, the actor rescaled (built-in `child`, `giant`, `toon`, or
a TOML spec), a MuJoCo humanoid (MJCF) or any skeleton (e.g. a BVH file's). Every landmark is
carried onto the character's corresponding segment, scaled by that segment's length ratio; the
character turns like the actor; root height and travel scale with the leg-length ratio; the
actor's foot (and resting hand) contacts are held on the character's floor and blended in and
out smoothly. The output carries the contact schedule that simulate uses for planted feet.
"""

from typing import TYPE_CHECKING

from mocap._lazy import lazy_getattr
from mocap.character import (
    SCALE_GROUPS,
    CharacterSpec,
    character_from_skeleton,
    character_from_toml,
)
from retarget._headline import headline
from retarget.config import ContactAnchor, RetargetConfig

if TYPE_CHECKING:
    from retarget.stage import (
        LimbReport,
        RetargetInputs,
        RetargetOutput,
        RetargetReport,
        Status,
        run,
    )

# The stage's code loads on the first use of one of these names, so reading the config, the
# version or the headline (`marionette status`, a cached run) imports none of it.
_LAZY = dict.fromkeys(("LimbReport", "RetargetInputs", "RetargetOutput", "RetargetReport",
                       "Status", "run"), "retarget.stage")


__getattr__ = lazy_getattr(__name__, _LAZY)

# Bumped by hand whenever the stage's results change.
STAGE_VERSION = 2

__all__ = [
    "SCALE_GROUPS",
    "STAGE_VERSION",
    "CharacterSpec",
    "ContactAnchor",
    "LimbReport",
    "RetargetConfig",
    "RetargetInputs",
    "RetargetOutput",
    "RetargetReport",
    "Status",
    "character_from_skeleton",
    "character_from_toml",
    "headline",
    "run",
]

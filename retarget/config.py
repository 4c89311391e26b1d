"""The retarget stage's settings: one frozen, keyword-only, JSON-able dataclass."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NoReturn

from mocap._frozen import ReadOnlyDict
from mocap.contacts import FootContactThresholds
from mocap.errors import ConfigError

__all__ = ["ContactAnchor", "RetargetConfig"]

# The foot-contact detector's defaults, shared with `mocap.contacts`.
_THRESHOLDS = FootContactThresholds()


class ContactAnchor(enum.Enum):
    """Where a planted foot (or a resting hand) of the character is held during a contact."""

    # One spot for the whole contact: the actor's planted spot carried into the character's
    # space; the actor's own slip during the contact is removed too. The foot sits on the floor.
    FIXED = "fixed"
    # Wherever the actor's planted point is, carried into the character's space frame by frame:
    # only the slip the proportion change would add is removed (the actor's own slip is kept,
    # scaled), so retargeting onto the actor is exactly the identity.
    FOLLOW = "follow"


def _fail(message: str) -> NoReturn:
    raise ConfigError(f"RetargetConfig: {message}")


@dataclass(frozen=True, kw_only=True)
class RetargetConfig:
    """Settings of `retarget.run`.

    Attributes:
        segment_map: actor segment -> character segment, for characters named otherwise (an
            MJCF or BVH skeleton). Actor segments not listed map to the character segment of
            the same name. Every actor segment that carries a landmark must map somewhere.
            Several actor segments may map onto one character body (a robot's torso for the
            actor's thorax, head and clavicles): the one nearest the actor's root drives the
            body, the others' landmarks keep their offsets from it, in the body's frame.
        unmapped_links: how a character segment no actor segment maps to turns: "parent"
            (default: it keeps its rest pose relative to its parent) or "child" (one with a
            single child turns with the mapped segment below it, so a robot's chain of hinge
            links, as a shoulder's pitch, roll and yaw links, pivots at its top joint as the
            actor's joint does; see `retarget._mapping`).
        contact_anchor: "follow" (default: the character's planted point follows the actor's,
            carried through the world scaling, so only the slip the proportion change would add
            is removed and retargeting onto the actor is exactly the identity; simulate's
            planted-foot friction then holds the foot) or "fixed" (a planted foot stays at one
            spot of the character's floor for the whole contact, the actor's own slip removed
            too). See `ContactAnchor`.
        correct_contacts: False leaves the targets as the proportion change makes them (for
            comparisons); contacts are still detected and reported.
        floor_height_m: the floor's height [m]; None estimates it from the actor's feet. The
            character stands on the same floor.
        left_foot_markers, right_foot_markers: the markers whose landmarks detect and hold each
            foot's contacts; None (the default) takes them from the actor: the landmarks on
            each foot found by `mocap.contacts.feet`, then those at its ankle
            (`mocap.contacts.foot_marker_names`; LHEE, LTOE, LMT5, LANK with the CMU set);
            () for none.
        contact_height_m: a contact starts where a foot marker is lower than this above its
            planted height [m] ...
        contact_speed_m_per_s: ... and slower than this [m/s].
        release_height_m: a contact lasts while some foot marker stays lower than this [m] ...
        release_speed_m_per_s: ... and slower than this [m/s] (hysteresis: release >= entry).
        speed_window_s: speeds are central differences over this window [s] (the hold weights
            take the smaller of the backward and forward differences over half of it).
        min_contact_s: shorter contacts are dropped [s].
        min_gap_s: shorter breaks between two contacts of one limb are closed [s].
        plant_height_scale_m: within a contact each held marker weighs
            exp(-(lift / this)^2 - (speed / plant_speed_scale)^2), so the markers actually on the
            floor (the heel at heel strike, the toe at toe-off) carry the hold, and a foot none
            of whose markers is still is held little [m].
        plant_speed_scale_m_per_s: see `plant_height_scale_m` [m/s].
        blend_s: the correction ramps in before and out after a contact over this [s] (a
            smootherstep, the contact's rate of correction carried on and faded out).
        bridge_s: breaks between contacts up to this long [s] (a step's swing, a jump's flight)
            interpolate the correction from one contact to the next instead of ramping to 0.
        detect_hand_contacts: look for hands resting on something.
        left_hand_markers, right_hand_markers: markers of each hand; None (the default) takes
            them from the actor: the landmarks on each hand found by
            `mocap.contacts.hand_segments`, then those at its wrist (LFIN, LWRA, LWRB with the
            CMU set; none when the actor's hands carry no markers); () for none.
        hand_speed_m_per_s: a hand is still once all its markers are slower than this [m/s] ...
        hand_release_speed_m_per_s: ... and while they stay slower than this [m/s].
        hand_min_contact_s: a hand rests when it is still at least this long [s] and, during
            that time, comes within `hand_floor_clearance_m` of the floor or the body moves at
            least `hand_support_motion_m` relative to it (a hand hanging still beside a still
            body rests on nothing).
        hand_floor_clearance_m: see `hand_min_contact_s` [m]; also where hands are held on the
            floor (with `correct_contacts`): within it of the floor, the character's hand
            markers go to the actor's heights above it, scaled, fading out to twice it, and no
            hand is put through the floor (`_contacts.hand_floor_correction`).
        hand_support_motion_m: see `hand_min_contact_s` [m].
        max_landmark_mismatch_m: largest accepted distance between the given fitted landmark
            positions and the actor's forward kinematics [m]; beyond it the inputs do not
            belong together and the stage refuses them.
    """

    segment_map: Mapping[str, str] = field(default_factory=dict)
    unmapped_links: str = "parent"
    contact_anchor: str = ContactAnchor.FOLLOW.value
    correct_contacts: bool = True
    floor_height_m: float | None = None
    left_foot_markers: tuple[str, ...] | None = None
    right_foot_markers: tuple[str, ...] | None = None
    contact_height_m: float = _THRESHOLDS.contact_height_m
    release_height_m: float = _THRESHOLDS.release_height_m
    contact_speed_m_per_s: float = _THRESHOLDS.contact_speed_m_per_s
    release_speed_m_per_s: float = _THRESHOLDS.release_speed_m_per_s
    speed_window_s: float = _THRESHOLDS.speed_window_s
    min_contact_s: float = _THRESHOLDS.min_contact_s
    min_gap_s: float = _THRESHOLDS.min_gap_s
    plant_height_scale_m: float = 0.02
    plant_speed_scale_m_per_s: float = 0.1
    blend_s: float = 0.15
    bridge_s: float = 1.0
    detect_hand_contacts: bool = True
    left_hand_markers: tuple[str, ...] | None = None
    right_hand_markers: tuple[str, ...] | None = None
    hand_speed_m_per_s: float = 0.08
    hand_release_speed_m_per_s: float = 0.15
    hand_min_contact_s: float = 0.3
    hand_floor_clearance_m: float = 0.08
    hand_support_motion_m: float = 0.05
    max_landmark_mismatch_m: float = 0.01

    def __post_init__(self) -> None:
        seg_map = self.segment_map
        if not isinstance(seg_map, Mapping) or not all(
                isinstance(k, str) and k and isinstance(v, str) and v
                for k, v in seg_map.items()):
            _fail(f"segment_map must map actor segment names to character segment names "
                  f"(non-empty strings); got {seg_map!r}")
        object.__setattr__(self, "segment_map", ReadOnlyDict(sorted(seg_map.items())))
        if self.unmapped_links not in ("parent", "child"):
            _fail(f"unmapped_links must be 'parent' or 'child'; got {self.unmapped_links!r}")
        anchors = [a.value for a in ContactAnchor]
        if self.contact_anchor not in anchors:
            _fail(f"contact_anchor must be one of {anchors}; got {self.contact_anchor!r}")
        for name in ("correct_contacts", "detect_hand_contacts"):
            if not isinstance(getattr(self, name), bool):
                _fail(f"{name} must be true or false; got {getattr(self, name)!r}")
        if self.floor_height_m is not None:
            self._number("floor_height_m", lower=None)
        for name in ("contact_height_m", "release_height_m", "contact_speed_m_per_s",
                     "release_speed_m_per_s", "speed_window_s", "plant_height_scale_m",
                     "plant_speed_scale_m_per_s", "blend_s", "hand_floor_clearance_m",
                     "hand_speed_m_per_s", "hand_release_speed_m_per_s",
                     "max_landmark_mismatch_m"):
            self._number(name, lower=0.0, strict=True)
        for name in ("min_contact_s", "min_gap_s", "bridge_s", "hand_min_contact_s",
                     "hand_support_motion_m"):
            self._number(name, lower=0.0)
        if self.release_height_m < self.contact_height_m:
            _fail(f"release_height_m ({self.release_height_m}) must be >= contact_height_m "
                  f"({self.contact_height_m}) (hysteresis)")
        if self.release_speed_m_per_s < self.contact_speed_m_per_s:
            _fail(f"release_speed_m_per_s ({self.release_speed_m_per_s}) must be >= "
                  f"contact_speed_m_per_s ({self.contact_speed_m_per_s}) (hysteresis)")
        if self.hand_release_speed_m_per_s < self.hand_speed_m_per_s:
            _fail(f"hand_release_speed_m_per_s ({self.hand_release_speed_m_per_s}) must be >= "
                  f"hand_speed_m_per_s ({self.hand_speed_m_per_s}) (hysteresis)")
        for name in ("left_foot_markers", "right_foot_markers", "left_hand_markers",
                     "right_hand_markers"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, str) or not isinstance(value, tuple | list) or not all(
                    isinstance(m, str) and m for m in value):
                _fail(f"{name} must be a tuple of marker names; got {value!r}")
            if len(set(value)) != len(value):
                _fail(f"{name} has duplicates: {list(value)}")
            object.__setattr__(self, name, tuple(value))

    def _number(self, name: str, lower: float | None, strict: bool = False) -> None:
        value = getattr(self, name)
        ok = isinstance(value, int | float) and not isinstance(value, bool) \
            and math.isfinite(value)
        if ok and lower is not None:
            ok = value > lower if strict else value >= lower
        if not ok:
            rule = "a finite number" if lower is None else \
                f"a finite number {'>' if strict else '>='} {lower:g}"
            _fail(f"{name} must be {rule}; got {value!r}")
        object.__setattr__(self, name, float(value))

    @property
    def anchor(self) -> ContactAnchor:
        return ContactAnchor(self.contact_anchor)

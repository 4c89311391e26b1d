"""The floor against the whole body, beyond the contacts themselves: how the targets the
physics follows keep soles out of the floor and off it where they sweep along it
(`lowest_sole_m`, `swing_lift_m`), and which limbs the floor lifts when their markers pull
them into it (`lift_settings`, run by `simulate._physics`). Speeds are central differences
over +-25 ms (`simulate._contacts`).
"""

from __future__ import annotations

import math

import numpy as np

from mocap.contacts import hand_segments
from mocap.mjspec import geom_name
from simulate import _contacts, _model, _physics
from simulate.config import SimulateConfig


def _parts(cm: _model.CharacterModel, targets_m: np.ndarray, rate_hz: float
           ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per foot, `simulate._contacts.sole_sweep` of the model's contact boxes."""
    boxes = _model.model_soles(cm)
    return [_contacts.sole_sweep(cm.character, foot, boxes, targets_m, cm.floor_height_m,
                                 rate_hz) for foot in cm.feet]


def lowest_sole_m(cm: _model.CharacterModel, targets_m: np.ndarray, sole_heights_m: np.ndarray,
                  rate_hz: float) -> np.ndarray:
    """(T, 2) height above the floor of the lowest part of each foot's soles where the
    targets put it (heel, ball or toes; a foot on its toes stands on the toes' box) [m];
    `sole_heights_m` (the ankle segment's box) where a foot has no parts."""
    lowest = np.array(sole_heights_m)
    for side, (parts, _) in enumerate(_parts(cm, targets_m, rate_hz)):
        if parts.shape[1]:
            lowest[:, side] = parts.min(axis=1)
    return lowest


def swing_lift_m(cm: _model.CharacterModel, config: SimulateConfig, targets_m: np.ndarray,
                 planted: np.ndarray, rate_hz: float, lifted_m: np.ndarray) -> np.ndarray:
    """(T, 2) how far each foot's targets rise, beyond the (T, 2) `lifted_m` they already
    do, so that a sole the targets sweep fast along the floor while the foot is not planted
    clears it by `SimulateConfig.swing_clearance_m` (see there; half of it scaled with the
    character's leg) [m]."""
    scale = _model.size_scale(cm.character)
    slow = config.swing_speed_m_per_s * scale
    # Half of the clearance is a margin over the floor, half follows the size (the physics
    # tracks a bigger character's targets less closely, in metres).
    clearance = config.swing_clearance_m * (0.5 + 0.5 * scale)
    out = np.zeros(planted.shape)
    for side, (parts, speed) in enumerate(_parts(cm, targets_m, rate_hz)):
        if not parts.shape[1]:
            continue
        with np.errstate(invalid="ignore"):
            height = parts.min(axis=1)
            # 0 up to `slow`, all of it from twice that, smoothly between.
            u = np.clip(np.nan_to_num(speed / slow - 1.0), 0.0, 1.0)
            share = u * u * (3.0 - 2.0 * u)
            gap = np.nan_to_num(clearance - (height + lifted_m[:, side]))
        out[:, side] = np.where(planted[:, side], 0.0, share * np.maximum(gap, 0.0))
    return out


def lift_settings(cm: _model.CharacterModel, config: SimulateConfig, period_s: float
                  ) -> _physics.LiftSettings:
    """The floor's lift (`SimulateConfig.floor_lift`): each foot by its contact boxes with its
    leg's landmarks, each hand (with `body_contacts`) by its and its forearm's capsules with
    its arm's; the largest lift scaled with the character's leg."""
    ch, m = cm.character, cm.model
    groups = [(np.asarray(cm.foot_geom_ids[side], dtype=int), _contacts.leg_weights(ch, foot))
              for side, foot in enumerate(cm.feet) if len(cm.foot_geom_ids[side])]
    if config.body_contacts:
        for hand in hand_segments(ch):
            if hand is None:
                continue
            forearm = ch.segment(hand).parent
            geoms = [m.geom(geom_name(s)).id for s in (hand, forearm) if s is not None]
            groups.append((np.array(geoms, dtype=int), _contacts.hand_weights(ch, hand)))
    return _physics.LiftSettings(
        tuple(groups), config.floor_lift_allow_m, 1.0,
        math.exp(-period_s / config.floor_lift_decay_s),
        config.floor_lift_max_m * _model.size_scale(ch))

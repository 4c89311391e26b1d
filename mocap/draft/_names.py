"""Left and right from marker names: the usual conventions (LASI/RASI, L_IAS, L.Knee,
LeftHip, Knee_L, knee.l), after the prefix every name of the trial shares is trimmed."""

from __future__ import annotations

import os
import re
from collections.abc import Sequence

# Leading and trailing side tokens; a bare L/R before an upper-case letter or a digit.
_LEADING_EXACT = re.compile(r"^(?:(Left|LEFT|left|Right|RIGHT|right)|([LR])(?=[_.\- A-Z0-9])|"
                            r"([lr])(?=[_.\- ]))")
_TRAILING = re.compile(r"(?:[_.\- ](L|R|l|r|Left|Right|left|right|LEFT|RIGHT))$")


def common_prefix(names: Sequence[str]) -> str:
    """The prefix every name shares, cut back so that each name keeps two characters (a
    capture's subject letter, `LRFHD` `LLFHD` -> `L`); '' for fewer than 3 names."""
    if len(names) < 3:
        return ""
    prefix = os.path.commonprefix(list(names))
    shortest = min(len(n) for n in names)
    return prefix[: max(0, min(len(prefix), shortest - 2))]


def name_side(name: str) -> str:
    """'l', 'r' or '' (no side in the name)."""
    m = _LEADING_EXACT.match(name)
    if m:
        token = next(g for g in m.groups() if g)
        return "l" if token[0] in "lL" else "r"
    m = _TRAILING.search(name)
    if m:
        return "l" if m.group(1)[0] in "lL" else "r"
    return ""


def name_sides(names: Sequence[str]) -> list[str]:
    """The side of every name of a trial (after trimming the prefix they all share)."""
    prefix = common_prefix(names)
    return [name_side(n[len(prefix):]) for n in names]


_SWAP = {"Left": "Right", "LEFT": "RIGHT", "left": "right", "L": "R", "l": "r"}
_SWAP.update({v: k for k, v in list(_SWAP.items())})


def mirror_name(name: str) -> str | None:
    """The name with its side token swapped (LTH1 -> RTH1, Knee_L -> Knee_R, LeftHip ->
    RightHip); None for a name without a side."""
    m = _LEADING_EXACT.match(name)
    if m:
        token = next(g for g in m.groups() if g)
        return _SWAP[token] + name[len(token):]
    m = _TRAILING.search(name)
    if m:
        return name[: m.start(1)] + _SWAP[m.group(1)]
    return None


def name_mirrored(names: Sequence[str]) -> list[bool]:
    """Per name: whether its mirror (the other side's name, `mirror_name`) is in the trial
    too, after trimming the prefix they all share (LTH1 and RTH1: both True; RPV1 without an
    LPV1: False)."""
    prefix = common_prefix(names)
    have = {n[len(prefix):] for n in names}
    out = []
    for n in names:
        m = mirror_name(n[len(prefix):])
        out.append(m is not None and m in have)
    return out


# A subject prefix names a body when this many markers carry it: the sparsest full-body
# layouts hold 12-16 (three leg bones twice, pelvis, trunk); a prop or a wand holds 3-6.
SUBJECT_MIN_MARKERS = 12


def subject_prefixes(names: Sequence[str]) -> list[str]:
    """The subject prefixes (`Human1:`, the text up to and including the last ':') that each
    name a body's worth of markers (>= SUBJECT_MIN_MARKERS), in the order they first appear."""
    count: dict[str, int] = {}
    for n in names:
        prefix, colon, _ = n.rpartition(":")
        if colon and prefix:
            count[prefix + colon] = count.get(prefix + colon, 0) + 1
    return [p for p, k in count.items() if k >= SUBJECT_MIN_MARKERS]

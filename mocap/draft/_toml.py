"""The drafted marker set as TOML: the built-ins' form, a comment per marker."""

from __future__ import annotations

import json
import re

from mocap.draft._types import REVIEW_BELOW, MarkerDraft

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(name: str) -> str:
    return name if _BARE_KEY.match(name) else json.dumps(name, ensure_ascii=False)


def _comment(text: str) -> str:
    return " ".join(text.split())


def format_draft(draft: MarkerDraft) -> str:
    """The marker-set TOML of a draft (loads with `load_marker_set(path)` as
    `draft.marker_set()`)."""
    review = [m.name for m in draft.markers if m.review]
    lines = [
        f"# Marker set drafted by `marionette markers draft` from {_comment(draft.source)} "
        f"({draft.n_frames} frames).",
        "# Each marker: its segment, then the evidence and a confidence (0-1); choices below "
        f"{REVIEW_BELOW} are marked REVIEW.",
        "# Check it against the trial with `marionette markers check FILE TRIAL`.",
    ]
    for note in draft.notes:
        lines.append(f"# Note: {_comment(note)}")
    if review:
        lines.append(f"# To review ({len(review)}): {', '.join(review)}")
    for out in draft.left_out:
        lines.append(f"# Left out: {_comment(out.name)}: {_comment(out.reason)}")
    lines += [f"name = {json.dumps(draft.name, ensure_ascii=False)}", "", "[markers]"]
    for seg, names in draft.segments().items():
        lines.append(f"# {seg}: {' '.join(names)}")
    for m in draft.markers:
        flag = "REVIEW " if m.review else ""
        lines.append(f"{_key(m.name)} = {json.dumps(m.segment)}  # {flag}{m.confidence:.2f} "
                     f"{_comment(m.evidence)}")
    return "\n".join(lines) + "\n"

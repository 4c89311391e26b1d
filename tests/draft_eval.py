"""Scoring a drafted marker set against the `cmu` set on trials whose names are hidden, and
the unlabelled extra points (ghosts) the scoring adds: shared by tests/test_marker_draft.py and
bench/marker_draft.py."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mocap.draft import MarkerDraft
from mocap.markers import MarkerTrial, load_marker_set

GHOST_PREFIX = "ghost"


def cmu_segments() -> dict[str, str]:
    """Marker -> segment of the built-in `cmu` set."""
    return {m.name: m.segment for m in load_marker_set("cmu").markers}


def hidden(trial: MarkerTrial, rng: np.random.Generator) -> tuple[MarkerTrial, list[str]]:
    """The trial with its markers shuffled and renamed M00, M01, ... (the draft sees no
    names), and the true name of each renamed column."""
    order = rng.permutation(trial.n_markers)
    names = [f"M{k:02d}" for k in range(trial.n_markers)]
    anonymous = MarkerTrial(tuple(names), trial.positions_m[:, order], trial.rate_hz,
                            trial.source)
    return anonymous, [trial.names[i] for i in order]


def score(draft: MarkerDraft, truth: Sequence[str], segments: Mapping[str, str]) -> float:
    """Fraction of the trial's markers that `segments` knows which the draft puts on the same
    segment (a marker left out counts as wrong; ghosts are not counted)."""
    drafted = {m.name: m.segment for m in draft.markers}
    scored = [(f"M{k:02d}", t) for k, t in enumerate(truth) if t in segments]
    right = sum(drafted.get(name) == segments[t] for name, t in scored)
    return right / len(scored)


def ghosts_kept(draft: MarkerDraft, truth: Sequence[str]) -> list[str]:
    """The ghosts (truth names starting with `*` or GHOST_PREFIX) the draft kept."""
    drafted = {m.name for m in draft.markers}
    return [t for k, t in enumerate(truth) if f"M{k:02d}" in drafted and
            (t.startswith("*") or t.startswith(GHOST_PREFIX))]


def with_raw_unlabelled(trial: MarkerTrial, path: Path) -> MarkerTrial:
    """The trial plus the file's unlabelled `*N` points (which the reader drops), in metres;
    for Z-up millimetre files (CMU, HDM05)."""
    import ezc3d

    c3d = ezc3d.c3d(str(path))
    labels = [str(x).rpartition(":")[2] for x in c3d["parameters"]["POINT"]["LABELS"]["value"]]
    points = c3d["data"]["points"][:3].transpose(2, 1, 0) / 1000.0  # (T, N, 3) [m]
    extra = [i for i, name in enumerate(labels) if name.startswith("*")]
    if not extra:
        return trial
    p = points[:, extra].copy()
    p[np.all(p == 0.0, axis=2)] = np.nan
    names = trial.names + tuple(labels[i] for i in extra)
    return MarkerTrial(names, np.concatenate([trial.positions_m, p], axis=1), trial.rate_hz,
                       trial.source)


def synthetic_ghosts(trial: MarkerTrial, rng: np.random.Generator) -> MarkerTrial:
    """The trial plus four synthetic ghosts: a point still in the room (a reflection), a
    random walk, a flicker near a foot seen on 5 % of the frames, and a marker that rides on a
    foot for the first 30 % of the trial and then lies on the floor where it fell."""
    p = trial.positions_m
    t = p.shape[0]
    foot = p[:, trial.index("LTOE")] if "LTOE" in trial.names else np.nanmean(p, axis=1)
    still = np.tile(np.nanmedian(foot, axis=0) + [0.4, 0.3, -0.02], (t, 1))
    walk = np.nanmedian(foot, axis=0) + np.cumsum(rng.normal(0.0, 0.01, (t, 3)), axis=0)
    flicker = foot + rng.normal(0.0, 0.05, (t, 3))
    flicker[rng.random(t) > 0.05] = np.nan
    fell = foot + [0.0, 0.03, 0.0]
    k = int(0.3 * t)
    fell[k:] = fell[k - 1] * [1.0, 1.0, 0.0] + [0.0, 0.0, 0.01]
    extra = np.stack([still, walk, flicker, fell], axis=1)
    names = trial.names + tuple(f"{GHOST_PREFIX}_{n}" for n in ("still", "walk", "flicker",
                                                                "fell"))
    return MarkerTrial(names, np.concatenate([p, extra], axis=1), trial.rate_hz, trial.source)

"""`marionette markers draft` on layouts that mixed segments (brief "rigid"): clusters and
drafted segments made rigid, points outside the body left out, several subjects in one file.

Planted cases after the c3d.org captures that stopped in retarget with their drafts: sample_02
(a pelvis named on one side only, RPV1-3, with no LPV: the left leg hung from the left arm and
the arms went onto the thighs), sample_04's sub_labels (a computed tibia point 186 mm below
the floor drafted as the foot's only marker) and sample_37's two subjects `Human1:`/`Human2:`
drafted into one body.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic import make_synthetic_trial

from mocap.draft import DraftedMarker, draft_marker_set, format_draft, subject_prefixes
from mocap.draft._clusters import LOOSE_MIN_M, loose_members, make_rigid, rigid_with
from mocap.draft._distances import pair_stats
from mocap.draft._names import mirror_name, name_mirrored
from mocap.errors import MarkerSetError
from mocap.io.c3d import write_c3d
from mocap.markers import MarkerTrial, load_marker_set
from pipeline.cli import main

AGREEMENT_MIN = 0.95  # issue 14: >= 95 % of markers on the planted segment


def _agreement(draft_segments: dict[str, str], planted: dict[str, str]) -> float:
    return sum(draft_segments.get(n) == s for n, s in planted.items()) / len(planted)


def _planted(seed: int = 0) -> tuple[MarkerTrial, dict[str, str]]:
    case = make_synthetic_trial(seed)
    return case.trial, {m.name: m.segment for m in case.marker_set.markers}


# --- 1. rigid clusters and segments -----------------------------------------------------------

def _spreads(groups: list[list[int]], within_m: float, across_m: float) -> np.ndarray:
    n = sum(len(g) for g in groups)
    s = np.full((n, n), across_m)
    for g in groups:
        s[np.ix_(g, g)] = within_m
    np.fill_diagonal(s, 0.0)
    return s


def test_cluster_with_a_loose_member_moves_to_the_cluster_it_is_rigid_with() -> None:
    """Planted: markers 0-3 and 4-6 are two bones (3 mm spread within, 60 mm across), but the
    split put marker 3 with 4-6; marker 7 moves 80 mm against everything."""
    s = _spreads([[0, 1, 2, 3], [4, 5, 6], [7]], 0.003, 0.060)
    s[7, :] = s[:, 7] = 0.080
    s[7, 7] = 0.0
    wrong = [[0, 1, 2], [3, 4, 5, 6, 7]]
    loose = loose_members(s, wrong[1])
    assert [i for i, _, _ in loose] == [7, 3]
    assert loose[1][1] == pytest.approx(0.060) and loose[1][2] == pytest.approx(0.003)
    assert rigid_with(s, 3, [[0, 1, 2], [4, 5, 6]]) == 0
    assert rigid_with(s, 7, [[0, 1, 2], [4, 5, 6]]) is None
    # Moved only where clearly (3x) more rigid than where it was: 3 mm vs 60 mm yes, vs 8 no.
    assert rigid_with(s, 3, [[0, 1, 2], [4, 5, 6]], loose_m=0.060) == 0
    assert rigid_with(s, 3, [[0, 1, 2], [4, 5, 6]], loose_m=0.008) is None
    assert make_rigid(s, wrong) == [[0, 1, 2, 3], [4, 5, 6], [7]]


def test_soft_cluster_keeps_its_members() -> None:
    """A breathing thorax: one marker 25 mm against the others (3 mm among themselves) is
    above 3x their spread but under LOOSE_MIN_M: it stays."""
    s = _spreads([[0, 1, 2, 3]], 0.003, 0.0)
    s[3, :3] = s[:3, 3] = 0.025
    assert 0.025 < LOOSE_MIN_M
    assert loose_members(s, [0, 1, 2, 3]) == []
    assert make_rigid(s, [[0, 1, 2, 3]]) == [[0, 1, 2, 3]]


def test_drafted_segment_with_a_loose_member_is_made_rigid() -> None:
    """A toe marker drafted onto the shank (sub_labels' LTOE: 61 mm against LTIB, 2 mm
    against LFOO) goes to the foot it is rigid with, for review."""
    from mocap.draft import _rigid_segments

    trial, planted = _planted(0)
    markers = [DraftedMarker(n, planted[n], "planted", 0.9) for n in trial.names]
    markers[trial.names.index("LTOE")] = DraftedMarker("LTOE", "l_shank", "planted", 0.9)
    out = {m.name: m for m in _rigid_segments(trial, pair_stats(trial.positions_m), markers)}
    assert out["LTOE"].segment == "l_foot"
    assert out["LTOE"].review and "against the other l_shank markers" in out["LTOE"].evidence
    assert all(out[n].segment == planted[n] for n in trial.names)


def test_mirror_names() -> None:
    assert [mirror_name(n) for n in ("LTH1", "RPV1", "Knee_L", "LeftHip", "knee.l", "CLAV")] \
        == ["RTH1", "LPV1", "Knee_R", "RightHip", "knee.r", None]
    assert name_mirrored(["LTH1", "RTH1", "RPV1", "CLAV"]) == [True, True, False, False]


def test_pelvis_named_on_one_side_joins_both_legs() -> None:
    """Planted sample_02: the pelvis markers all named on the right with no left mirror
    (RPV1-4). The draft must not take the across-sides edge cost for them: before, the left
    thigh hung from the left arm and the planted body came out scrambled."""
    trial, planted = _planted(0)
    rename = {"LFWT": "RPV1", "RFWT": "RPV2", "LBWT": "RPV3", "RBWT": "RPV4"}
    trial = MarkerTrial([rename.get(n, n) for n in trial.names], trial.positions_m,
                        trial.rate_hz, "one-sided pelvis")
    planted = {rename.get(n, n): s for n, s in planted.items()}
    drafted = {m.name: m.segment for m in draft_marker_set(trial).markers}
    assert _agreement(drafted, planted) >= 39 / 41  # LELB/RELB: forearm, as on the named set
    for name in ("RPV1", "RPV2", "RPV3", "RPV4", "LTHI", "LKNE", "RTHI", "RKNE", "LUPA"):
        assert drafted[name] == planted[name], name


# --- 2. points outside the body ---------------------------------------------------------------

def test_computed_point_below_the_floor_is_left_out() -> None:
    """Planted sub_labels: a point moving with the left ankle 0.30 m below it (a tibia axis
    point under the floor, > 200 mm from every marker) was drafted as the foot's."""
    trial, planted = _planted(0)
    below = trial.positions_m[:, trial.names.index("LANK")] - [0.0, 0.0, 0.30]
    trial = MarkerTrial(trial.names + ("LTIA",),
                        np.concatenate([trial.positions_m, below[:, None]], axis=1),
                        trial.rate_hz, "with a point below the floor")
    draft = draft_marker_set(trial)
    assert "LTIA" not in {m.name for m in draft.markers}
    reason = {o.name: o.reason for o in draft.left_out}["LTIA"]
    assert reason.startswith("outside the body") and "mm below the floor" in reason
    drafted = {m.name: m.segment for m in draft.markers}
    assert _agreement(drafted, planted) >= 39 / 41
    assert "# Left out: LTIA: outside the body" in format_draft(draft)


# --- 3. several subjects ----------------------------------------------------------------------

def _two_subjects(second_seed: int = 1) -> tuple[MarkerTrial, dict[str, str]]:
    """Two planted subjects 4 m apart, names prefixed Human1: and Human2:."""
    a, planted = _planted(0)
    b, _ = _planted(second_seed)
    names = tuple(f"Human1:{n}" for n in a.names) + tuple(f"Human2:{n}" for n in b.names)
    p = np.concatenate([a.positions_m, b.positions_m + [4.0, 0.0, 0.0]], axis=1)
    return (MarkerTrial(names, p, a.rate_hz, "two subjects"),
            {f"Human1:{n}": s for n, s in planted.items()})


def test_two_subjects_need_a_prefix() -> None:
    trial, planted = _two_subjects()
    assert subject_prefixes(trial.names) == ["Human1:", "Human2:"]
    with pytest.raises(MarkerSetError) as exc:
        draft_marker_set(trial)
    text = str(exc.value)
    assert "'Human1:' (41 markers)" in text and "'Human2:' (41 markers)" in text
    assert "--prefix" in text
    with pytest.raises(MarkerSetError, match="'Human1:', 'Human2:'"):
        draft_marker_set(trial, prefix="Human3:")
    draft = draft_marker_set(trial, prefix="Human1:")
    assert {m.name for m in draft.markers} <= set(planted)
    assert _agreement({m.name: m.segment for m in draft.markers}, planted) >= AGREEMENT_MIN
    assert "only the 41 markers named Human1:*" in draft.notes[0]
    assert "Human2:" not in format_draft(draft).split("[markers]")[1]


def test_cli_prefix_and_run_ignore_the_other_subject(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """`markers draft --prefix Human1:` lists only Human1's markers, and `marionette run` with
    that set gives the same results whatever the other subject does."""
    files = []
    for seed in (1, 2):  # the second subject differs between the two files
        trial, _ = _two_subjects(seed)
        path = tmp_path / f"two_{seed}.c3d"
        write_c3d(path, trial)
        files.append(path)
    toml = tmp_path / "human1.toml"
    assert main(["markers", "draft", str(files[0]), "--prefix", "Human1:", "--out",
                 str(toml)]) == 0
    assert "41 markers" in capsys.readouterr().out
    marker_set = load_marker_set(toml)
    assert len(marker_set.markers) == 41
    assert all(n.startswith("Human1:") for n in marker_set.names)
    assert main(["markers", "draft", str(files[0])]) == 2
    assert "--prefix" in capsys.readouterr().err
    reports = []
    for k, path in enumerate(files):
        out = tmp_path / f"run{k}"
        assert main(["run", "--markers", str(path), "--marker-set", str(toml), "--out",
                     str(out), "--cache", str(tmp_path / f"cache{k}")]) == 0
        reports.append(json.loads((out / "report.json").read_text()))
    for stage in ("estimate", "retarget", "simulate"):
        assert stage in reports[0]
    est = [r["estimate"]["residuals"]["median_frame_rms_m"] for r in reports]
    assert est[0] == est[1]
    assert _without_timing(reports[0]) == _without_timing(reports[1])


def _without_timing(report: dict) -> str:
    """The simulate report without wall-clock figures (frames/s, seconds)."""
    def strip(x: object) -> object:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items()
                    if "per_s" not in k and "seconds" not in k and not k.endswith("_s")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x
    return json.dumps(strip(report["simulate"]), sort_keys=True)


def test_two_subjects_without_prefixes_are_refused() -> None:
    """Two planted bodies 4 m apart whose names carry no subject prefix (LFHD, S2LFHD)."""
    trial, _ = _two_subjects()
    names = tuple(n.replace("Human1:", "").replace("Human2:", "S2") for n in trial.names)
    trial = MarkerTrial(names, trial.positions_m, trial.rate_hz, "two bodies")
    assert subject_prefixes(trial.names) == []
    with pytest.raises(MarkerSetError, match=r"2 groups of markers more than 0.6 m apart"
                                             r".*41 markers \(LFHD.*41 markers \(S2LFHD"):
        draft_marker_set(trial)
    one = trial.select(names[:41])
    assert len(draft_marker_set(one).markers) == 41

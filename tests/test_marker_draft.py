"""`marionette markers draft` (issue 14): a marker set drafted from a trial's motion.

Targets: from unlabelled positions (markers shuffled and renamed; names used only to score)
>= 95 % of the markers on the segment the `cmu` set gives them, on planted-truth trials, CMU
and HDM05 captures, a short trial and with ghosts present; the drafted TOML loads as the
draft; bad input fails naming the file and what is needed.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from draft_eval import (
    GHOST_PREFIX,
    cmu_segments,
    ghosts_kept,
    hidden,
    score,
    synthetic_ghosts,
    with_raw_unlabelled,
)
from synthetic import make_synthetic_trial

from mocap.draft import MIN_FRAMES, MIN_MARKERS, draft_marker_set, format_draft
from mocap.draft._names import common_prefix, name_side, name_sides
from mocap.errors import MarkerSetError
from mocap.io.trial import read_trial
from mocap.markers import MarkerTrial, load_marker_set
from pipeline.cli import main

AGREEMENT_MIN = 0.95  # issue 14: >= 95 % of markers on the `cmu` set's segment
CMU = "cmu_mocap/01_01.c3d"
HDM = "hdm05/HDM_mm_01-02_03_120.c3d"
# A 2 s slice of CMU 01_01 in which the subject jumps (every joint moves; 2 s slices in which
# the subject stands still cannot be drafted from motion, see README).
MOVING_SLICE = (1000, 1240)


def _agreement(trial: MarkerTrial, seed: int = 0) -> float:
    anonymous, truth = hidden(trial, np.random.default_rng(seed))
    return score(draft_marker_set(anonymous, use_names=False), truth, cmu_segments())


# --- planted truth ----------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planted_truth_segments_and_sides(seed: int) -> None:
    case = make_synthetic_trial(seed)
    anonymous, truth = hidden(case.trial, np.random.default_rng(seed))
    draft = draft_marker_set(anonymous, use_names=False)
    planted = {m.name: m.segment for m in case.marker_set.markers}
    assert score(draft, truth, planted) >= AGREEMENT_MIN
    # Sides come from the body's own axes alone: no marker on the wrong side.
    names = {f"M{k:02d}": t for k, t in enumerate(truth)}
    for m in draft.markers:
        want = planted[names[m.name]]
        if m.segment[:2] in ("l_", "r_") and want[:2] in ("l_", "r_"):
            assert m.segment[:2] == want[:2], (names[m.name], m.segment)


def test_planted_truth_mirrored_subject_swaps_sides() -> None:
    """Mirroring the capture (y -> -y) swaps every side: the sides follow the body."""
    case = make_synthetic_trial(0)
    p = case.trial.positions_m * [1.0, -1.0, 1.0]
    anonymous, truth = hidden(MarkerTrial(case.trial.names, p, case.trial.rate_hz),
                              np.random.default_rng(0))
    draft = draft_marker_set(anonymous, use_names=False)
    names = {f"M{k:02d}": t for k, t in enumerate(truth)}
    sided = [m for m in draft.markers if m.segment[:2] in ("l_", "r_")]
    flipped = sum(m.segment[0] != names[m.name][0].lower() for m in sided)
    assert flipped >= AGREEMENT_MIN * len(sided)


# --- real captures ----------------------------------------------------------------------------

@pytest.mark.parametrize("rel", [CMU, HDM])
def test_real_capture_relabelled(shared_data: Path, rel: str) -> None:
    assert _agreement(read_trial(shared_data / rel)) >= AGREEMENT_MIN


def test_short_trial(shared_data: Path) -> None:
    trial = read_trial(shared_data / CMU).frames(*MOVING_SLICE)
    assert trial.duration_s == pytest.approx(2.0)
    assert _agreement(trial) >= AGREEMENT_MIN


HDM_BD = "hdm05/HDM_bd_05-01_01_120.c3d"


def _slice_segments(path: Path, start: int) -> tuple[float, dict[str, str]]:
    """The 2 s slice of `path` from frame `start` drafted with its names hidden: its score
    against `cmu` and each true name's drafted segment."""
    trial = read_trial(path)
    n = int(round(2.0 * trial.rate_hz))
    anonymous, truth = hidden(trial.frames(start, start + n), np.random.default_rng(0))
    draft = draft_marker_set(anonymous, use_names=False)
    drafted = {m.name: m.segment for m in draft.markers}
    return (score(draft, truth, cmu_segments()),
            {t: drafted.get(f"M{k:02d}", "") for k, t in enumerate(truth)})


def test_short_slice_head_hung_on_an_arm(shared_data: Path) -> None:
    """CMU 01_01 [240:480]: the head, still against the left arm, hangs on it in the cluster
    tree; its markers lie above the thorax on every frame and are the head's (the slice
    scored 83 % when they went to the upper arm)."""
    agreement, drafted = _slice_segments(shared_data / CMU, 240)
    assert [drafted[m] for m in ("LFHD", "RFHD", "LBHD", "RBHD")] == ["head"] * 4
    assert agreement >= AGREEMENT_MIN


def test_short_slice_trunk_broken_while_turning(shared_data: Path) -> None:
    """CMU 01_01 [960:1200]: turning, the tree hangs the head's markers on the thorax and the
    left arm and takes CLAV for the head (legs and arms still found); its head holds none of
    the upright body's head by the geometry, which drafts the body (71 % before)."""
    agreement, drafted = _slice_segments(shared_data / CMU, 960)
    assert [drafted[m] for m in ("LFHD", "RFHD", "LBHD", "RBHD")] == ["head"] * 4
    assert [drafted[m] for m in ("C7", "CLAV", "STRN", "T10")] == ["thorax"] * 4
    assert agreement >= AGREEMENT_MIN


def test_short_slice_legs_hung_from_a_thigh(shared_data: Path) -> None:
    """CMU 01_01 [1920:2160]: the legs hang from a thigh cluster and the pelvis's markers are
    taken for the thorax's (legs and arms still found); the tree's pelvis shares none of the
    upright body's pelvis by the geometry, which drafts the body (71 % before)."""
    agreement, drafted = _slice_segments(shared_data / CMU, 1920)
    assert [drafted[m] for m in ("LFWT", "RFWT", "LBWT", "RBWT")] == ["pelvis"] * 4
    assert agreement >= AGREEMENT_MIN


def test_short_slice_still_hips(shared_data: Path) -> None:
    """HDM05 mm [480:720]: the hips do not move, both thigh markers cluster with the pelvis
    and the legs hang from the knees; the thigh markers go to the thighs and the shin
    markers stay on the shanks (90 % before)."""
    agreement, drafted = _slice_segments(shared_data / HDM, 480)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}THI"] == f"{s}_thigh"
        assert drafted[f"{side}KNE"] == f"{s}_thigh"
        assert drafted[f"{side}SHN"] == f"{s}_shank"
    assert agreement >= AGREEMENT_MIN


def test_short_slice_thorax_hung_on_an_arm(shared_data: Path) -> None:
    """HDM05 bd [3360:3600]: legs, pelvis and head move as one, the thorax's cluster hangs
    between it and the right arm; the arm starts beyond the thorax, whose markers stay the
    thorax's (83 % before)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 3360)
    assert [drafted[m] for m in ("C7", "CLAV", "STRN", "T10")] == ["thorax"] * 4
    assert drafted["RSHO"] == "r_clavicle"
    assert drafted["RUPA"] == "r_upperarm"
    assert agreement >= AGREEMENT_MIN


def test_short_slice_folded_leg(shared_data: Path) -> None:
    """HDM05 mm [2400:2640]: a crouch folds the legs, the heel lies nearer the hip than the
    ankle zone's reach; in the foot zone the ankle marker (nearest the shin's) stays on the
    shank and the heel goes to the foot."""
    agreement, drafted = _slice_segments(shared_data / HDM, 2400)
    assert drafted["LHEE"] == "l_foot"
    assert drafted["LANK"] == "l_shank"
    assert drafted["RANK"] == "r_shank"
    assert agreement >= AGREEMENT_MIN


@pytest.mark.parametrize(("rel", "start", "sides"),
                         [(CMU, 2400, "R"), (HDM_BD, 2880, "LR"), (HDM_BD, 3120, "LR")])
def test_short_slice_one_acromion_per_side(shared_data: Path, rel: str, start: int,
                                           sides: str) -> None:
    """A still shoulder: the shoulder marker clusters with the thorax and the arm's nearest
    marker (the upper arm's) was taken for the clavicle's; each side has one clavicle
    marker, the acromion (HDM05's LUPA lies as high as its LSHO, farther out). (CMU 01_01
    [2400:2640]'s left arm is still wrong: its shoulder marker hangs on the arm, whose root
    joint fits beyond it.)"""
    agreement, drafted = _slice_segments(shared_data / rel, start)
    for side in sides:
        s = side.lower()
        assert drafted[f"{side}SHO"] == f"{s}_clavicle", side
        assert drafted[f"{side}UPA"] == f"{s}_upperarm", side
    assert agreement >= AGREEMENT_MIN


def test_ghosts_left_out(shared_data: Path) -> None:
    path = shared_data / HDM
    trial = synthetic_ghosts(with_raw_unlabelled(read_trial(path), path),
                             np.random.default_rng(1))
    assert {"*0", "*1", "*2"} <= set(trial.names)
    anonymous, truth = hidden(trial, np.random.default_rng(0))
    draft = draft_marker_set(anonymous, use_names=False)
    assert score(draft, truth, cmu_segments()) >= AGREEMENT_MIN
    # The synthetic ghosts are left out; HDM05's `*N` repeat a marker exactly (copies), so
    # without names they may stay, on their twin's segment.
    assert [g for g in ghosts_kept(draft, truth) if g.startswith(GHOST_PREFIX)] == []
    # With names, `*N` points are left out by name.
    named = draft_marker_set(trial)
    assert {"*0", "*1", "*2"} <= {o.name for o in named.left_out}


def test_synthetic_ghosts_left_out_cmu(shared_data: Path) -> None:
    """CMU 01_01 with the four synthetic ghosts: the draft still agrees with `cmu` and leaves
    them out (a body frame fitted with the ghost still in the room had its midplane and feet
    bent, and the geometry's check of the tree failed every marker)."""
    trial = synthetic_ghosts(read_trial(shared_data / CMU), np.random.default_rng(1))
    anonymous, truth = hidden(trial, np.random.default_rng(0))
    draft = draft_marker_set(anonymous, use_names=False)
    assert score(draft, truth, cmu_segments()) >= AGREEMENT_MIN
    assert ghosts_kept(draft, truth) == []


def test_qualisys_trochanters_and_tuberosities(shared_data: Path) -> None:
    """Qualisys.c3d (1.7 s of walking): its left hip fits 13 cm low and the trochanter L_FTC
    clusters with the pelvis; the draft mirrors the right hip and sends each trochanter to
    its thigh, each tibial tuberosity and fibula head to its shank."""
    trial = read_trial(shared_data / "ezc3d_samples/Qualisys.c3d")
    for use_names in (True, False):
        drafted = {m.name: m.segment for m in draft_marker_set(trial, use_names=use_names)
                   .markers}
        for side in "LR":
            s = side.lower()
            assert drafted[f"{side}_FTC"] == f"{s}_thigh", use_names
            assert drafted[f"{side}_TTC"] == f"{s}_shank", use_names
            assert drafted[f"{side}_FAX"] == f"{s}_shank", use_names
            assert drafted[f"{side}_FLE"] == f"{s}_thigh", use_names
            assert drafted[f"{side}_IAS"] == "pelvis", use_names


def test_mirror_roots_replaces_the_worse_hip() -> None:
    """Planted: body left +y, up +z; the right hip fitted 20 cm low with a worse fit is
    replaced by the left one's mirror image; hips within ROOT_MIRROR_M stay."""
    from mocap.draft._joints import Joint
    from mocap.draft._label import ROOT_MIRROR_M, _Limb, _mirror_roots
    from mocap.draft._tree import ClusterTree

    f = 5
    ones = np.ones((f, 1))
    left = np.tile([0.0, 1.0, 0.0], (f, 1))
    pel = np.zeros((f, 3))
    tho = np.tile([0.0, 0.0, 0.5], (f, 1))
    good = ones * [0.02, 0.09, -0.08]
    for drop, replaced in ((0.2, True), (0.5 * ROOT_MIRROR_M, False)):
        bad = ones * [0.02, -0.09, -0.08 - drop]
        tree = ClusterTree(((0,), (1,), (2,)), {(0, 1): Joint(0.01, good),
                                                (0, 2): Joint(0.03, bad)})
        legs = [_Limb(0, 1, [1], 0.9, 0.0, "l", kind="leg"),
                _Limb(0, 2, [2], 0.9, 0.0, "r", kind="leg")]
        notes = _mirror_roots(np.zeros((f, 3, 3)), tree, legs, left, pel, tho)
        want = ones * [0.02, -0.09, -0.08] if replaced else bad
        assert np.allclose(tree.joint(0, 2).centre_m, want)
        assert np.allclose(tree.joint(0, 1).centre_m, good)
        assert bool(notes) == replaced


# --- bad input --------------------------------------------------------------------------------

def test_too_few_frames() -> None:
    case = make_synthetic_trial(0, n_frames=MIN_FRAMES - 1, gap_fraction=0.0)
    with pytest.raises(MarkerSetError, match=rf"synthetic\(seed=0\): {MIN_FRAMES - 1} frames"
                                             rf".*>= {MIN_FRAMES} frames"):
        draft_marker_set(case.trial)


def test_too_few_markers() -> None:
    case = make_synthetic_trial(0, gap_fraction=0.0)
    trial = case.trial.select(["LFWT", "RFWT", "LBWT", "LKNE"])
    with pytest.raises(MarkerSetError, match=rf"4 markers usable.*>= {MIN_MARKERS} markers"):
        draft_marker_set(trial)


def _still_subject(lying: bool = False) -> MarkerTrial:
    """The synthetic subject's first pose held for 200 frames (0.5 mm noise), standing or laid
    on its back (z -> x)."""
    case = make_synthetic_trial(0, gap_fraction=0.0)
    still = np.repeat(case.trial.positions_m[:1], 200, axis=0)
    still = still + np.random.default_rng(0).normal(0.0, 0.0005, still.shape)
    if lying:
        still = still[..., [2, 1, 0]]
    return MarkerTrial(case.trial.names, still, 120.0, "still")


def test_still_body_drafted_from_its_geometry() -> None:
    """A subject standing still shows no joints: every marker is drafted from the body's
    geometry, for review, each on its own side (left-right axis from the mirror plane,
    forward from the feet)."""
    trial = _still_subject()
    anonymous, truth = hidden(trial, np.random.default_rng(0))
    draft = draft_marker_set(anonymous, use_names=False)
    assert any("still body's geometry" in n for n in draft.notes)
    assert all(m.review for m in draft.markers)
    names = {f"M{k:02d}": t for k, t in enumerate(truth)}
    planted = {m.name: m.segment for m in make_synthetic_trial(0).marker_set.markers}
    sided = [m for m in draft.markers if m.segment[:2] in ("l_", "r_")]
    assert len(sided) >= 0.5 * len(draft.markers)
    for m in sided:
        want = planted[names[m.name]]
        if want[:2] in ("l_", "r_"):
            assert m.segment[:2] == want[:2], (names[m.name], m.segment)


def test_still_lying_body_is_refused() -> None:
    """Lying still, neither the motion nor the upright body's geometry can tell the parts:
    the draft says so instead of guessing."""
    with pytest.raises(MarkerSetError, match="no pair of limbs found.*not upright"):
        draft_marker_set(_still_subject(lying=True))


def test_still_legs_t_pose(shared_data: Path) -> None:
    """HDM05 bd's first 2 s: the subject stands in a T-pose (legs and trunk one rigid cluster,
    both arms another): drafted from the body's geometry."""
    trial = read_trial(shared_data / "hdm05/HDM_bd_05-01_01_120.c3d").frames(0, 240)
    assert _agreement(trial) >= AGREEMENT_MIN


def test_feet_point_forward() -> None:
    """Planted: a foot's toe marker lies ahead of and below its heel and ankle markers: the
    forward candidate along +x is forward, along -x backward; a frame without three markers
    in the foot zone gives no vote."""
    from mocap.draft._body import feet_forward

    foot = np.array([[0.15, 0.1, 0.02], [-0.05, 0.1, 0.06], [0.0, 0.1, 0.09],
                     [0.15, -0.1, 0.02], [0.0, -0.1, 0.5], [0.0, 0.0, 1.5]])
    p = np.stack([foot, foot])
    p[1, :3, 2] += 1.0  # second frame: only one marker low
    x = np.tile([1.0, 0.0, 0.0], (2, 1))
    assert feet_forward(p, x).tolist() == [1.0, 0.0]
    assert feet_forward(p, -x).tolist() == [-1.0, 0.0]


def test_feet_point_forward_on_a_heel_pivot() -> None:
    """Planted: a foot turning on its heel raises its toe above the heel (the ankle marker
    still highest): the toe and forefoot lie ahead of the ankle, forward stays forward (the
    zone's height-position covariance voted backward here)."""
    from mocap.draft._body import feet_forward

    pivot = np.array([[0.15, 0.1, 0.09], [0.12, 0.13, 0.08], [-0.05, 0.1, 0.02],
                      [0.0, 0.11, 0.12], [0.15, -0.1, 0.02], [0.0, -0.1, 0.5],
                      [0.0, 0.0, 1.5]])
    x = np.array([[1.0, 0.0, 0.0]])
    assert feet_forward(pivot[None], x).tolist() == [1.0]
    assert feet_forward(pivot[None], -x).tolist() == [-1.0]


def test_mirror_track_follows_a_turn_through_frontal_flips() -> None:
    """Planted scores: the best plane turns 120 deg over 40 frames, and on 5 frames the
    frontal plane (90 deg off) scores a little better; the track keeps to the turn, unwrapped
    (one sign of the normal along it, though the turn crosses the 0/180 deg wrap)."""
    from mocap.draft._body import MIRROR_DIRECTIONS, mirror_track

    a = MIRROR_DIRECTIONS
    true = (150 + np.linspace(0, 120, 40)) % 180  # deg
    th = np.arange(a) * 180 / a
    gap = np.abs((th[None] - true[:, None] + 90) % 180 - 90)
    scores = 0.01 + 0.001 * gap
    flips = [3, 11, 20, 27, 35]
    frontal = np.abs(np.abs((th[None] - true[flips, None] + 90) % 180 - 90) - 90)
    scores[flips] = np.minimum(scores[flips], 0.009 + 0.001 * frontal)
    assert np.all(np.abs((th[scores.argmin(axis=1)][flips] - true[flips] + 90) % 180 - 90) > 80)
    got = np.degrees(mirror_track(scores))
    assert np.abs(np.diff(got)).max() < 10
    err = np.abs((got - (150 + np.linspace(0, 120, 40)) + 90) % 180 - 90)
    assert err.max() <= 180 / a


@pytest.mark.parametrize(("start", "least"), [(3120, AGREEMENT_MIN), (3360, AGREEMENT_MIN)])
def test_short_slice_turning_body_frame(shared_data: Path, start: int, least: float) -> None:
    """HDM05 mm [3120:3360] (standing up) and [3360:3600] (a half turn on the spot, the feet
    pivoting, the arms hanging): each frame's best mirror plane flips to the frontal one on
    some frames and its normal's sign is arbitrary; the tracked planes give the body's left
    (the pelvis's left markers to that side) on every frame, forward agreed by the feet (the
    body frame was refused before: 19.5 % and 0 %)."""
    from mocap.draft._body import FEET_AGREE, body_frame

    trial = read_trial(shared_data / HDM).frames(start, start + 240)
    p = trial.positions_m
    frame = body_frame(p)
    assert frame is not None and frame.feet_agree >= FEET_AGREE
    left = sum(p[:, trial.index(f"L{m}")] - p[:, trial.index(f"R{m}")] for m in ("FWT", "BWT"))
    assert np.all(np.sum(left * frame.left, axis=1) > 0)
    assert _agreement(trial) >= least


@pytest.mark.parametrize("start", [480, 2160])
def test_short_slice_still_arms_by_the_elbow(shared_data: Path, start: int) -> None:
    """CMU 01_01 [480:720] and [2160:2400]: the arms drafted from the still body's geometry.
    Their shoulder joint lies under the acromion marker; of the two markers about the elbow
    the nearer is the elbow's (upper arm), the hand's by its distance from it; wrists hanging
    beside the hips are the arm's, not the pelvis's (90.2 % and 75.6 % before)."""
    agreement, drafted = _slice_segments(shared_data / CMU, start)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}ELB"] == f"{s}_upperarm"
        assert drafted[f"{side}WRA"] == f"{s}_forearm"
        assert drafted[f"{side}WRB"] == f"{s}_forearm"
    assert drafted["LFIN"] == "l_hand"
    assert agreement >= AGREEMENT_MIN


def test_short_slice_crouch_legs_lower(shared_data: Path) -> None:
    """HDM05 mm [2640:2880]: a crouch; a hand reaches as low as the feet and the arms reach
    farther than the folded legs: the legs are the pair whose higher end is lower (the arms
    were taken as the legs: 0 %; the folded legs' knee and heel markers still go to the
    shanks)."""
    agreement, drafted = _slice_segments(shared_data / HDM, 2640)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}TOE"] == f"{s}_foot"
        assert drafted[f"{side}THI"] == f"{s}_thigh"
        assert drafted[f"{side}FIN"] == f"{s}_hand"
    assert agreement >= CROUCH_MIN


# HDM05 mm [2640:2880]'s draft with the legs found (0 % before; see the test's docstring).
CROUCH_MIN = 0.8


def test_short_slice_still_knee(shared_data: Path) -> None:
    """HDM05 bd [1200:1440]: the left knee does not bend; its marker keeps its distances to
    the thigh (3 mm) and the shank (2 mm) alike, within noise: it goes to the thigh, whose end
    it marks (it went to the shank: 92.7 %)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 1200)
    assert drafted["LKNE"] == "l_thigh"
    assert drafted["RKNE"] == "r_thigh"
    assert agreement >= AGREEMENT_MIN


def test_walking_hips_stay_on_the_pelvis(shared_data: Path) -> None:
    """c3d.org Walk1 (a walk): its feet give the upright body a forward, and its hip markers
    (VRHI, VLHI, VMID_2) lie below the template's pelvis/thigh cut; the legs hang from their
    hips (root joints 0.80 m up, above the mid-thigh), so these stay the pelvis's (they went
    to the thighs, and the estimate's residual grew from 3.3 to 4.0 mm)."""
    draft = draft_marker_set(read_trial(shared_data / "c3d_org_samples/sample_00/Walk1.c3d"))
    drafted = {m.name: m.segment for m in draft.markers}
    assert [drafted[m] for m in ("VRHI", "VLHI", "VMID_2")] == ["pelvis"] * 3
    assert not any("hips did not move" in note for note in draft.notes)


def test_edges_across_named_sides_cost_more() -> None:
    """Planted: a left-named and a right-named one-marker cluster move as one (legs held
    together in a roll: distance spread 1 mm), each 10 mm against a trunk marker. Without
    names the tree joins the two directly; with names both hang from the trunk."""
    from mocap.draft._tree import cluster_side, cluster_tree

    sides = ["l", "r", ""]
    assert (cluster_side([0], sides), cluster_side([1], sides), cluster_side([0, 1], sides)) \
        == ("l", "r", "")
    p = np.random.default_rng(0).normal(0.0, 0.01, (20, 3, 3))
    spread = np.array([[0.0, 0.001, 0.01], [0.001, 0.0, 0.01], [0.01, 0.01, 0.0]])
    clusters = [[0], [1], [2]]
    assert set(cluster_tree(p, spread, clusters).edges) == {(0, 1), (0, 2)} or \
        set(cluster_tree(p, spread, clusters).edges) == {(0, 1), (1, 2)}
    assert set(cluster_tree(p, spread, clusters, sides).edges) == {(0, 2), (1, 2)}


def test_cli_unreadable_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.c3d"
    bad.write_bytes(b"not a c3d file")
    assert main(["markers", "draft", str(bad), "--out", str(tmp_path / "d.toml")]) == 2
    assert "broken.c3d" in capsys.readouterr().err
    assert not (tmp_path / "d.toml").exists()
    assert main(["markers", "draft", str(tmp_path / "absent.c3d")]) == 2
    assert "absent.c3d: no such file" in capsys.readouterr().err


# --- the file ---------------------------------------------------------------------------------

def test_toml_round_trip(tmp_path: Path) -> None:
    case = make_synthetic_trial(1)
    names = [n if n != "RTOE" else "R.TOE" for n in case.trial.names]  # a key to quote
    trial = MarkerTrial(tuple(names), case.trial.positions_m, 120.0, "synthetic")
    draft = draft_marker_set(trial, name="lab")
    path = tmp_path / "lab.toml"
    path.write_text(format_draft(draft))
    assert load_marker_set(path) == draft.marker_set()
    assert load_marker_set(path)["R.TOE"].segment == "r_foot"
    text = path.read_text()
    assert all(f"# {m.confidence:.2f}" in text or "REVIEW" in text for m in draft.markers)


def test_cli_writes_a_set_and_prints_without_out(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    case = make_synthetic_trial(2)
    from mocap.io.trc import write_trc

    trc = tmp_path / "lab.trc"
    write_trc(trc, case.trial)
    out = tmp_path / "sets" / "lab.toml"
    out.parent.mkdir()
    assert main(["markers", "draft", str(trc), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert sorted(p.name for p in out.parent.iterdir()) == ["lab.toml"]  # nothing half-written
    drafted = load_marker_set(out)
    assert drafted.name == "lab_draft"
    assert main(["markers", "draft", str(trc)]) == 0
    printed = tomllib.loads(capsys.readouterr().out)
    assert printed["markers"] == tomllib.loads(out.read_text())["markers"]


def test_static_only_markers_join_their_neighbour() -> None:
    case = make_synthetic_trial(0, gap_fraction=0.0)
    motion = case.trial.select([n for n in case.trial.names if n != "LFIN"])
    static = case.trial.frames(0, 20)
    draft = draft_marker_set(motion, static)
    lfin = next(m for m in draft.markers if m.name == "LFIN")
    assert lfin.review and lfin.segment.startswith("l_")


# --- names ------------------------------------------------------------------------------------

def test_name_sides() -> None:
    assert [name_side(n) for n in ("LASI", "RASI", "L_IAS", "R.TO", "LeftHip", "Knee_L",
                                   "knee.r", "C7", "STRN", "SACRUM", "M07")] == \
        ["l", "r", "l", "r", "l", "l", "r", "", "", "", ""]
    assert common_prefix(["LRFHD", "LLFHD", "LCLAV"]) == "L"
    assert name_sides(["LRFHD", "LLFHD", "LCLAV", "LL_IPS"]) == ["r", "l", "", "l"]


def test_short_slice_forearm_marker_beyond_the_elbow(shared_data: Path) -> None:
    """HDM05 mm [240:480]: the left arm's FRM lies 58 mm from the fitted elbow centre, as near
    as its ELB (41 mm), but 90 mm beyond it along the forearm: it is the forearm's (it went to
    the upper arm: 92.7 %)."""
    agreement, drafted = _slice_segments(shared_data / HDM, 240)
    assert drafted["LELB"] == "l_upperarm"
    assert drafted["LFRM"] == "l_forearm"
    assert agreement >= AGREEMENT_MIN


@pytest.mark.parametrize("start", [4080, 4320])
def test_short_slice_hands_held_in_front(shared_data: Path, start: int) -> None:
    """HDM05 bd [4080:4320] and [4320:4560]: no limb pair moves, the hands are held in front of
    the trunk with the elbows bent; the still body's geometry drafts the arms. A wrist nearer
    the shoulder than the elbow's marker, off the line from the shoulder to it, is beyond the
    elbow; the arm's farthest marker from the elbow's (FIN, 60-100 mm past the wrists) is the
    hand's, under the template's hand cut; arm markers within the shoulders' width, below the
    shoulder joint, are the arm's, not the clavicle's or the thorax's (92.7 % and 85.4 %)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, start)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}FIN"] == f"{s}_hand", side
        assert drafted[f"{side}WRA"] == f"{s}_forearm", side
        assert drafted[f"{side}ELB"] == f"{s}_upperarm", side
    assert agreement >= AGREEMENT_MIN


def test_short_slice_crouch_keeps_its_hips(shared_data: Path) -> None:
    """HDM05 bd [4800:5040]: a crouch tilts the pelvis, the hips fit 22 cm off each other's
    mirror images, but the right thigh keeps its distances to its fitted hip (5 mm) far
    better than to the left one's mirror image (181 mm): the fitted hip stays, and the leg's
    bones with it (90.2 % when the mirror image replaced it; the left leg's LSHN and LANK are
    still wrong, its thigh clustered with the pelvis)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 4800)
    assert [drafted[m] for m in ("RTHI", "RSHN", "RANK")] == ["r_thigh", "r_shank", "r_shank"]
    assert agreement >= AGREEMENT_MIN


@pytest.mark.parametrize("start", [2160, 2640, 2880])
def test_short_slice_crouch_knee_on_the_femur(shared_data: Path, start: int) -> None:
    """HDM05 mm [2160:2400], [2640:2880], [2880:3120]: crouching, the folded legs' reach puts
    the knee markers among the shin's; their distances to the hip stay constant (a point of
    the femur) while the shin's change with the knee: they are the thighs' (all four went to
    the shanks but one)."""
    agreement, drafted = _slice_segments(shared_data / HDM, start)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}KNE"] == f"{s}_thigh", side
        assert drafted[f"{side}SHN"] == f"{s}_shank", side
    assert agreement >= AGREEMENT_MIN


@pytest.mark.parametrize("start", [2640, 2880])
def test_short_slice_deep_crouch_heels_and_shoulders(shared_data: Path, start: int) -> None:
    """HDM05 mm [2640:2880] and [2880:3120]: a deep crouch on the toes, the hips below the
    template's knee and the heels raised to the ankles' height, still against the shanks:
    in the folded leg's foot zone the marker nearest the shin is the ankle's and the heel the
    foot's, rigid with the shank or not; the hips' left axis lies 47-58 deg off the thorax's,
    whose own midline then places the shoulders: each side's acromion the clavicle's, a back
    marker clustered with the other shoulder the thorax's (85.4 % and 87.8 % before)."""
    agreement, drafted = _slice_segments(shared_data / HDM, start)
    for side in "LR":
        s = side.lower()
        assert drafted[f"{side}HEE"] == f"{s}_foot", side
        assert drafted[f"{side}ANK"] == f"{s}_shank", side
        assert drafted[f"{side}SHO"] == f"{s}_clavicle", side
    assert drafted["RBAC"] == "thorax"
    assert agreement >= AGREEMENT_MIN


def test_short_slice_rising_ankle_above_the_foot_zone(shared_data: Path) -> None:
    """HDM05 mm [3120:3360]: rising from a crouch, drafted from the still body's geometry; the
    right ankle marker stands 8 mm above the foot zone, the heel is the zone's highest: the
    ankle's is the marker just above the zone and the heel the foot's (92.7 % when the heel
    went to the shank; the right thigh marker is still the pelvis's, the knee's left out)."""
    agreement, drafted = _slice_segments(shared_data / HDM, 3120)
    assert drafted["RHEE"] == "r_foot"
    assert drafted["RANK"] == "r_shank"
    assert drafted["LHEE"] == "l_foot"
    assert drafted["LANK"] == "l_shank"
    assert agreement >= AGREEMENT_MIN


def test_short_slice_bowed_head(shared_data: Path) -> None:
    """HDM05 bd [1920:2160]: only the arms move; the still body's geometry drafts the trunk.
    The head is bowed: RBHD lies 1 mm under the template's neck cut, on the midline, 121 mm
    above C7: the head's, not the thorax's (92.7 % when it went to the thorax)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 1920)
    assert [drafted[m] for m in ("RBHD", "LBHD", "RFHD", "LFHD")] == ["head"] * 4
    assert [drafted[m] for m in ("C7", "CLAV")] == ["thorax"] * 2
    assert agreement >= AGREEMENT_MIN


def test_short_slice_trunk_turned_from_the_legs(shared_data: Path) -> None:
    """HDM05 bd [2400:2640]: a still body (only the left forearm moves) whose trunk is turned
    25-33 deg about the vertical from the legs' midplane: by that midplane C7 and T10 lay 85
    and 122 mm to the left (C7 taken for the left acromion) and the right arm hanging by the
    body among the pelvis's markers (75.6 %); by the trunk's own midplane, through its midline
    markers, the thorax, the shoulders and the hanging arm are found."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 2400)
    assert [drafted[m] for m in ("C7", "T10", "CLAV", "STRN")] == ["thorax"] * 4
    assert [drafted[m] for m in ("LSHO", "RSHO")] == ["l_clavicle", "r_clavicle"]
    assert [drafted[m] for m in ("RUPA", "RELB", "RFRM")] == ["r_upperarm"] * 2 + ["r_forearm"]
    assert agreement >= AGREEMENT_MIN


def test_short_slice_hand_hanging_by_the_thigh(shared_data: Path) -> None:
    """HDM05 bd [2640:2880]: the right arm hangs by the body, its wrist and hand beside the
    pelvis and the thigh (RWRB and RFIN below the template's pelvis/thigh cut): below the
    arm's lowest marker found and farther out than the thigh's markers, they are the arm's,
    the thigh marker stays the thigh's (90.2 % when they went to the pelvis and the thigh)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 2640)
    assert [drafted[m] for m in ("RWRA", "RWRB", "RFIN")] == ["r_forearm"] * 2 + ["r_hand"]
    assert [drafted[m] for m in ("RTHI", "LTHI")] == ["r_thigh", "l_thigh"]
    assert agreement >= AGREEMENT_MIN


def test_short_slice_arm_rooted_at_the_scapula(shared_data: Path) -> None:
    """HDM05 bd [4560:4800]: the right arm hangs from a cluster of RBAC and RSHO, its hand
    bent back (RFIN, alone in the tree's last cluster, nearer the shoulder than the wrist):
    the folded arm ends at its chain's end, its bones by the shares of the way to it, and with
    RBAC the thorax's the shoulder marker of that cluster is the acromion (90.2 % when RSHO
    went to the upper arm, RELB to the forearm and RWRB to the hand)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 4560)
    assert [drafted[m] for m in ("RBAC", "RSHO", "RELB")] == ["thorax", "r_clavicle",
                                                              "r_upperarm"]
    assert [drafted[m] for m in ("RWRA", "RWRB", "RFIN")] == ["r_forearm"] * 2 + ["r_hand"]
    assert agreement >= AGREEMENT_MIN


def test_short_slice_head_off_an_arm_chain(shared_data: Path) -> None:
    """CMU 85_02 [480:720]: the tree hangs C7 and the head's four markers off the cluster of
    CLAV, T10 and LSHO the left arm hangs from, beside the arm's chain to its hand: that side
    branch is the head (and C7 the thorax's), not the upper arm; the arm's hand, bent back,
    ends the chain (80.5 % when the head went to the upper arm and the thorax)."""
    agreement, drafted = _slice_segments(shared_data / "cmu_mocap/85_02.c3d", 480)
    assert [drafted[m] for m in ("RBHD", "LBHD", "RFHD", "LFHD")] == ["head"] * 4
    assert drafted["C7"] == "thorax"
    assert [drafted[m] for m in ("LELB", "LWRB", "LFIN")] == ["l_upperarm", "l_forearm",
                                                              "l_hand"]
    assert agreement >= AGREEMENT_MIN


def test_trunk_midline_front_and_back() -> None:
    """The trunk's midplane (`_body.trunk_coordinates`): C7 and T10 behind, CLAV and STRN
    ahead on one vertical plane turned 30 deg from the legs' forward are its midline, and the
    markers then lie by it (the midline on it, the shoulders 0.19 m to each side); four points
    bunched within 1 cm on a line through two others are no midline (they give it no
    direction)."""
    from mocap.draft._body import midline, trunk_coordinates

    turn = np.radians(30.0)
    along = np.array([np.sin(turn), np.cos(turn)])  # (lateral, forward) of the midline
    across = np.array([along[1], -along[0]])
    places = [a * along for a in (-0.09, -0.13, 0.07, 0.11)] + [0.19 * across, -0.19 * across]
    heights = (1.44, 1.30, 1.39, 1.26, 1.42, 1.42)
    med = np.array([[x, y, h] for (x, y), h in zip(places, heights, strict=True)])
    out = trunk_coordinates(med, 1.0)
    assert np.allclose(out[:4, 0], 0.0, atol=1e-9)
    assert np.allclose(out[4:, 0], [0.19, -0.19], atol=1e-9)
    bunched = np.array([[0.0, 0.0], [0.002, 0.004], [-0.002, 0.002], [0.0, 0.006],
                        [0.015, -0.1], [0.015, 0.1]])
    assert midline(bunched) is None


def test_short_slice_hands_overhead_are_no_head(shared_data: Path) -> None:
    """HDM05 bd [5280:5520]: legs and arms found, the hands raised over the head by the
    midline, where the upright body's geometry puts the head; the tree put them on the hands
    and forearms, so they do not count against the tree's head (56.1 % when the geometry
    drafted the body: its head the two hand markers, the head's the thorax's)."""
    agreement, drafted = _slice_segments(shared_data / HDM_BD, 5280)
    assert [drafted[m] for m in ("RBHD", "LBHD", "RFHD", "LFHD")] == ["head"] * 4
    assert agreement >= AGREEMENT_MIN


# The share of numediart 03_rolling's markers the draft puts on the hand-written set's segment
# (examples/markers/numediart.markers.toml, used only to score): main drafted 12 of 68
# (17.6 %: an acromion left out as a ghost, a knee and a toe marker seen only while the body
# held still clustered with an upper arm and the pelvis, the tree's limbs lost), this 54 of
# 68 (79 %: the trochanters ride with the pelvis in this trial, the knee and ankle markers
# tie between their bones, the sternum and T10 lie nearer the pelvis, two markers seen only
# while still are left out).
ROLLING_AGREEMENT_MIN = 0.75
ROLLING = "numediart/03_rolling.c3d"


def test_rolling_on_the_floor(shared_data: Path) -> None:
    """numediart 03_rolling (a person rolling on the floor, never upright): the markers seen
    only while the body held still are left out (rigid with every marker, they joined an arm
    to a knee), the acromia that ride the shrugging shoulders stay (not ghosts) and are the
    clavicles' (by the folded arms' unfolded reach), and the folded arms' elbows go to the
    upper arms."""
    path = shared_data / ROLLING
    if not path.is_file():
        pytest.skip(f"{path} is absent (numediart's rolling capture is not in this data folder)")
    hand = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "markers" /
                          "numediart.markers.toml").read_text())["markers"]
    draft = draft_marker_set(read_trial(path))
    drafted = {m.name: m.segment for m in draft.markers}
    left_out = {m.name: m.reason for m in draft.left_out}
    agree = sum(drafted.get(n) == seg for n, seg in hand.items()) / len(hand)
    assert agree >= ROLLING_AGREEMENT_MIN, (agree, drafted)
    assert {"LR_FME", "LR_FM5"} <= set(left_out)
    assert all("held still" in left_out[n] for n in ("LR_FME", "LR_FM5"))
    assert "LRAC" in drafted and "LLAC" in drafted
    assert [drafted[n] for n in ("LCLAV", "LCV7")] == ["thorax"] * 2
    for side in "LR":
        s = side.lower()
        assert drafted[f"L{side}_HLE"] == f"{s}_upperarm"
        assert drafted[f"L{side}AC"] == f"{s}_clavicle"
        assert [drafted[f"L{side}_{m}"] for m in ("IAS", "IPS")] == ["pelvis"] * 2
        assert {drafted[f"L{side}_{m}"] for m in ("TH1", "TH2", "TH3", "TH4")} == {f"{s}_thigh"}

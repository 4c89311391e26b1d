"""The skeleton type and the built-in human template: names, symmetry, lengths, scaling, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mocap
from mocap import JointType, Landmark, Segment, Skeleton
from mocap.skeleton import TEMPLATE_HEIGHT_M, TEMPLATE_MASS_KG

# Template numbers are exact decimals scaled once: only float64 round-off separates the sides.
ATOL_M = 1e-12

TEMPLATE_SEGMENTS = {
    "pelvis", "lumbar", "thorax", "neck", "head",
    *(f"{side}_{part}" for side in "lr"
      for part in ("clavicle", "upperarm", "forearm", "hand", "thigh", "shank", "foot", "toes")),
}
# Markers on the mid-line, and RBAC (the one asymmetric marker of the CMU set, which tells
# left from right on the back).
UNPAIRED_MARKERS = {"C7", "T10", "CLAV", "STRN", "RBAC"}


def _mirror(name: str) -> str:
    if name.startswith("l_"):
        return "r_" + name[2:]
    if name.startswith("r_"):
        return "l_" + name[2:]
    if name[:1] in "LR" and name[1:2].isupper():
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return name


FLIP_Y = np.array([1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def template() -> Skeleton:
    return mocap.human_template()


def test_template_segments(template: Skeleton) -> None:
    assert len(template.segments) == 21
    assert set(template.segment_names) == TEMPLATE_SEGMENTS
    assert template.root.name == "pelvis"
    assert template.root.joint is JointType.FREE
    assert all(s.joint is JointType.BALL for s in template.segments[1:])
    parents = template.parent_indices()
    assert parents[0] == -1 and np.all(parents[1:] < np.arange(1, 21))
    assert template.segment("l_shank").parent == "l_thigh"
    assert template.children("thorax") == ("neck", "l_clavicle", "r_clavicle")


def test_template_height_and_mass(template: Skeleton) -> None:
    assert template.height_m() == pytest.approx(TEMPLATE_HEIGHT_M, abs=ATOL_M)
    assert template.total_mass_kg() == pytest.approx(TEMPLATE_MASS_KG, rel=1e-12)
    tall = mocap.human_template(height_m=1.9, mass_kg=90.0)
    assert tall.height_m() == pytest.approx(1.9, abs=ATOL_M)
    assert tall.total_mass_kg() == pytest.approx(90.0, rel=1e-12)
    with pytest.raises(mocap.SkeletonError, match="height_m"):
        mocap.human_template(height_m=0.0)


def test_template_faces_x_with_left_towards_y(template: Skeleton) -> None:
    rest = template.rest_positions_m()
    assert rest[template.index("l_hand"), 1] > 0.5 > -0.5 > rest[template.index("r_hand"), 1]
    assert rest[template.index("l_toes"), 0] > rest[template.index("l_foot"), 0]
    assert rest[template.index("head"), 2] > rest[template.index("pelvis"), 2]
    # The lowest capsule point stands on z = 0.
    lowest = min((rest[j] + s.capsule_ends_m)[:, 2].min() - s.radius_m
                 for j, s in enumerate(template.segments))
    assert lowest == pytest.approx(0.0, abs=ATOL_M)


def test_left_right_symmetry_of_segments(template: Skeleton) -> None:
    for seg in template.segments:
        other = template.segment(_mirror(seg.name))
        assert other.parent == (None if seg.parent is None else _mirror(seg.parent))
        np.testing.assert_allclose(other.offset_m, seg.offset_m * FLIP_Y, rtol=0, atol=ATOL_M)
        np.testing.assert_allclose(other.end_m, seg.end_m * FLIP_Y, rtol=0, atol=ATOL_M)
        # A capsule is an unordered pair of ends (the pelvis mirrors onto itself, swapped).
        mirrored = seg.capsule_ends_m * FLIP_Y
        if np.abs(other.capsule_ends_m - mirrored).max() > ATOL_M:
            mirrored = mirrored[::-1]
        np.testing.assert_allclose(other.capsule_ends_m, mirrored, rtol=0, atol=ATOL_M)
        assert other.radius_m == seg.radius_m
        assert other.mass_kg == seg.mass_kg
    rest = template.rest_positions_m()
    for j, name in enumerate(template.segment_names):
        np.testing.assert_allclose(rest[template.index(_mirror(name))], rest[j] * FLIP_Y,
                                   rtol=0, atol=ATOL_M)


def test_left_right_symmetry_of_landmarks(template: Skeleton) -> None:
    paired = [lm for lm in template.landmarks if lm.marker not in UNPAIRED_MARKERS]
    assert len(paired) == 36
    for lm in paired:
        other = template.landmark(_mirror(lm.marker))
        assert other.segment == _mirror(lm.segment)
        np.testing.assert_allclose(other.offset_m, lm.offset_m * FLIP_Y, rtol=0, atol=ATOL_M)
    rest = template.rest_landmarks_m()
    for marker in UNPAIRED_MARKERS - {"RBAC"}:
        assert rest[template.landmark_names.index(marker), 1] == pytest.approx(0.0, abs=ATOL_M)
    assert rest[template.landmark_names.index("RBAC"), 1] < 0.0  # right is -Y


def test_bone_lengths(template: Skeleton) -> None:
    lengths = template.bone_lengths_m()
    assert set(lengths) == TEMPLATE_SEGMENTS
    assert lengths["l_thigh"] == pytest.approx(0.43, abs=ATOL_M)
    assert lengths["l_foot"] == pytest.approx(np.hypot(0.14, 0.06), abs=ATOL_M)
    assert lengths["l_thigh"] == lengths["r_thigh"]
    # A bone's far end is its main child's joint (the thigh ends at the knee).
    rest = template.rest_positions_m()
    for child, parent in (("l_shank", "l_thigh"), ("l_forearm", "l_upperarm"),
                          ("lumbar", "pelvis"), ("head", "neck")):
        assert lengths[parent] == pytest.approx(
            np.linalg.norm(rest[template.index(child)] - rest[template.index(parent)]),
            abs=ATOL_M)


def test_uniform_scale_doubles_everything(template: Skeleton) -> None:
    big = template.scaled(2.0, name="big")
    assert big.name == "big"
    rest, big_rest = template.rest_positions_m(), big.rest_positions_m()
    root = rest[0]
    # Relative to the root every rest joint doubles (the root's own offset doubles too).
    np.testing.assert_allclose(big_rest - big_rest[0], 2.0 * (rest - root), rtol=0, atol=ATOL_M)
    np.testing.assert_allclose(big_rest[0], 2.0 * root, rtol=0, atol=ATOL_M)
    np.testing.assert_allclose(big.rest_landmarks_m() - big_rest[0],
                               2.0 * (template.rest_landmarks_m() - root), rtol=0, atol=ATOL_M)
    for name, length in template.bone_lengths_m().items():
        assert big.bone_lengths_m()[name] == pytest.approx(2.0 * length, abs=ATOL_M)
    assert big.height_m() == pytest.approx(2.0 * template.height_m(), abs=ATOL_M)
    assert big.total_mass_kg() == pytest.approx(8.0 * TEMPLATE_MASS_KG, rel=1e-12)


def test_non_uniform_scale_changes_only_that_segment(template: Skeleton) -> None:
    k = 1.3
    scaled = template.scaled({"l_thigh": k})
    lengths, new_lengths = template.bone_lengths_m(), scaled.bone_lengths_m()
    for name in template.segment_names:
        want = k * lengths[name] if name == "l_thigh" else lengths[name]
        assert new_lengths[name] == pytest.approx(want, abs=ATOL_M), name
    rest, new_rest = template.rest_positions_m(), scaled.rest_positions_m()
    below = {"l_shank", "l_foot", "l_toes"}
    knee_shift = (k - 1.0) * template.segment("l_shank").offset_m
    for j, name in enumerate(template.segment_names):
        shift = knee_shift if name in below else np.zeros(3)
        np.testing.assert_allclose(new_rest[j], rest[j] + shift, rtol=0, atol=ATOL_M)
    for i, lm in enumerate(template.landmarks):
        new = scaled.rest_landmarks_m()[i]
        if lm.segment == "l_thigh":
            np.testing.assert_allclose(scaled.landmark(lm.marker).offset_m, k * lm.offset_m,
                                       rtol=0, atol=ATOL_M)
        elif lm.segment in below:
            np.testing.assert_allclose(new, template.rest_landmarks_m()[i] + knee_shift,
                                       rtol=0, atol=ATOL_M)
        else:
            np.testing.assert_allclose(new, template.rest_landmarks_m()[i], rtol=0, atol=ATOL_M)
    thigh, old_thigh = scaled.segment("l_thigh"), template.segment("l_thigh")
    assert thigh.mass_kg is not None and old_thigh.mass_kg is not None
    assert thigh.mass_kg == pytest.approx(k**3 * old_thigh.mass_kg)
    assert thigh.radius_m == pytest.approx(k * template.segment("l_thigh").radius_m)


def test_bad_scales_are_refused(template: Skeleton) -> None:
    with pytest.raises(mocap.SkeletonError, match=r"unknown segments \['tail'\]"):
        template.scaled({"tail": 2.0})
    with pytest.raises(mocap.SkeletonError, match="'head': -1.0"):
        template.scaled({"head": -1.0})


# --- validation ---------------------------------------------------------------------------

def _seg(name: str, parent: str | None, **kw: object) -> Segment:
    joint = JointType.FREE if parent is None else JointType.BALL
    return Segment(name, parent, np.zeros(3), np.array([0.0, 0.0, 0.1]), joint, **kw)  # type: ignore[arg-type]


def test_parent_after_child_names_the_culprit() -> None:
    with pytest.raises(mocap.SkeletonError, match=r"'shin' has parent 'thigh'.*earlier: root"):
        Skeleton("s", (_seg("root", None), _seg("shin", "thigh"), _seg("thigh", "root")))


def test_duplicate_segment_names_the_culprit() -> None:
    with pytest.raises(mocap.SkeletonError, match="duplicate segment 'arm'"):
        Skeleton("s", (_seg("root", None), _seg("arm", "root"), _seg("arm", "root")))


def test_landmark_on_a_missing_segment_names_the_culprit() -> None:
    with pytest.raises(mocap.SkeletonError, match="landmark 'LKNE' is on segment 'knee'.*root"):
        Skeleton("s", (_seg("root", None),), (Landmark("LKNE", "knee", np.zeros(3)),))


def test_duplicate_landmarks_name_the_culprit() -> None:
    lms = (Landmark("A", "root", np.zeros(3)), Landmark("A", "root", np.ones(3)))
    with pytest.raises(mocap.SkeletonError, match=r"duplicate landmarks \['A'\]"):
        Skeleton("s", (_seg("root", None),), lms)


def test_root_must_come_first_and_be_free() -> None:
    with pytest.raises(mocap.SkeletonError, match="first segment"):
        Skeleton("s", (_seg("a", "root"), _seg("root", None)))
    with pytest.raises(mocap.SkeletonError, match="'child'.*free joint"):
        Segment("child", "root", np.zeros(3), np.zeros(3), JointType.FREE)
    with pytest.raises(mocap.SkeletonError, match="'root'.*free joint"):
        Segment("root", None, np.zeros(3), np.zeros(3), JointType.BALL)
    with pytest.raises(mocap.SkeletonError, match="no segments"):
        Skeleton("s", ())


@pytest.mark.parametrize(("kw", "match"), [
    ({"offset_m": [0.0, 1.0]}, "'knee' offset_m"),
    ({"end_m": [0.0, np.nan, 0.0]}, "'knee' end_m"),
    ({"axis": [0.0, 0.0, 0.0]}, "'knee'.*axis must be non-zero"),
    ({"range_rad": (1.0, -1.0)}, "'knee'.*lo < hi"),
    ({"radius_m": 0.0}, "'knee'.*radius_m"),
    ({"mass_kg": -2.0}, "'knee'.*mass_kg"),
    ({"capsule_m": np.zeros((3, 3))}, "'knee'.*capsule_m"),
    ({"joint": "slider"}, "'knee'.*joint must be one of"),
])
def test_bad_segment_fields_name_the_segment(kw: dict, match: str) -> None:
    fields = {"name": "knee", "parent": "thigh", "offset_m": np.zeros(3),
              "end_m": np.array([0.0, 0.0, -0.4]), "joint": JointType.HINGE, **kw}
    with pytest.raises(mocap.SkeletonError, match=match):
        Segment(**fields)


def test_segment_fields_are_normalised_and_read_only() -> None:
    # Lists and the joint's string value are accepted and converted (hence the ignore).
    seg = Segment("knee", "thigh", [0, 0, -0.4], [0, 0, -0.4], "hinge",  # type: ignore[arg-type]
                  axis=[0, 2.0, 0], range_rad=(-2, 0))  # type: ignore[arg-type]
    assert seg.joint is JointType.HINGE
    np.testing.assert_array_equal(seg.axis, [0.0, 1.0, 0.0])
    assert seg.range_rad == (-2.0, 0.0)
    assert not seg.offset_m.flags.writeable and not seg.axis.flags.writeable
    np.testing.assert_array_equal(seg.capsule_ends_m, [[0, 0, 0], [0, 0, -0.4]])
    assert seg == dataclasses.replace(seg)
    assert seg != dataclasses.replace(seg, end_m=np.array([0, 0, -0.5]))


def test_lookups_list_the_valid_names(template: Skeleton) -> None:
    with pytest.raises(mocap.SkeletonError, match="no segment 'tail'.*head"):
        template.index("tail")
    with pytest.raises(mocap.SkeletonError, match="no landmark 'XXX'.*LFHD"):
        template.landmark("XXX")

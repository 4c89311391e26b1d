"""BVH write/read: round trips, a from-the-spec reference FK, foreign channel orders, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap import (
    ConfigError,
    FileFormatError,
    JointType,
    Motion,
    Segment,
    Skeleton,
    forward_kinematics,
    human_template,
)
from mocap.io.bvh import BVH_FROM_WORLD, LENGTH_UNITS_M, read_bvh, write_bvh
from mocap.units import matrix_to_quat, quat_normalize, quat_to_matrix

# Written with 6 decimals: 1e-8 m per length in cm and ~2e-8 rad per angle, summed over a
# ~10-joint chain of ~1 m: well under 1e-6 m.
POSITION_ATOL_M = 1e-6
OFFSET_ATOL_M = 1e-6
# Rotation angle between a written and a read joint rotation [rad]: 6-decimal degrees.
ROTATION_ATOL_RAD = 1e-6
# Re-written text agrees with the first text to its last printed digit (plus round-off).
TEXT_ATOL = 1e-6
# Frame Time is written with 10 significant digits.
RATE_RTOL = 1e-9

DATA = Path(__file__).resolve().parents[1] / "examples" / "data" / "cmu"
Q = BVH_FROM_WORLD


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def random_motion(skeleton: Skeleton, rng: np.random.Generator, n_frames: int = 40) -> Motion:
    """Uniform random rotations at every joint and a root wandering around 1 m."""
    q = quat_normalize(rng.normal(size=(n_frames, len(skeleton.segments), 4)))
    root = rng.normal(size=(n_frames, 3)) * 0.5 + np.array([0.0, 0.0, 1.0])
    return Motion(120.0, skeleton.segment_names, root, q)


def by_name(motion: Motion, names: tuple[str, ...]) -> np.ndarray:
    return np.array([motion.segment_names.index(n) for n in names])


def rotation_angle_rad(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Angle of the rotation qa^-1 qb, ignoring the quaternion sign."""
    dot = np.abs(np.sum(qa * qb, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def motion_table(text: str) -> tuple[str, np.ndarray]:
    head, _, rest = text.partition("MOTION")
    lines = rest.strip().splitlines()
    return head + "\n".join(lines[:2]), np.array([ln.split() for ln in lines[2:]], dtype=float)


# --- round trips ------------------------------------------------------------------------------

def test_round_trip_template_random_motion(tmp_path: Path, rng: np.random.Generator) -> None:
    skeleton = human_template()
    motion = random_motion(skeleton, rng)
    path = tmp_path / "a.bvh"
    write_bvh(path, skeleton, motion)
    skel2, motion2 = read_bvh(path)

    assert set(skel2.segment_names) == set(skeleton.segment_names)
    assert skel2.root.name == "pelvis" and skel2.root.joint is JointType.FREE
    assert all(s.joint is JointType.BALL for s in skel2.segments[1:])
    assert all(s.mass_kg is None for s in skel2.segments) and skel2.landmarks == ()
    # Offsets and bone ends of every non-root segment survive; the root's rest position is
    # not stored (ROOT OFFSET is written as 0, see the module docstring).
    for seg in skeleton.segments[1:]:
        back = skel2.segment(seg.name)
        assert back.parent == seg.parent
        np.testing.assert_allclose(back.offset_m, seg.offset_m, atol=OFFSET_ATOL_M)
        np.testing.assert_allclose(back.end_m, seg.end_m, atol=OFFSET_ATOL_M)
    np.testing.assert_allclose(skel2.segment("pelvis").end_m, skeleton.segment("pelvis").end_m,
                               atol=OFFSET_ATOL_M)
    np.testing.assert_array_equal(skel2.root.offset_m, np.zeros(3))

    assert motion2.rate_hz == pytest.approx(motion.rate_hz, rel=RATE_RTOL)
    idx = by_name(motion2, skeleton.segment_names)
    angle = rotation_angle_rad(motion.joint_rotations, motion2.joint_rotations[:, idx])
    assert angle.max() < ROTATION_ATOL_RAD
    np.testing.assert_allclose(motion2.root_position_m, motion.root_position_m,
                               atol=POSITION_ATOL_M)
    p1 = forward_kinematics(skeleton, motion).positions_m
    p2 = forward_kinematics(skel2, motion2).positions_m[:, idx]
    np.testing.assert_allclose(p2, p1, atol=POSITION_ATOL_M)


def test_text_round_trip_is_identical(tmp_path: Path, rng: np.random.Generator) -> None:
    skeleton = human_template()
    write_bvh(tmp_path / "a.bvh", skeleton, random_motion(skeleton, rng))
    write_bvh(tmp_path / "b.bvh", *read_bvh(tmp_path / "a.bvh"))
    head_a, table_a = motion_table((tmp_path / "a.bvh").read_text())
    head_b, table_b = motion_table((tmp_path / "b.bvh").read_text())
    assert head_a == head_b
    np.testing.assert_allclose(table_b[:, :3], table_a[:, :3], atol=TEXT_ATOL)
    # Angles compared on the circle: 180 and -180 are the same angle.
    wrapped = (table_b[:, 3:] - table_a[:, 3:] + 180.0) % 360.0 - 180.0
    assert np.abs(wrapped).max() < TEXT_ATOL


@pytest.mark.parametrize("units", sorted(LENGTH_UNITS_M))
def test_units_round_trip(tmp_path: Path, rng: np.random.Generator, units: str) -> None:
    skeleton = human_template()
    motion = random_motion(skeleton, rng, n_frames=5)
    write_bvh(tmp_path / "a.bvh", skeleton, motion, units=units)
    skel2, motion2 = read_bvh(tmp_path / "a.bvh", units=units)
    # 6 decimals in the file's unit; metres keep 1e-6 m per number.
    atol = max(POSITION_ATOL_M, 5e-6 * LENGTH_UNITS_M[units] / 0.01)
    np.testing.assert_allclose(skel2.segment("l_shank").offset_m,
                               skeleton.segment("l_shank").offset_m, atol=atol)
    np.testing.assert_allclose(motion2.root_position_m, motion.root_position_m, atol=atol)


def test_reading_with_other_units_scales_lengths(tmp_path: Path) -> None:
    skeleton = human_template()
    write_bvh(tmp_path / "a.bvh", skeleton, Motion.rest(skeleton, 2, 60.0), units="cm")
    skel_m, _ = read_bvh(tmp_path / "a.bvh", units="m")
    np.testing.assert_allclose(skel_m.segment("l_shank").offset_m,
                               100.0 * skeleton.segment("l_shank").offset_m, atol=1e-6)


def test_gimbal_lock_rotations_survive(tmp_path: Path, rng: np.random.Generator) -> None:
    """Middle (X) angle at and near +-90 deg: compare rotations, not angles."""
    skeleton = human_template()
    n_frames, n_joints = 12, len(skeleton.segments)
    middle_deg = np.array([90.0, -90.0, 89.9999, -89.99999, 90.0 - 1e-9, 90.0] * 2)
    outer_deg = rng.uniform(-180.0, 180.0, size=(n_frames, n_joints, 2))
    angles = np.stack([outer_deg[..., 0], np.broadcast_to(middle_deg[:, None],
                                                           (n_frames, n_joints)),
                       outer_deg[..., 1]], axis=-1)
    m_bvh = Rotation.from_euler("ZXY", angles.reshape(-1, 3), degrees=True).as_matrix()
    local = Q.T @ m_bvh.reshape(n_frames, n_joints, 3, 3) @ Q
    motion = Motion(100.0, skeleton.segment_names, rng.normal(size=(n_frames, 3)),
                    matrix_to_quat(local))
    write_bvh(tmp_path / "g.bvh", skeleton, motion)
    skel2, motion2 = read_bvh(tmp_path / "g.bvh")
    idx = by_name(motion2, skeleton.segment_names)
    angle = rotation_angle_rad(motion.joint_rotations, motion2.joint_rotations[:, idx])
    assert angle.max() < ROTATION_ATOL_RAD
    p1 = forward_kinematics(skeleton, motion).positions_m
    p2 = forward_kinematics(skel2, motion2).positions_m[:, idx]
    np.testing.assert_allclose(p2, p1, atol=POSITION_ATOL_M)


def test_cmu_solve_round_trip(tmp_path: Path) -> None:
    """A real skeleton (hinges, a zero-length root, several children) through BVH."""
    from mocap.io.asf_amc import asf_amc_to_skeleton_motion, read_amc, read_asf

    asf = read_asf(DATA / "01.asf")
    skeleton, motion = asf_amc_to_skeleton_motion(asf, read_amc(DATA / "01_01.amc", asf))
    motion = motion.frames(0, 300)
    write_bvh(tmp_path / "cmu.bvh", skeleton, motion)
    skel2, motion2 = read_bvh(tmp_path / "cmu.bvh")
    idx = by_name(motion2, skeleton.segment_names)
    p1 = forward_kinematics(skeleton, motion).positions_m
    p2 = forward_kinematics(skel2, motion2).positions_m[:, idx]
    np.testing.assert_allclose(p2, p1, atol=POSITION_ATOL_M)
    for seg in skeleton.segments[1:]:
        np.testing.assert_allclose(skel2.segment(seg.name).offset_m, seg.offset_m,
                                   atol=OFFSET_ATOL_M)


def test_main_child_written_first_keeps_end(tmp_path: Path) -> None:
    """A bone whose end is its second child's joint keeps that end through the file."""
    segments = (
        Segment("hips", None, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.3]),
                joint=JointType.FREE),
        Segment("leg", "hips", np.array([0.0, 0.1, 0.0]), np.array([0.0, 0.0, -0.9])),
        Segment("spine", "hips", np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.4])),
    )
    skeleton = Skeleton("three", segments)
    write_bvh(tmp_path / "t.bvh", skeleton, Motion.rest(skeleton, 1, 30.0))
    skel2, _ = read_bvh(tmp_path / "t.bvh")
    assert skel2.segment_names == ("hips", "spine", "leg")
    np.testing.assert_allclose(skel2.segment("hips").end_m, (0.0, 0.0, 0.3), atol=1e-9)
    np.testing.assert_allclose(skel2.segment("leg").end_m, (0.0, 0.0, -0.9), atol=1e-9)


def test_zero_frames(tmp_path: Path) -> None:
    skeleton = human_template()
    write_bvh(tmp_path / "z.bvh", skeleton, Motion.rest(skeleton, 0, 30.0))
    skel2, motion2 = read_bvh(tmp_path / "z.bvh")
    assert motion2.n_frames == 0 and len(skel2.segments) == len(skeleton.segments)


# --- an independent reader written from the format description -------------------------------

def reference_bvh_fk(text: str) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Joint world positions (T, J, 3) and End Site positions, in file units and axes.

    From the format description: each joint's transform is its parent's times
    Translate(OFFSET + position channels) times the rotation channels composed in listed
    order (the first outermost), angles in degrees.
    """
    tokens = text.replace("{", " { ").replace("}", " } ").split()
    pos = 0
    joints: list[dict] = []

    def node(parent: int) -> None:
        nonlocal pos
        joint = {"name": tokens[pos], "parent": parent, "channels": [], "end": None}
        pos += 2  # name, "{"
        joints.append(joint)
        me = len(joints) - 1
        while tokens[pos] != "}":
            word = tokens[pos]
            if word == "OFFSET":
                joint["offset"] = np.array(tokens[pos + 1:pos + 4], dtype=float)
                pos += 4
            elif word == "CHANNELS":
                n = int(tokens[pos + 1])
                joint["channels"] = tokens[pos + 2:pos + 2 + n]
                pos += 2 + n
            elif word == "JOINT":
                pos += 1
                node(me)
            elif word == "End":
                joint["end"] = np.array(tokens[pos + 4:pos + 7], dtype=float)
                pos += 8  # End Site { OFFSET x y z }
            else:
                raise AssertionError(f"unexpected token {word}")
        pos += 1

    assert tokens[0] == "HIERARCHY" and tokens[1] == "ROOT"
    pos = 2
    node(-1)
    assert tokens[pos] == "MOTION" and tokens[pos + 1] == "Frames:"
    n_frames = int(tokens[pos + 2])
    assert tokens[pos + 3:pos + 5] == ["Frame", "Time:"]
    data = np.array(tokens[pos + 6:], dtype=float).reshape(n_frames, -1)

    basis = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]),
             "Z": np.array([0.0, 0.0, 1.0])}
    world = np.zeros((n_frames, len(joints), 4, 4))
    column = 0
    for j, joint in enumerate(joints):
        local = np.tile(np.eye(4), (n_frames, 1, 1))
        local[:, :3, 3] = joint["offset"]
        rot = np.tile(np.eye(3), (n_frames, 1, 1))
        for channel in joint["channels"]:
            values = data[:, column]
            column += 1
            if channel.endswith("position"):
                local[:, "XYZ".index(channel[0]), 3] += values
            else:
                rot = rot @ Rotation.from_rotvec(
                    np.radians(values)[:, None] * basis[channel[0]]).as_matrix()
        local[:, :3, :3] = rot
        world[:, j] = local if joint["parent"] < 0 else world[:, joint["parent"]] @ local
    ends = {joint["name"]: world[:, j, :3, :3] @ joint["end"] + world[:, j, :3, 3]
            for j, joint in enumerate(joints) if joint["end"] is not None}
    return [j["name"] for j in joints], world[:, :, :3, 3], ends


def test_matches_reference_fk_from_the_spec(tmp_path: Path, rng: np.random.Generator) -> None:
    skeleton = human_template()
    motion = random_motion(skeleton, rng, n_frames=20)
    write_bvh(tmp_path / "a.bvh", skeleton, motion, units="cm")
    names, positions_cm, ends_cm = reference_bvh_fk((tmp_path / "a.bvh").read_text())
    poses = forward_kinematics(skeleton, motion)
    ours_yup_cm = poses.positions_m @ Q.T / 0.01
    idx = [skeleton.segment_names.index(n) for n in names]
    np.testing.assert_allclose(positions_cm, ours_yup_cm[:, idx], atol=POSITION_ATOL_M / 0.01)
    for name, end_cm in ends_cm.items():
        j = skeleton.index(name)
        tip_m = poses.positions_m[:, j] + poses.rotations[:, j] @ skeleton.segments[j].end_m
        np.testing.assert_allclose(end_cm, tip_m @ Q.T / 0.01, atol=POSITION_ATOL_M / 0.01)
    # Y up: the rest-pose head is above the rest-pose feet in the file's own axes.
    write_bvh(tmp_path / "rest.bvh", skeleton, Motion.rest(skeleton, 1, 30.0))
    names, rest_cm, _ = reference_bvh_fk((tmp_path / "rest.bvh").read_text())
    assert rest_cm[0, names.index("head"), 1] > rest_cm[0, names.index("l_foot"), 1] + 100.0
    # Facing +Z with the left side on +X.
    assert rest_cm[0, names.index("l_toes"), 2] > rest_cm[0, names.index("l_foot"), 2]
    assert rest_cm[0, names.index("l_hand"), 0] > 50.0


def test_axis_mapping_is_a_proper_rotation() -> None:
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=0.0)
    assert np.linalg.det(Q) == pytest.approx(1.0)
    np.testing.assert_array_equal(Q @ np.array([1.0, 2.0, 3.0]), [2.0, 3.0, 1.0])


# --- files from other tools -------------------------------------------------------------------

FOREIGN = """\
HIERARCHY
ROOT Hips
{{
\tOFFSET 1.0 2.0 3.0
\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\tJOINT Chest
\t{{
\t\tOFFSET 0.0 10.0 0.0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tJOINT Neck
\t\t{{
\t\t\tOFFSET 0.0 20.0 1.0
\t\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\t\tEnd Site
\t\t\t{{
\t\t\t\tOFFSET 0.0 8.0 0.0
\t\t\t}}
\t\t}}
\t}}
\tJOINT LeftLeg
\t{{
\t\tOFFSET 9.0 -5.0 0.0
\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{{
\t\t\tOFFSET 0.0 -40.0 0.0
\t\t}}
\t}}
}}
MOTION
Frames: {n}
Frame Time: 0.04
{rows}
"""


def foreign_file(path: Path, angles: np.ndarray, root: np.ndarray, leg_xyz: np.ndarray) -> None:
    rows = []
    for t in range(angles.shape[0]):
        values = [*root[t], *angles[t, 0], *angles[t, 1], *angles[t, 2], *leg_xyz[t],
                  *angles[t, 3]]
        rows.append(" ".join(f"{v:.9f}" for v in values))
    path.write_text(FOREIGN.format(n=len(rows), rows="\n".join(rows)).replace("\n", "\r\n"))


def test_reads_any_channel_order(tmp_path: Path, rng: np.random.Generator) -> None:
    n_frames = 10
    angles = rng.uniform(-170.0, 170.0, size=(n_frames, 4, 3))
    root = rng.normal(size=(n_frames, 3)) * 50.0
    leg = np.tile([9.0, -5.0, 0.0], (n_frames, 1))
    foreign_file(tmp_path / "f.bvh", angles, root, leg)
    skeleton, motion = read_bvh(tmp_path / "f.bvh", units="cm")
    assert skeleton.segment_names == ("Hips", "Chest", "Neck", "LeftLeg")
    assert motion.rate_hz == pytest.approx(25.0)
    # Intrinsic sequences in scipy (upper case): "YXZ" is M = Ry @ Rx @ Rz.
    orders = ("YXZ", "XYZ", "ZYX", "ZXY")
    for j, order in enumerate(orders):
        m_bvh = Rotation.from_euler(order, angles[:, j], degrees=True).as_matrix()
        np.testing.assert_allclose(quat_to_matrix(motion.joint_rotations[:, j]),
                                   Q.T @ m_bvh @ Q, atol=1e-12)
    # Root channels are its world position (ROOT OFFSET is the rest position).
    np.testing.assert_allclose(motion.root_position_m, root @ Q * 0.01, atol=1e-12)
    np.testing.assert_allclose(skeleton.root.offset_m, Q.T @ [1.0, 2.0, 3.0] * 0.01)
    np.testing.assert_allclose(skeleton.segment("Neck").end_m, Q.T @ [0.0, 8.0, 0.0] * 0.01)
    np.testing.assert_allclose(skeleton.segment("Chest").end_m, Q.T @ [0.0, 20.0, 1.0] * 0.01)
    np.testing.assert_allclose(skeleton.segment("Hips").end_m, Q.T @ [0.0, 10.0, 0.0] * 0.01)


def test_constant_joint_translation_replaces_offset(tmp_path: Path,
                                                    rng: np.random.Generator) -> None:
    angles = rng.uniform(-90.0, 90.0, size=(3, 4, 3))
    leg = np.tile([8.0, -6.0, 0.5], (3, 1))
    foreign_file(tmp_path / "f.bvh", angles, np.zeros((3, 3)), leg)
    skeleton, _ = read_bvh(tmp_path / "f.bvh")
    np.testing.assert_allclose(skeleton.segment("LeftLeg").offset_m, Q.T @ leg[0] * 0.01)


def test_moving_joint_translation_is_rejected(tmp_path: Path, rng: np.random.Generator) -> None:
    angles = rng.uniform(-90.0, 90.0, size=(3, 4, 3))
    leg = np.array([[9.0, -5.0, 0.0], [9.0, -4.0, 0.0], [9.0, -5.0, 0.0]])
    foreign_file(tmp_path / "f.bvh", angles, np.zeros((3, 3)), leg)
    with pytest.raises(FileFormatError, match=r"f\.bvh.*'LeftLeg'.*move"):
        read_bvh(tmp_path / "f.bvh")


def test_composition_order_matters(tmp_path: Path) -> None:
    """Sanity of the reference above: listing Z first is not the same as listing X first."""
    a = Rotation.from_euler("ZXY", [30.0, 40.0, 50.0], degrees=True).as_matrix()
    b = Rotation.from_euler("YXZ", [50.0, 40.0, 30.0], degrees=True).as_matrix()
    assert np.abs(a - b).max() > 0.1
    # And the composition rule is the one from the module docstring: Rz @ Rx @ Ry.
    rz, rx, ry = (Rotation.from_euler(ax, d, degrees=True).as_matrix()
                  for ax, d in (("z", 30.0), ("x", 40.0), ("y", 50.0)))
    np.testing.assert_allclose(a, rz @ rx @ ry, atol=1e-12)


# --- errors -----------------------------------------------------------------------------------

GOOD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 10 0
  }
}
MOTION
Frames: 2
Frame Time: 0.01
0 0 0 0 0 0
1 2 3 4 5 6
"""


@pytest.mark.parametrize(("old", "new", "pattern"), [
    ("HIERARCHY", "HIERARCH", r"line 1: a BVH file starts with HIERARCHY"),
    ("OFFSET 0 10 0", "OFFSET 0 ten 0", r"line 8: End Site OFFSET of 'Hips' must be 3 numbers"),
    ("Zrotation Xrotation", "Zrotation Wrotation", r"line 5: unknown channel 'Wrotation'"),
    ("1 2 3 4 5 6", "1 2 3 4 5", r"line 15: frame 1 has 5 values; the hierarchy has 6"),
    ("1 2 3 4 5 6", "1 2 3 x 5 6", r"line 15: motion values must be numbers; found 'x'"),
    ("Frames: 2", "Frames: 3", r"Frames: says 3 but the file holds 2 frame lines"),
    ("Frame Time: 0.01", "Frame Time: 0", r"line 13: Frame Time: must be a positive"),
    ("  }\n}\nMOTION", "  }\nMOTION", r"file ends where '\}' was expected"),
    ("MOTION\n", "", r"line 11: unexpected 'Frames:' after the ROOT joint"),
    ("OFFSET 0 0 0\n", "", r"joint 'Hips' has no OFFSET"),
])
def test_malformed_files_name_file_and_line(tmp_path: Path, old: str, new: str,
                                            pattern: str) -> None:
    path = tmp_path / "bad.bvh"
    path.write_text(GOOD)
    read_bvh(path)  # the unmodified file is fine
    assert old in GOOD
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(FileFormatError, match=r"bad\.bvh") as info:
        read_bvh(path)
    assert info.match(pattern)


def test_bad_arguments(tmp_path: Path) -> None:
    skeleton = human_template()
    with pytest.raises(ConfigError, match=r"units must be one of cm, in, m, mm; got 'ft'"):
        write_bvh(tmp_path / "a.bvh", skeleton, Motion.rest(skeleton, 1, 30.0), units="ft")
    with pytest.raises(FileFormatError, match=r"cannot read .*missing\.bvh"):
        read_bvh(tmp_path / "missing.bvh")
    spaced = Skeleton("s", (Segment("my root", None, np.array([0.0, 0.0, 1.0]),
                                    np.array([0.0, 0.0, 0.1]), joint=JointType.FREE),))
    with pytest.raises(FileFormatError, match=r"'my root' cannot be written"):
        write_bvh(tmp_path / "s.bvh", spaced, Motion.rest(spaced, 1, 30.0))


def test_motion_must_fit_skeleton(tmp_path: Path) -> None:
    from mocap import MotionError

    skeleton = human_template()
    other = Motion.rest(Skeleton("one", (skeleton.root,)), 2, 30.0)
    with pytest.raises(MotionError):
        write_bvh(tmp_path / "a.bvh", skeleton, other)


"""ASF/AMC reading: file values, an independent ASF FK, the solve against its own C3D markers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap import FileFormatError, JointType, forward_kinematics, hinge_angles_rad
from mocap.io import asf_amc
from mocap.io.asf_amc import (
    ASF_TO_WORLD,
    AmcMotion,
    AsfSkeleton,
    asf_amc_to_skeleton_motion,
    bone_lengths_m,
    read_amc,
    read_asf,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "data" / "cmu"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu_mocap"
needs_shared = pytest.mark.skipif(not (SHARED / "11_01.amc").exists(),
                                  reason="../shared/data/cmu_mocap (CMU subject 11) is absent")

# The converter against an independent implementation of the ASF formula: float64 round-off.
FK_ATOL_M = 1e-9
# File values are parsed exactly (then degrees -> radians).
VALUE_ATOL = 1e-12
# Solve vs skin markers of the same trial (CMU 01_01). Measured here: ankle joint (end of
# ltibia) to LANK median 4.7 cm, max 5.4 cm, std 0.7 mm (the marker is ~4.7 cm lateral to the
# joint and rigidly so); head bone end to the head-marker centroid median 4.3 cm, 99th
# percentile 7.2 cm, max 10.5 cm; root to the waist-marker centroid median 2.4 cm. A wrong axis
# mapping or Euler composition puts the ankle 0.7-5 m away.
ANKLE_MAX_M = 0.06
ANKLE_STD_M = 0.003
HEAD_MEDIAN_M = 0.06
HEAD_P99_M = 0.08
ROOT_MEDIAN_M = 0.04


@pytest.fixture(scope="module")
def cmu01() -> tuple[AsfSkeleton, AmcMotion]:
    asf = read_asf(EXAMPLES / "01.asf")
    return asf, read_amc(EXAMPLES / "01_01.amc", asf)


@pytest.fixture(scope="module")
def markers01() -> tuple[list[str], np.ndarray]:
    """CMU 01_01 markers read with ezc3d directly: (T, M, 3) [m], NaN where occluded."""
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d(str(EXAMPLES / "01_01.c3d"))
    labels = list(c3d["parameters"]["POINT"]["LABELS"]["value"])
    assert c3d["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    points = c3d["data"]["points"][:3].transpose(2, 1, 0) / 1000.0
    residuals = c3d["data"]["meta_points"]["residuals"][0].T
    points[residuals < 0] = np.nan
    return labels, points


# --- the files as written ---------------------------------------------------------------------

def test_read_asf_values(cmu01: tuple[AsfSkeleton, AmcMotion]) -> None:
    asf, _ = cmu01
    assert len(asf.bones) == 30
    assert asf.name == "VICON" and asf.units["length"] == "0.45"
    assert asf.length_unit_m == pytest.approx(0.0254 / 0.45)
    assert asf.root_order == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert asf.root_axis_order == "XYZ"
    femur = asf.bone("lfemur")
    assert femur.parent == "lhipjoint" and femur.dof == ("rx", "ry", "rz")
    np.testing.assert_allclose(femur.direction, [0.34202, -0.939693, 0.0], atol=1e-6)
    assert femur.length == 7.1578
    np.testing.assert_allclose(femur.axis_rad, np.radians([0.0, 0.0, 20.0]), atol=VALUE_ATOL)
    np.testing.assert_allclose(femur.limits_rad,
                               np.radians([(-160, 20), (-70, 70), (-60, 70)]), atol=VALUE_ATOL)
    assert asf.bone("lclavicle").dof == ("ry", "rz")
    assert asf.bone("lhipjoint").dof == () and asf.bone("lhipjoint").limits_rad == ()
    assert asf.bone("lwrist").parent == "lradius"
    # Parents come before children.
    order = ["root", *asf.bone_names]
    assert all(order.index(b.parent) < order.index(b.name) for b in asf.bones)


def test_bone_lengths_subject_01(cmu01: tuple[AsfSkeleton, AmcMotion]) -> None:
    lengths = bone_lengths_m(cmu01[0])
    print({k: round(lengths[k], 4) for k in ("lfemur", "rfemur", "ltibia", "rtibia",
                                                "lhumerus", "rhumerus", "lradius", "lwrist")})
    assert lengths["lfemur"] == pytest.approx(7.1578 / 0.45 * 0.0254)  # 0.4040 m
    assert 0.40 <= lengths["lfemur"] <= 0.45 and 0.40 <= lengths["rfemur"] <= 0.45
    assert 0.38 <= lengths["ltibia"] <= 0.46 and 0.38 <= lengths["rtibia"] <= 0.46
    assert 0.25 <= lengths["lhumerus"] <= 0.33 and 0.25 <= lengths["rhumerus"] <= 0.33


def test_read_amc_values(cmu01: tuple[AsfSkeleton, AmcMotion]) -> None:
    asf, amc = cmu01
    assert amc.n_frames == 2751
    np.testing.assert_array_equal(amc.frame_numbers, np.arange(1, 2752))
    np.testing.assert_allclose(amc.root_position[0], [9.37216, 17.8693, -17.3198], atol=0)
    np.testing.assert_allclose(amc.root_rotation_rad[0],
                               np.radians([-2.01677, -7.59696, -3.23164]), atol=VALUE_ATOL)
    np.testing.assert_allclose(amc.bone_angles_rad["lfemur"][0],
                               np.radians([4.00236, 1.20472, -13.8412]), atol=VALUE_ATOL)
    np.testing.assert_allclose(amc.bone_angles_rad["ltibia"][1], np.radians([20.088]),
                               atol=0.01)
    assert set(amc.bone_angles_rad) == {b.name for b in asf.bones if b.dof}
    assert amc.bone_angles_rad["lclavicle"].shape == (2751, 2)


# --- the converter against an independent ASF forward kinematics -----------------------------

def reference_asf_fk(asf: AsfSkeleton, amc: AmcMotion, frames: np.ndarray
                     ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Bone start and end (T, 3) [m] in the ASF world, straight from the ASF definition:
    C from `axis` (XYZ: Rz Ry Rx), M = Rz Ry Rx of the dof values, L = C M C^-1,
    W_child = W_parent L, end = start + W direction length."""
    def xyz(angles_rad: np.ndarray) -> np.ndarray:
        # scipy's lower-case sequences are extrinsic: "xyz" gives Rz @ Ry @ Rx.
        return Rotation.from_euler("xyz", angles_rad).as_matrix()

    unit = asf.length_unit_m
    world = {"root": xyz(amc.root_rotation_rad[frames])}
    ends = {"root": amc.root_position[frames] * unit}
    out = {}
    for b in asf.bones:
        c = Rotation.from_euler("xyz", b.axis_rad).as_matrix()
        angles = np.zeros((len(frames), 3))
        for k, d in enumerate(b.dof):
            angles[:, "xyz".index(d[1])] = amc.bone_angles_rad[b.name][frames, k]
        world[b.name] = world[b.parent] @ (c @ xyz(angles) @ c.T)
        start = ends[b.parent]
        ends[b.name] = start + world[b.name] @ (b.direction * b.length * unit)
        out[b.name] = (start, ends[b.name])
    return out


def test_converter_matches_reference_fk(cmu01: tuple[AsfSkeleton, AmcMotion]) -> None:
    asf, amc = cmu01
    skeleton, motion = asf_amc_to_skeleton_motion(asf, amc)
    assert skeleton.segment_names == ("root", *asf.bone_names)
    assert motion.rate_hz == 120.0 and motion.n_frames == 2751
    frames = np.arange(0, 2751, 97)
    poses = forward_kinematics(skeleton, motion.frames(0, 2751))
    ref = reference_asf_fk(asf, amc, frames)
    P = ASF_TO_WORLD
    for name, (start, end) in ref.items():
        j = skeleton.index(name)
        ours_end = (poses.positions_m[frames, j]
                    + poses.rotations[frames, j] @ skeleton.segments[j].end_m)
        np.testing.assert_allclose(poses.positions_m[frames, j], start @ P.T, atol=FK_ATOL_M)
        np.testing.assert_allclose(ours_end, end @ P.T, atol=FK_ATOL_M)


def test_hinges_carry_the_amc_angle(cmu01: tuple[AsfSkeleton, AmcMotion]) -> None:
    asf, amc = cmu01
    skeleton, motion = asf_amc_to_skeleton_motion(asf, amc)
    tibia = skeleton.segment("ltibia")
    assert tibia.joint is JointType.HINGE
    assert tibia.range_rad == pytest.approx(tuple(np.radians([-10.0, 170.0])))
    assert skeleton.segment("lfemur").joint is JointType.BALL
    assert skeleton.segment("lhipjoint").joint is JointType.BALL
    assert skeleton.root.joint is JointType.FREE and skeleton.root.name == "root"
    angles = hinge_angles_rad(skeleton, motion)
    for name in ("ltibia", "rtibia", "lradius", "lwrist", "ltoes"):
        np.testing.assert_allclose(angles[name], amc.bone_angles_rad[name][:, 0], atol=1e-9)
    # lwrist is collinear with lradius at rest and twists about that line.
    radius, wrist = skeleton.segment("lradius"), skeleton.segment("lwrist")
    cos = radius.end_m @ wrist.end_m / np.linalg.norm(radius.end_m) / np.linalg.norm(wrist.end_m)
    assert cos == pytest.approx(1.0, abs=1e-9)
    assert abs(wrist.axis @ wrist.end_m) / np.linalg.norm(wrist.end_m) == pytest.approx(1.0)


# --- the solve against the C3D markers of the same trial --------------------------------------

def marker(markers: tuple[list[str], np.ndarray], name: str) -> np.ndarray:
    labels, points = markers
    return points[:, labels.index(name)]


def ankle_to_marker_m(cmu01: tuple[AsfSkeleton, AmcMotion],
                      markers: tuple[list[str], np.ndarray], side: str) -> np.ndarray:
    skeleton, motion = asf_amc_to_skeleton_motion(*cmu01)
    poses = forward_kinematics(skeleton, motion)
    ankle = poses.positions_m[:, skeleton.index(f"{side}foot")]  # the end of ltibia
    d = np.linalg.norm(ankle - marker(markers, f"{side.upper()}ANK"), axis=1)
    return d[np.isfinite(d)]


@pytest.mark.parametrize("side", ["l", "r"])
def test_ankle_follows_ank_marker(cmu01: tuple[AsfSkeleton, AmcMotion],
                                  markers01: tuple[list[str], np.ndarray], side: str) -> None:
    d = ankle_to_marker_m(cmu01, markers01, side)
    print(f"{side} ankle to {side.upper()}ANK: median {np.median(d):.4f} m, "
          f"max {d.max():.4f} m, std {d.std():.5f} m over {d.size} frames")
    assert d.size > 2500
    assert d.max() < ANKLE_MAX_M
    assert d.std() < ANKLE_STD_M


@pytest.mark.parametrize("wrong", ["composition Rx Ry Rz", "axes (x, y, z) -> (z, y, x)"])
def test_wrong_conventions_fail_the_marker_check(
        cmu01: tuple[AsfSkeleton, AmcMotion], markers01: tuple[list[str], np.ndarray],
        monkeypatch: pytest.MonkeyPatch, wrong: str) -> None:
    """The marker check pins the conventions: either change moves the ankle off LANK."""
    if wrong.startswith("composition"):
        monkeypatch.setattr(asf_amc, "_xyz_rotation",
                            lambda a: Rotation.from_euler("XYZ", a).as_matrix())
    else:
        monkeypatch.setattr(asf_amc, "ASF_TO_WORLD",
                            np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))
    assert ankle_to_marker_m(cmu01, markers01, "l").max() > 5 * ANKLE_MAX_M


def test_head_and_root_near_their_markers(cmu01: tuple[AsfSkeleton, AmcMotion],
                                          markers01: tuple[list[str], np.ndarray]) -> None:
    skeleton, motion = asf_amc_to_skeleton_motion(*cmu01)
    poses = forward_kinematics(skeleton, motion)
    j = skeleton.index("head")
    head_end = poses.positions_m[:, j] + poses.rotations[:, j] @ skeleton.segments[j].end_m
    head = np.mean([marker(markers01, n) for n in ("LFHD", "RFHD", "LBHD", "RBHD")], axis=0)
    d_head = np.linalg.norm(head_end - head, axis=1)
    d_head = d_head[np.isfinite(d_head)]
    waist = np.mean([marker(markers01, n) for n in ("LFWT", "RFWT", "LBWT", "RBWT")], axis=0)
    d_root = np.linalg.norm(poses.positions_m[:, 0] - waist, axis=1)
    d_root = d_root[np.isfinite(d_root)]
    print(f"head end to head markers: median {np.median(d_head):.4f} m, "
          f"p99 {np.percentile(d_head, 99):.4f} m; root to waist markers: median "
          f"{np.median(d_root):.4f} m")
    assert d_head.size > 2500 and d_root.size > 2500
    assert np.median(d_head) < HEAD_MEDIAN_M
    assert np.percentile(d_head, 99) < HEAD_P99_M
    assert np.median(d_root) < ROOT_MEDIAN_M


@needs_shared
def test_subject_11() -> None:
    asf = read_asf(SHARED / "11.asf")
    amc = read_amc(SHARED / "11_01.amc", asf)
    assert amc.n_frames == 597 and len(asf.bones) == 30
    lengths = bone_lengths_m(asf)
    assert 0.38 <= lengths["lfemur"] <= 0.46
    assert lengths["lfemur"] == pytest.approx(lengths["rfemur"], rel=0.05)
    skeleton, motion = asf_amc_to_skeleton_motion(asf, amc)
    poses = forward_kinematics(skeleton, motion)
    ref = reference_asf_fk(asf, amc, np.arange(0, 597, 50))
    start, _ = ref["lfoot"]
    np.testing.assert_allclose(poses.positions_m[::50, skeleton.index("lfoot")],
                               start @ ASF_TO_WORLD.T, atol=FK_ATOL_M)
    # Z up, metres: ankles a few cm above the floor at their lowest, the head ~1.5 m up.
    ankle_z = poses.positions_m[:, [skeleton.index("lfoot"), skeleton.index("rfoot")], 2]
    assert 0.02 < ankle_z.min() < 0.15
    assert 1.3 < np.median(poses.positions_m[:, skeleton.index("head"), 2]) < 1.8


# --- text details and errors ------------------------------------------------------------------

MINI_ASF = """\
# a two-bone skeleton
:version 1.10
:name mini
:units
  mass 1.0
  length 1.0
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name thigh
     direction 0 -1 0
     length 10
     axis 0 0 20 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 10
     axis 0 0 20 XYZ
    dof rx
    limits (-10.0 170.0)
  end
:hierarchy
  begin
    root thigh
    thigh shin
  end
"""

MINI_AMC = """\
#!OML:ASF mini.ASF \xe9t\xe9
:FULLY-SPECIFIED
:DEGREES
1
root 0 20 0 0 0 0
thigh 10 0 0
shin 30
2
root 1 20 0 0 90 0
thigh 0 0 0
shin 45
"""


def write_latin1(path: Path, text: str) -> Path:
    path.write_bytes(text.replace("\n", "\r\n").encode("latin-1"))
    return path


def test_crlf_latin1_and_inch_units(tmp_path: Path) -> None:
    asf = read_asf(write_latin1(tmp_path / "mini.asf", MINI_ASF))
    amc = read_amc(write_latin1(tmp_path / "mini.amc", MINI_AMC), asf)
    assert asf.length_unit_m == pytest.approx(0.0254)  # `length 1.0`: inches
    assert amc.n_frames == 2
    np.testing.assert_allclose(amc.bone_angles_rad["shin"][:, 0], np.radians([30.0, 45.0]))
    skeleton, motion = asf_amc_to_skeleton_motion(asf, amc, rate_hz=60.0)
    # ASF (0, 20, 0) inches up is world (0, 0, 20) inches up.
    np.testing.assert_allclose(motion.root_position_m[0], [0.0, 0.0, 20 * 0.0254])
    np.testing.assert_allclose(skeleton.segment("shin").offset_m, [0.0, 0.0, -10 * 0.0254])
    # Frame 2 moves the root 1 inch along ASF x (world y) and turns it 90 deg about ASF y
    # (world z): the thigh still hangs straight down.
    poses = forward_kinematics(skeleton, motion)
    np.testing.assert_allclose(poses.positions_m[1, 2], [0.0, 0.0254, 10 * 0.0254], atol=1e-12)


@pytest.mark.parametrize(("text", "old", "new", "pattern"), [
    ("asf", "length 10\n     axis 0 0 20 XYZ\n    dof rx\n",
     "length ten\n     axis 0 0 20 XYZ\n    dof rx\n", r"line 29: length must be numbers"),
    ("asf", "    thigh shin\n", "    thigh calf\n",
     r"line 37: hierarchy names unknown bone 'calf'"),
    ("asf", "    dof rx\n", "    dof tx\n", r"line 31: dof must list distinct rotations"),
    ("asf", "  end\n:hierarchy", ":hierarchy", r"line 33: bone block not closed"),
    ("asf", "axis 0 0 20 XYZ\n    dof rx\n", "axis 0 0 20 XYW\n    dof rx\n",
     r"line 30: axis order must be a permutation of XYZ"),
    ("asf", "    limits (-10.0 170.0)\n", "    limits (-10.0 170.0) (0 1)\n",
     r"bone 'shin' \(line 25\): 2 limits for 1 dofs"),
    ("amc", "shin 45\n", "shin 45 3\n", r"line 11: bone 'shin' needs 1 values; got 2"),
    ("amc", "shin 45\n", "shim 45\n", r"line 11: unknown bone 'shim'"),
    ("amc", "shin 45\n", "", r"frame 2 \(lines 8-10\): bones differ from the first frame: "
                             r"missing \['shin'\]"),
    ("amc", "thigh 0 0 0\n", "thigh 0 zero 0\n", r"line 10: values must be numbers"),
    ("amc", "1\nroot", "root", r"line 4: data before the first frame number"),
])
def test_malformed_files_name_file_and_line(tmp_path: Path, text: str, old: str, new: str,
                                            pattern: str) -> None:
    asf_text, amc_text = MINI_ASF, MINI_AMC
    source = asf_text if text == "asf" else amc_text
    assert old in source
    if text == "asf":
        asf_text = asf_text.replace(old, new, 1)
    else:
        amc_text = amc_text.replace(old, new, 1)
    asf_path = write_latin1(tmp_path / "m.asf", asf_text)
    amc_path = write_latin1(tmp_path / "m.amc", amc_text)
    with pytest.raises(FileFormatError, match=rf"m\.{text}") as info:
        read_amc(amc_path, read_asf(asf_path))
    assert info.match(pattern)


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(FileFormatError, match=r"cannot read .*nope\.asf"):
        read_asf(tmp_path / "nope.asf")
    (tmp_path / "empty.asf").write_text(":version 1.10\n")
    with pytest.raises(FileFormatError, match=r"empty\.asf: no :bonedata bones"):
        read_asf(tmp_path / "empty.asf")
    asf = read_asf(write_latin1(tmp_path / "mini.asf", MINI_ASF))
    (tmp_path / "empty.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n")
    with pytest.raises(FileFormatError, match=r"empty\.amc: no frames"):
        read_amc(tmp_path / "empty.amc", asf)

"""The MJCF writer: the XML loads in MuJoCo with the skeleton's bodies, joints, sites and masses."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import mocap
from mocap.io.mjcf import (
    DEFAULT_DENSITY_KG_PER_M3,
    FLOOR_GEOM_NAME,
    body_name,
    geom_name,
    joint_name,
    qpos_from_motion,
    site_name,
    skeleton_to_mjcf_xml,
    skeleton_to_mjspec,
    write_mjcf,
)
from mocap.units import quat_to_matrix

# MuJoCo's XML writer prints %g (6 significant digits): a value v comes back within
# 5e-6 * |v|; 1e-5 relative leaves margin for values computed from several rounded numbers.
XML_RTOL = 1e-5
# Lengths through XML: 6 significant digits of values below 2 m.
XML_ATOL_M = 1e-5
# A spec compiled in memory keeps float64 values; masses and positions come back to round-off.
SPEC_ATOL = 1e-12

OBJ = mujoco.mjtObj


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) for i in range(count)]


def _hinge_knee_skeleton(range_rad: tuple[float, float] | None = (-2.5, 0.0)) -> mocap.Skeleton:
    sk = mocap.human_template()
    segments = tuple(
        dataclasses.replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.0, 1.0, 0.0]),
                            range_rad=range_rad)
        if s.name == "l_shank" else s
        for s in sk.segments)
    return sk.with_segments(segments)


@pytest.fixture(scope="module")
def template() -> mocap.Skeleton:
    return mocap.human_template()


def test_xml_loads_with_the_skeletons_counts_and_names(template: mocap.Skeleton) -> None:
    model = mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(template))
    n_seg = len(template.segments)
    assert model.nbody == n_seg + 1  # + world
    assert model.njnt == n_seg
    types = list(model.jnt_type)
    assert types.count(mujoco.mjtJoint.mjJNT_FREE) == 1
    assert types.count(mujoco.mjtJoint.mjJNT_BALL) == n_seg - 1
    assert types.count(mujoco.mjtJoint.mjJNT_HINGE) == 0
    assert model.nq == 7 + 4 * (n_seg - 1)
    assert model.nsite == len(template.landmarks) == 41
    assert model.ngeom == n_seg
    assert sorted(_names(model, OBJ.mjOBJ_BODY, model.nbody)[1:]) == sorted(
        body_name(s) for s in template.segment_names)
    assert sorted(_names(model, OBJ.mjOBJ_JOINT, model.njnt)) == sorted(
        joint_name(s) for s in template.segment_names)
    assert sorted(_names(model, OBJ.mjOBJ_SITE, model.nsite)) == sorted(
        site_name(m) for m in template.landmark_names)
    assert sorted(_names(model, OBJ.mjOBJ_GEOM, model.ngeom)) == sorted(
        geom_name(s) for s in template.segment_names)
    free = mujoco.mj_name2id(model, OBJ.mjOBJ_JOINT, joint_name(template.root.name))
    assert model.jnt_type[free] == mujoco.mjtJoint.mjJNT_FREE


def test_tree_offsets_and_sites_are_the_skeletons(template: mocap.Skeleton) -> None:
    for model, atol in ((skeleton_to_mjspec(template).compile(), SPEC_ATOL),
                        (mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(template)),
                         XML_ATOL_M)):
        for seg in template.segments:
            bid = mujoco.mj_name2id(model, OBJ.mjOBJ_BODY, body_name(seg.name))
            parent = mujoco.mj_id2name(model, OBJ.mjOBJ_BODY, model.body_parentid[bid])
            assert parent == ("world" if seg.parent is None else body_name(seg.parent))
            np.testing.assert_allclose(model.body_pos[bid], seg.offset_m, rtol=0, atol=atol)
            np.testing.assert_allclose(model.body_quat[bid], [1.0, 0.0, 0.0, 0.0], rtol=0,
                                       atol=atol)
        for lm in template.landmarks:
            sid = mujoco.mj_name2id(model, OBJ.mjOBJ_SITE, site_name(lm.marker))
            assert model.site_bodyid[sid] == mujoco.mj_name2id(model, OBJ.mjOBJ_BODY,
                                                               body_name(lm.segment))
            np.testing.assert_allclose(model.site_pos[sid], lm.offset_m, rtol=0, atol=atol)


def test_masses_equal_the_segment_masses(template: mocap.Skeleton) -> None:
    spec_model = skeleton_to_mjspec(template).compile()
    xml_model = mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(template))
    for seg in template.segments:
        assert seg.mass_kg is not None
        bid = mujoco.mj_name2id(spec_model, OBJ.mjOBJ_BODY, body_name(seg.name))
        assert spec_model.body_mass[bid] == pytest.approx(seg.mass_kg, rel=SPEC_ATOL)
        bid = mujoco.mj_name2id(xml_model, OBJ.mjOBJ_BODY, body_name(seg.name))
        assert xml_model.body_mass[bid] == pytest.approx(seg.mass_kg, rel=XML_RTOL)
    assert spec_model.body_mass.sum() == pytest.approx(mocap.skeleton.TEMPLATE_MASS_KG,
                                                       rel=SPEC_ATOL)


def test_unknown_mass_uses_the_density(template: mocap.Skeleton) -> None:
    head = template.segment("head")
    massless = template.with_segments(
        dataclasses.replace(s, mass_kg=None) if s.name == "head" else s
        for s in template.segments)
    ends = head.capsule_ends_m
    r, length = head.radius_m, float(np.linalg.norm(ends[1] - ends[0]))
    volume_m3 = math.pi * r**2 * length + 4.0 / 3.0 * math.pi * r**3
    for density in (DEFAULT_DENSITY_KG_PER_M3, 500.0):
        model = skeleton_to_mjspec(massless, density_kg_per_m3=density).compile()
        bid = mujoco.mj_name2id(model, OBJ.mjOBJ_BODY, "head")
        assert model.body_mass[bid] == pytest.approx(density * volume_m3, rel=1e-9)


def test_capsules_span_the_segment_capsule_ends(template: mocap.Skeleton) -> None:
    model = skeleton_to_mjspec(template).compile()
    for seg in template.segments:
        gid = mujoco.mj_name2id(model, OBJ.mjOBJ_GEOM, geom_name(seg.name))
        assert model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert model.geom_bodyid[gid] == mujoco.mj_name2id(model, OBJ.mjOBJ_BODY, seg.name)
        radius, half_length = model.geom_size[gid, :2]
        assert radius == pytest.approx(seg.radius_m, rel=1e-12)
        # A capsule's axis is its local z.
        axis = quat_to_matrix(model.geom_quat[gid])[:, 2]
        ends = np.stack([model.geom_pos[gid] - half_length * axis,
                         model.geom_pos[gid] + half_length * axis])
        want = seg.capsule_ends_m
        if np.linalg.norm(ends[0] - want[0]) > np.linalg.norm(ends[1] - want[0]):
            ends = ends[::-1]
        np.testing.assert_allclose(ends, want, rtol=0, atol=1e-9)


def test_zero_length_capsule_becomes_a_sphere(template: mocap.Skeleton) -> None:
    point = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]])
    sk = template.with_segments(
        dataclasses.replace(s, capsule_m=point) if s.name == "head" else s
        for s in template.segments)
    model = skeleton_to_mjspec(sk).compile()
    gid = mujoco.mj_name2id(model, OBJ.mjOBJ_GEOM, geom_name("head"))
    assert model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE
    np.testing.assert_allclose(model.geom_pos[gid], point[0], rtol=0, atol=SPEC_ATOL)


def test_floor_plane_only_when_asked(template: mocap.Skeleton) -> None:
    without = mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(template))
    assert mujoco.mj_name2id(without, OBJ.mjOBJ_GEOM, FLOOR_GEOM_NAME) == -1
    assert mujoco.mjtGeom.mjGEOM_PLANE not in list(without.geom_type)
    model = mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(template, floor_height_m=-0.25))
    gid = mujoco.mj_name2id(model, OBJ.mjOBJ_GEOM, FLOOR_GEOM_NAME)
    assert gid >= 0
    assert model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_PLANE
    assert model.geom_bodyid[gid] == 0  # the world
    np.testing.assert_allclose(model.geom_pos[gid], [0.0, 0.0, -0.25], rtol=0, atol=XML_ATOL_M)
    normal = quat_to_matrix(model.geom_quat[gid])[:, 2]
    np.testing.assert_allclose(normal, [0.0, 0.0, 1.0], rtol=0, atol=SPEC_ATOL)  # Z up


def test_hinge_axis_and_ranges_survive_the_xml() -> None:
    sk = _hinge_knee_skeleton(range_rad=(-2.5, 0.0))
    segments = tuple(dataclasses.replace(s, range_rad=(0.0, 1.2)) if s.name == "head" else s
                     for s in sk.segments)
    sk = sk.with_segments(segments)
    model = mujoco.MjModel.from_xml_string(skeleton_to_mjcf_xml(sk))
    knee = mujoco.mj_name2id(model, OBJ.mjOBJ_JOINT, joint_name("l_shank"))
    assert model.jnt_type[knee] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(model.jnt_axis[knee], [0.0, 1.0, 0.0], rtol=0, atol=SPEC_ATOL)
    assert model.jnt_limited[knee]
    # Radians, not MuJoCo's XML default of degrees.
    np.testing.assert_allclose(model.jnt_range[knee], [-2.5, 0.0], rtol=XML_RTOL)
    neck = mujoco.mj_name2id(model, OBJ.mjOBJ_JOINT, joint_name("head"))
    assert model.jnt_type[neck] == mujoco.mjtJoint.mjJNT_BALL
    assert model.jnt_limited[neck]
    np.testing.assert_allclose(model.jnt_range[neck], [0.0, 1.2], rtol=XML_RTOL)
    limited = {mujoco.mj_id2name(model, OBJ.mjOBJ_JOINT, j)
               for j in range(model.njnt) if model.jnt_limited[j]}
    assert limited == {joint_name("l_shank"), joint_name("head")}
    types = list(model.jnt_type)
    assert types.count(mujoco.mjtJoint.mjJNT_HINGE) == 1
    assert model.nq == 7 + 4 * (len(sk.segments) - 2) + 1


def test_unwritable_joints_name_the_segment(template: mocap.Skeleton) -> None:
    bad_ball = template.with_segments(
        dataclasses.replace(s, range_rad=(-0.5, 0.5)) if s.name == "l_forearm" else s
        for s in template.segments)
    with pytest.raises(mocap.SkeletonError, match="l_forearm.*lower bound to be 0"):
        skeleton_to_mjspec(bad_ball)
    bad_root = template.with_segments(
        dataclasses.replace(s, range_rad=(0.0, 1.0)) if s.parent is None else s
        for s in template.segments)
    with pytest.raises(mocap.SkeletonError, match="pelvis"):
        skeleton_to_mjspec(bad_root)


@pytest.mark.parametrize(("kw", "match"), [
    ({"density_kg_per_m3": 0.0}, "density_kg_per_m3"),
    ({"site_radius_m": -1.0}, "site_radius_m"),
    ({"floor_height_m": float("nan")}, "floor_height_m"),
])
def test_bad_settings_are_named(template: mocap.Skeleton, kw: dict, match: str) -> None:
    with pytest.raises(mocap.ConfigError, match=match):
        skeleton_to_mjspec(template, **kw)


def test_spec_is_returned_uncompiled_and_editable(template: mocap.Skeleton) -> None:
    spec = skeleton_to_mjspec(template, floor_height_m=0.0)
    assert isinstance(spec, mujoco.MjSpec)
    assert spec.modelname == template.name
    spec.add_actuator(name="neck_motor", target=joint_name("neck"),
                      trntype=mujoco.mjtTrn.mjTRN_JOINT)
    spec.site(site_name("LKNE")).pos = [0.0, 0.1, 0.0]
    model = spec.compile()
    assert model.nu == 1
    assert model.actuator_trnid[0, 0] == mujoco.mj_name2id(model, OBJ.mjOBJ_JOINT,
                                                            joint_name("neck"))
    sid = mujoco.mj_name2id(model, OBJ.mjOBJ_SITE, site_name("LKNE"))
    np.testing.assert_allclose(model.site_pos[sid], [0.0, 0.1, 0.0], rtol=0, atol=SPEC_ATOL)


def test_written_file_round_trips(tmp_path: Path) -> None:
    # An odd height makes every length a long decimal, so the XML's rounding is exercised.
    template = mocap.human_template(height_m=1.8123456789, mass_kg=71.23456789)
    path = tmp_path / "sub" / "human.xml"
    write_mjcf(path, template, floor_height_m=0.0)
    from_file = mujoco.MjModel.from_xml_path(str(path))
    from_spec = skeleton_to_mjspec(template, floor_height_m=0.0).compile()
    assert path.read_text(encoding="utf-8") == skeleton_to_mjcf_xml(template, floor_height_m=0.0)
    for attr in ("nbody", "njnt", "nq", "nv", "ngeom", "nsite"):
        assert getattr(from_file, attr) == getattr(from_spec, attr), attr
    for obj, count in ((OBJ.mjOBJ_BODY, "nbody"), (OBJ.mjOBJ_JOINT, "njnt"),
                       (OBJ.mjOBJ_GEOM, "ngeom"), (OBJ.mjOBJ_SITE, "nsite")):
        n = getattr(from_spec, count)
        assert _names(from_file, obj, n) == _names(from_spec, obj, n)
    for attr in ("body_pos", "body_mass", "site_pos", "geom_size", "jnt_qposadr"):
        np.testing.assert_allclose(getattr(from_file, attr), getattr(from_spec, attr),
                                   rtol=XML_RTOL, atol=XML_ATOL_M, err_msg=attr)
    # The file's model maps a motion to the same qpos (its frames pass the model check).
    rest = mocap.Motion.rest(template, 2, 30.0)
    np.testing.assert_allclose(qpos_from_motion(template, rest, from_file),
                               qpos_from_motion(template, rest, from_spec), rtol=0,
                               atol=XML_ATOL_M)


def test_unwritable_path_is_a_file_format_error(template: mocap.Skeleton,
                                                tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(mocap.FileFormatError, match="cannot write MJCF"):
        write_mjcf(blocker / "human.xml", template)

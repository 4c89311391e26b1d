"""Characters for retargeting: built-in and TOML specs, MuJoCo humanoids, other skeletons.

The specs are `mocap.character` (re-exported by retarget); the files are read by
`mocap.io.character` and `mocap.io.mjcf_character`.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

import mocap
import retarget
from mocap.errors import RetargetError
from mocap.io.bvh import read_bvh, write_bvh
from mocap.io.character import (
    BUILTIN_CHARACTERS,
    builtin_character_names,
    load_character,
    locate_character,
)
from mocap.io.mjcf import skeleton_to_mjcf_xml
from mocap.io.mjcf_character import character_from_mjcf

# Scaling multiplies floats by the factor: round-off only.
SCALE_RTOL = 1e-12
# MuJoCo's XML writer keeps 6 significant digits: a few micrometres on a human.
XML_ATOL_M = 1e-5
# A hinge axis read back through MuJoCo's quaternion maths.
AXIS_ATOL = 1e-9


@pytest.fixture
def actor() -> mocap.Skeleton:
    """An actor whose proportions are not the template's."""
    return mocap.human_template(1.62, 58.0, name="actor").scaled(
        {"l_thigh": 1.05, "r_thigh": 1.05, "head": 0.95, "l_forearm": 1.03, "r_forearm": 1.03})


def lengths(skeleton: mocap.Skeleton) -> dict[str, float]:
    return skeleton.bone_lengths_m()


# --- built-in and TOML specs -----------------------------------------------------------------

def test_builtin_characters_are_listed_and_load() -> None:
    assert builtin_character_names() == BUILTIN_CHARACTERS == (
        "actor", "child", "giant", "toon")
    for name in BUILTIN_CHARACTERS:
        spec = load_character(name)
        assert isinstance(spec, retarget.CharacterSpec) and spec.name == name


def test_actor_spec_is_the_actor(actor: mocap.Skeleton) -> None:
    character = load_character("actor").resolve(actor)
    assert character.segments == actor.segments
    assert character.landmarks == ()


@pytest.mark.parametrize(("name", "factor"), [("child", 0.6), ("giant", 1.8)])
def test_uniform_characters_scale_the_actor(actor: mocap.Skeleton, name: str,
                                            factor: float) -> None:
    character = load_character(name).resolve(actor)
    for seg in actor.segment_names:
        assert lengths(character)[seg] == pytest.approx(factor * lengths(actor)[seg],
                                                        rel=SCALE_RTOL)
        assert character.segment(seg).mass_kg == pytest.approx(
            factor**3 * actor.segment(seg).mass_kg, rel=SCALE_RTOL)
    rest_a = actor.rest_positions_m() - actor.rest_positions_m()[0]
    rest_c = character.rest_positions_m() - character.rest_positions_m()[0]
    np.testing.assert_allclose(rest_c, factor * rest_a, rtol=SCALE_RTOL, atol=1e-15)


def test_toon_scales_groups(actor: mocap.Skeleton) -> None:
    character = load_character("toon").resolve(actor)
    want = {"head": 1.6, "pelvis": 1.2, "lumbar": 1.2, "thorax": 1.2, "neck": 1.2,
            "l_clavicle": 1.2, "r_clavicle": 1.2, "l_upperarm": 1.4, "r_forearm": 1.4,
            "l_thigh": 0.6, "r_shank": 0.6, "l_hand": 1.0, "r_foot": 1.0, "l_toes": 1.0}
    for seg, k in want.items():
        assert lengths(character)[seg] == pytest.approx(k * lengths(actor)[seg], rel=SCALE_RTOL)


def test_spec_precedence_and_lengths(actor: mocap.Skeleton) -> None:
    spec = retarget.character_from_toml(
        'name = "mixed"\n[scale]\nall = 2.0\nlegs = 0.5\nl_shank = 0.7\n'
        '[length_m]\nr_thigh = 0.5\n')
    character = spec.resolve(actor)
    la, lc = lengths(actor), lengths(character)
    assert lc["head"] == pytest.approx(2.0 * la["head"], rel=SCALE_RTOL)  # all
    assert lc["l_thigh"] == pytest.approx(0.5 * la["l_thigh"], rel=SCALE_RTOL)  # group
    assert lc["l_shank"] == pytest.approx(0.7 * la["l_shank"], rel=SCALE_RTOL)  # segment
    assert lc["r_thigh"] == pytest.approx(0.5, rel=SCALE_RTOL)  # absolute length


@pytest.mark.parametrize(("text", "named"), [
    ('name = "x"\nscales = 1\n', ["'scales'", "description, length_m, name, scale"]),
    ('name = "x"\n[scale]\nlegz = 0.5\n', ["'legz'", "did you mean 'legs'", "'torso'"]),
    ('name = "x"\n[scale]\nlegs = -1.0\n', ["[scale] legs", "> 0", "-1.0"]),
    ('name = "x"\n[scale]\nlegs = "long"\n', ["[scale] legs", "'long'"]),
    ('name = "x"\n[scale]\nlegs = true\n', ["[scale] legs", "True"]),
    ('name = "x"\n[scale]\nall = inf\n', ["[scale] all", "inf"]),
    ('name = "x"\n[length_m]\nknee = 0.4\n', ["[length_m] key 'knee'", "l_shank"]),
    ('name = "x"\n[scale]\nl_thigh = 1.1\n[length_m]\nl_thigh = 0.4\n', ["'l_thigh'"]),
    ('name = "x"\nscale = 2\n', ["'scale' must be a table"]),
    ('name = \n', ["not valid TOML"]),
    ('[scale]\nall = 2.0\n', ["name"]),
])
def test_toml_errors_name_the_key(text: str, named: list[str]) -> None:
    with pytest.raises(RetargetError) as err:
        retarget.character_from_toml(text, source="spec.toml")
    message = str(err.value)
    assert message.startswith("spec.toml")
    for part in named:
        assert part in message, message


def test_spec_on_an_actor_lacking_segments(actor: mocap.Skeleton) -> None:
    no_toes = mocap.Skeleton("no toes", tuple(s for s in actor.segments if "toes" not in s.name),
                             actor.landmarks)
    spec = retarget.character_from_toml('name = "x"\n[scale]\nl_toes = 2.0\n')
    with pytest.raises(RetargetError, match=r"\['l_toes'\].*actor 'no toes' lacks.*l_foot"):
        spec.resolve(no_toes)
    # A group applies to the members the actor has; none at all is an error.
    assert retarget.character_from_toml('name = "x"\n[scale]\nfeet = 2.0\n').resolve(no_toes)
    no_arms = mocap.Skeleton("no arms", tuple(
        s for s in actor.segments if not re.search("arm|hand", s.name)))
    with pytest.raises(RetargetError, match="group 'arms'.*none of its segments"):
        retarget.character_from_toml('name = "x"\n[scale]\narms = 2.0\n').resolve(no_arms)


def test_load_character_files_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "tall.toml"
    path.write_text('description = "long legs"\n[scale]\nlegs = 1.3\n', encoding="utf-8")
    spec = load_character(path)
    assert isinstance(spec, retarget.CharacterSpec)
    assert spec.name == "tall" and spec.scale_by_group == {"legs": 1.3}
    with pytest.raises(RetargetError, match="unknown character 'dragon'.*actor, child, giant"):
        load_character("dragon")
    with pytest.raises(RetargetError, match="cannot read character"):
        load_character(tmp_path / "missing.toml")
    with pytest.raises(RetargetError, match=r"character '.*tall\.txt'.*actor, child.*\.bvh"):
        load_character(tmp_path / "tall.txt")


def test_locate_character_names_the_file_and_the_choices(tmp_path: Path) -> None:
    """The files a character stands for (what a cache key hashes), nothing read."""
    builtin = locate_character("toon")
    assert builtin.builtin == "toon" and builtin.kind == "toml"
    assert builtin.files == (builtin.path,) and builtin.path.name == "toon.toml"
    assert builtin.path.parent.name == "characters" and builtin.path.is_file()
    assert load_character("toon") == retarget.character_from_toml(
        builtin.path.read_text(encoding="utf-8"), name="toon",
        source="built-in character 'toon'")
    path = tmp_path / "tall.toml"
    path.write_text("[scale]\nlegs = 1.3\n", encoding="utf-8")
    assert locate_character(path).files == (path,)
    assert locate_character(str(path)).builtin is None
    with pytest.raises(RetargetError, match=r"missing\.bvh.*not a built-in.*actor, child.*\.xml"):
        locate_character(tmp_path / "missing.bvh")
    with pytest.raises(RetargetError, match="unknown character 'dragon'.*actor, child"):
        locate_character("dragon")
    assert locate_character(tmp_path / "later.xml", must_exist=False).kind == "mjcf"


def test_spec_validation() -> None:
    with pytest.raises(RetargetError, match="unknown groups"):
        retarget.CharacterSpec("x", scale_by_group={"tail": 2.0})
    with pytest.raises(RetargetError, match="uniform scale must be a finite number > 0"):
        retarget.CharacterSpec("x", uniform_scale=0.0)
    spec = retarget.CharacterSpec("x", scale_by_segment={"head": 2})
    assert spec.to_dict()["scale_by_segment"] == {"head": 2.0}
    with pytest.raises(TypeError):
        spec.scale_by_segment["head"] = 3.0  # type: ignore[index]


# --- MuJoCo humanoids ------------------------------------------------------------------------

def renamed_mjcf(skeleton: mocap.Skeleton) -> tuple[str, dict[str, str]]:
    """The skeleton written as MJCF with every body renamed (`body_<NAME>`)."""
    xml = skeleton_to_mjcf_xml(skeleton.with_landmarks(()))
    names = {n: f"body_{n.upper()}" for n in skeleton.segment_names}
    for old, new in names.items():
        xml = re.sub(rf'<body name="{old}"', f'<body name="{new}"', xml)
    return xml, names


def test_mjcf_reads_back_a_written_skeleton(actor: mocap.Skeleton) -> None:
    xml, names = renamed_mjcf(actor)
    character = character_from_mjcf(xml, name="written")
    assert character.name == "written"
    assert set(character.segment_names) == set(names.values())
    assert character.root.name == names["pelvis"]
    for seg in actor.segments:
        got = character.segment(names[seg.name])
        assert got.parent == (None if seg.parent is None else names[seg.parent])
        assert got.joint is seg.joint
        np.testing.assert_allclose(got.offset_m, seg.offset_m, atol=XML_ATOL_M)
        assert got.radius_m == pytest.approx(seg.radius_m, abs=XML_ATOL_M)
        assert got.mass_kg == pytest.approx(seg.mass_kg, rel=1e-5)
        ends = np.sort(got.capsule_ends_m, axis=0)
        np.testing.assert_allclose(ends, np.sort(seg.capsule_ends_m, axis=0), atol=XML_ATOL_M)


MINI_HUMANOID = """
<mujoco model="mini">
  <compiler angle="radian"/>
  <worldbody>
    <body name="table" pos="2 0 0.5"><geom type="box" size="0.5 0.5 0.02"/></body>
    <body name="hips" pos="0 0 1.0">
      <freejoint/>
      <geom type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.08" mass="10"/>
      <body name="chest" pos="0 0 0.3">
        <joint type="ball" range="0 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.25" size="0.12" mass="25"/>
        <body name="skull" pos="0 0 0.35">
          <geom type="sphere" pos="0 0 0.1" size="0.1" mass="5"/>
        </body>
        <body name="lcollar" pos="0 0.03 0.22">
          <joint type="ball"/>
          <geom type="capsule" fromto="0 0 0 0 0.15 0" size="0.04" mass="1"/>
          <body name="luparm" pos="0 0.15 0">
            <joint type="ball"/>
            <geom type="capsule" fromto="0 0 0 0 0.2 -0.2" size="0.045" mass="2"/>
            <body name="lloarm" pos="0 0.2 -0.2">
              <joint type="hinge" axis="0 0 1" range="0 2.5"/>
              <geom type="capsule" fromto="0 0 0 0 0.17 -0.17" size="0.035" mass="1.5"/>
              <body name="lpalm" pos="0 0.17 -0.17">
                <joint type="ball"/>
                <geom type="sphere" pos="0 0.05 -0.05" size="0.04" mass="0.5"/>
              </body>
            </body>
          </body>
        </body>
        <body name="rcollar" pos="0 -0.03 0.22">
          <joint type="ball"/>
          <geom type="capsule" fromto="0 0 0 0 -0.15 0" size="0.04" mass="1"/>
          <body name="ruparm" pos="0 -0.15 0">
            <joint type="ball"/>
            <geom type="capsule" fromto="0 0 0 0 -0.2 -0.2" size="0.045" mass="2"/>
            <body name="rloarm" pos="0 -0.2 -0.2">
              <joint type="hinge" axis="0 0 1" range="-2.5 0"/>
              <geom type="capsule" fromto="0 0 0 0 -0.17 -0.17" size="0.035" mass="1.5"/>
              <body name="rpalm" pos="0 -0.17 -0.17">
                <joint type="ball"/>
                <geom type="sphere" pos="0 -0.05 -0.05" size="0.04" mass="0.5"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="lthigh" pos="0 0.1 0">
        <joint type="hinge" axis="1 0 0"/><joint type="hinge" axis="0 1 0"/>
        <joint type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.47" size="0.07" mass="8"/>
        <body name="lshin" pos="0 0 -0.47" quat="0.70710678 0 0 0.70710678">
          <joint type="hinge" axis="1 0 0" range="-2.6 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.45" size="0.05" mass="3"/>
          <body name="lfoot" pos="0 0 -0.45" quat="0.70710678 0 0 -0.70710678">
            <joint type="ball"/>
            <geom type="box" pos="0.05 0 -0.03" size="0.12 0.045 0.03" mass="1"/>
          </body>
        </body>
      </body>
      <body name="rthigh" pos="0 -0.1 0">
        <joint type="ball"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.47" size="0.07" mass="8"/>
        <body name="rshin" pos="0 0 -0.47">
          <joint type="hinge" axis="0 1 0" range="0 2.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.45" size="0.05" mass="3"/>
          <body name="rfoot" pos="0 0 -0.45">
            <joint type="ball"/>
            <geom type="box" pos="0.05 0 -0.03" size="0.12 0.045 0.03" mass="1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
# Actor segment -> MINI_HUMANOID body (lumbar, neck and toes have no landmarks: left out).
MINI_MAP = {
    "pelvis": "hips", "thorax": "chest", "head": "skull",
    "l_clavicle": "lcollar", "l_upperarm": "luparm", "l_forearm": "lloarm", "l_hand": "lpalm",
    "r_clavicle": "rcollar", "r_upperarm": "ruparm", "r_forearm": "rloarm", "r_hand": "rpalm",
    "l_thigh": "lthigh", "l_shank": "lshin", "l_foot": "lfoot",
    "r_thigh": "rthigh", "r_shank": "rshin", "r_foot": "rfoot",
}


def test_mjcf_mini_humanoid_geometry() -> None:
    character = character_from_mjcf(MINI_HUMANOID)
    model = mujoco.MjModel.from_xml_string(MINI_HUMANOID)
    assert character.name == "mjcf"
    assert character.root.name == "hips"  # the free body, not the table
    assert "table" not in character.segment_names
    assert character.segment_names[:3] == ("hips", "chest", "skull")
    np.testing.assert_allclose(character.root.offset_m, [0, 0, 1.0])
    # Rest offsets are world-frame differences of body origins at qpos0.
    np.testing.assert_allclose(character.segment("lloarm").offset_m, [0, 0.2, -0.2])
    np.testing.assert_allclose(character.segment("lshin").offset_m, [0, 0, -0.47])
    np.testing.assert_allclose(character.segment("lfoot").offset_m, [0, 0, -0.45], atol=1e-12)
    # Bone ends: the child with the largest subtree (chest: a collar, not the skull).
    np.testing.assert_allclose(character.segment("hips").end_m, [0, 0, 0.3])
    assert np.linalg.norm(character.segment("chest").end_m - [0, 0.03, 0.22]) < 1e-12
    # Joints: welded skull, three hinges as a ball, hinge axes turned into the world frame.
    assert character.segment("skull").joint is mocap.JointType.BALL
    assert character.segment("skull").range_rad == (0.0, 1e-6)
    assert character.segment("lthigh").joint is mocap.JointType.BALL
    assert character.segment("chest").range_rad == (0.0, 0.8)
    shin = character.segment("lshin")
    assert shin.joint is mocap.JointType.HINGE and shin.range_rad == (-2.6, 0.0)
    np.testing.assert_allclose(shin.axis, [0, 1, 0], atol=AXIS_ATOL)  # body turned 90 deg
    np.testing.assert_allclose(character.segment("rshin").axis, [0, 1, 0], atol=AXIS_ATOL)
    # Shapes: a foot box becomes a capsule along its length, as thick as its thinnest side.
    foot = character.segment("lfoot")
    assert foot.radius_m == pytest.approx(0.03)
    np.testing.assert_allclose(np.sort(foot.capsule_ends_m[:, 0]), [-0.04, 0.14], atol=1e-9)
    np.testing.assert_allclose(foot.capsule_ends_m[:, 2], [-0.03, -0.03], atol=1e-9)
    palm = character.segment("lpalm")
    np.testing.assert_allclose(palm.end_m, np.array([0, 0.05, -0.05]) * (
        1 + 0.04 / np.hypot(0.05, 0.05)), atol=1e-12)  # a leaf ends at its shape's far tip
    for name in character.segment_names:
        assert character.segment(name).mass_kg == pytest.approx(
            model.body_mass[model.body(name).id])
    # Standing height: from the foot boxes' soles to the top of the skull.
    assert character.height_m() == pytest.approx(1.0 + 0.3 + 0.35 + 0.2 - (1.0 - 0.92 - 0.06))


def test_mjcf_from_file_and_root_choice(tmp_path: Path) -> None:
    path = tmp_path / "mini.xml"
    path.write_text(MINI_HUMANOID, encoding="utf-8")
    loaded = load_character(path)
    assert isinstance(loaded, mocap.Skeleton) and loaded.name == "mini"
    table = character_from_mjcf(path, root_body="table")
    assert table.segment_names == ("table",)
    no_free = MINI_HUMANOID.replace("<freejoint/>", "")
    with pytest.raises(RetargetError, match="root_body= one of hips, table"):
        character_from_mjcf(no_free)
    with pytest.raises(RetargetError, match="no body 'waist'; bodies:.*hips"):
        character_from_mjcf(MINI_HUMANOID, root_body="waist")


@pytest.mark.parametrize(("old", "new", "match"), [
    ('<body name="skull" pos="0 0 0.35">', '<body pos="0 0 0.35">', "has no name"),
    ('<joint type="ball" range="0 0.8"/>', '<joint type="slide"/>', "'chest' has a slide joint"),
    ('<joint type="ball" range="0 0.8"/>', '<freejoint/>', "cannot load it.*free joint"),
    ('<mujoco model="mini">', '<mujoco model="mini"><nonsense/>', "MuJoCo cannot load it"),
])
def test_mjcf_errors(old: str, new: str, match: str) -> None:
    with pytest.raises(RetargetError, match=match):
        character_from_mjcf(MINI_HUMANOID.replace(old, new, 1))


def test_mjcf_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RetargetError, match="missing.xml"):
        character_from_mjcf(tmp_path / "missing.xml")


# --- other skeletons (BVH) -------------------------------------------------------------------

def test_character_from_skeleton_drops_landmarks(actor: mocap.Skeleton) -> None:
    character = retarget.character_from_skeleton(actor, name="copy")
    assert character.name == "copy" and character.landmarks == ()
    assert character.segments == actor.segments
    with pytest.raises(RetargetError, match="needs a Skeleton"):
        retarget.character_from_skeleton("actor.bvh")  # type: ignore[arg-type]


def test_bvh_skeleton_keeps_bone_ratios(tmp_path: Path, actor: mocap.Skeleton) -> None:
    """A BVH file's skeleton (read by mocap.io.bvh) retargets by name, bones intact."""
    path = tmp_path / "actor.bvh"
    write_bvh(path, actor, mocap.Motion.rest(actor, 3, 120.0), units="m")
    skeleton, _ = read_bvh(path, units="m")
    character = retarget.character_from_skeleton(skeleton)
    # The loader reads a BVH character the same way (at read_bvh's default units).
    loaded = load_character(path)
    assert isinstance(loaded, mocap.Skeleton) and loaded.landmarks == ()
    assert loaded == retarget.character_from_skeleton(read_bvh(path)[0])
    motion = mocap.Motion.rest(actor, 3, 120.0)
    landmarks = mocap.landmark_positions(actor, motion)
    out, _ = retarget.run(retarget.RetargetInputs(actor, motion, landmarks, None, character),
                          retarget.RetargetConfig())
    for seg in actor.segments:
        if actor.children(seg.name):  # BVH keeps joints; leaf tips have no capsules there
            assert out.segment_ratios[seg.name] == pytest.approx(1.0, abs=1e-5)
    assert replace(out.character, landmarks=()).segment_names == skeleton.segment_names

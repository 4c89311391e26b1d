"""Issue 5 on the bundled trial: the actor of CMU 01_01 mapped onto `child`, `giant` and
`toon` by the whole pipeline, planted feet without skate, floating or floor penetration, and
the exported files.

The first 1200 frames (10 s) of examples/data/cmu/01_01.c3d run once per module through
`pipeline.engine.run` with the real stages: estimate, then per character retarget, simulate
(physics, and IK as the baseline on the same retarget) and export. The metrics are the
simulate report's (`OUT/report.json`), measured the same way for both methods.
"""

from __future__ import annotations

import functools
import json
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

import mocap
import simulate
from mocap.io.bvh import read_bvh
from mocap.io.c3d import read_c3d
from mocap.markers import load_marker_set
from pipeline import engine
from pipeline.export import ExportConfig
from pipeline.stages import STAGES, character_input

REPO = Path(__file__).resolve().parents[1]
TRIAL = REPO / "examples" / "data" / "cmu" / "01_01.c3d"
N_FRAMES = 1200  # 10 s at 120 Hz: jumps, turns and steps, enough contacts (~13 per foot)
CHARACTERS = ("child", "giant", "toon")

# --- tolerances (the bounds, and why the others are what they are) ----------------
SKATE_MAX_MM_PER_FRAME = 1.0  # issue: planted-foot skate <= 1 mm/frame
# issue: at most half of what IK gives on the same retarget (measured 0.28-0.31).
SKATE_RATIO_TO_IK_MAX = 0.5
# issue: no floor penetration beyond the metric's 5 mm tolerance, on 95% of the foot-frames.
# The deepest frames are single-frame dips where the targets dive 30-70 mm into the floor (a
# giant's toe-off, a toon's take-off) or a foot lands at up to 3 m/s: the contact, whose
# stiffness MuJoCo limits to 2 steps, gives way by up to 8 mm beyond the tolerance there
# (measured: child 0, giant 8.1, toon 3.7 mm); 12 mm bounds that with a margin.
PENETRATION_MAX_MM = 12.0
# issue: feet not floating more than 10 mm during contacts, i.e. 5 mm beyond the metric's
# 5 mm tolerance, on 95% of the planted frames. Not the max: the retarget's contact tag holds
# through stretches where the actor's own foot hovers above its footprint (up to ~12 mm at
# the actor's scale, 22 mm on the 1.8x giant), and the physics rightly follows the markers
# there (measured max beyond tolerance: child 2.3, giant 22.1, toon 1.6 mm; p95 0, 1.2, 0).
FLOATING_P95_MAX_MM = 5.0
# BVH text: lengths in cm and angles in degrees with 6 decimals, through Euler angles and
# back: joint positions agree to ~1e-7 m per segment, accumulated along chains of ~8.
BVH_POSITION_ATOL_M = 1e-5
# MJCF text: MjSpec.to_xml writes 6 significant digits of every offset (~1e-6 relative of
# lengths up to 0.8 m on the giant), accumulated along a chain.
MJCF_POSITION_ATOL_M = 2e-5
# issue: the `actor` character's targets equal the actor's fitted landmark positions.
ACTOR_TARGETS_ATOL_M = 1e-6


def _first_frames(path: Path) -> mocap.MarkerTrial:
    return read_c3d(path).frames(0, N_FRAMES)


def _inputs(character: str) -> list[engine.RunInput]:
    marker_set_file = Path(str(resources.files("mocap") / "data" / "cmu.markers.toml"))
    return [
        engine.RunInput("trial", functools.partial(_first_frames, TRIAL), (TRIAL,),
                        {"frames": [0, N_FRAMES]}),
        engine.RunInput("marker_set", functools.partial(load_marker_set, "cmu"),
                        (marker_set_file,), {"builtin": "cmu"}),
        character_input(character),
    ]


class Run:
    """One pipeline run: its output folder, report and stage keys."""

    def __init__(self, out_dir: Path, cache_dir: Path, character: str, method: str) -> None:
        config = {"simulate": simulate.SimulateConfig(method=method),
                  "export": ExportConfig(preview=False)}
        result = engine.run(_inputs(character), config, out_dir=out_dir, stages=STAGES,
                            cache_dir=cache_dir)
        self.out_dir = out_dir
        self.cache_dir = cache_dir
        self.keys = {s.name: s.key for s in result.stages}
        self.report: dict[str, Any] = json.loads((out_dir / "report.json").read_text())
        self.simulate: dict[str, Any] = self.report["simulate"]

    def output(self, stage: str) -> Any:
        stage_def = next(s for s in STAGES if s.name == stage)
        return engine.load_output(stage_def, self.keys[stage], self.cache_dir)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], Run]:
    if not TRIAL.is_file():
        pytest.skip(f"the bundled trial {TRIAL} is missing")
    cache = tmp_path_factory.mktemp("cache")
    out: dict[tuple[str, str], Run] = {}
    for character in CHARACTERS:
        for method in ("physics", "ik"):
            out[character, method] = Run(tmp_path_factory.mktemp(f"{character}_{method}"),
                                         cache, character, method)
    out["actor", "physics"] = Run(tmp_path_factory.mktemp("actor"), cache, "actor", "physics")
    return out


@pytest.mark.parametrize("character", CHARACTERS)
def test_the_runs_map_the_whole_cut(runs: dict[tuple[str, str], Run], character: str) -> None:
    report = runs[character, "physics"].simulate
    assert report["n_frames"] == N_FRAMES and report["method"] == "physics"
    assert report["status"] == "ok" and report["planted_source"] == "input"
    assert runs[character, "ik"].simulate["method"] == "ik"
    # Both feet have contacts to be measured on.
    assert min(report["planted_fraction"]) > 0.3


@pytest.mark.parametrize("character", CHARACTERS)
def test_planted_feet_do_not_skate(runs: dict[tuple[str, str], Run], character: str) -> None:
    physics = runs[character, "physics"].simulate["skate_mm_per_frame"]["mean"]
    ik = runs[character, "ik"].simulate["skate_mm_per_frame"]["mean"]
    assert physics <= SKATE_MAX_MM_PER_FRAME
    assert physics <= SKATE_RATIO_TO_IK_MAX * ik


@pytest.mark.parametrize("character", CHARACTERS)
def test_feet_do_not_go_into_the_floor(runs: dict[tuple[str, str], Run],
                                       character: str) -> None:
    physics = runs[character, "physics"].simulate["penetration_mm"]
    assert physics["p95"] == 0.0
    assert physics["max"] <= PENETRATION_MAX_MM
    # The contrast: IK on the same targets sinks the feet (measured p95 6-27 mm).
    assert runs[character, "ik"].simulate["penetration_mm"]["p95"] > 0.0


@pytest.mark.parametrize("character", CHARACTERS)
def test_planted_feet_do_not_float(runs: dict[tuple[str, str], Run], character: str) -> None:
    physics = runs[character, "physics"].simulate["floating_mm"]
    ik = runs[character, "ik"].simulate["floating_mm"]
    assert physics["p95"] <= FLOATING_P95_MAX_MM
    assert physics["p95"] <= ik["p95"]  # the physics adds no floating of its own


@pytest.mark.parametrize("character", CHARACTERS)
def test_character_bvh_reads_back_the_recorded_motion(runs: dict[tuple[str, str], Run],
                                                       character: str) -> None:
    run = runs[character, "physics"]
    skeleton, motion = read_bvh(run.out_dir / "character.bvh")
    recorded = np.load(run.out_dir / "motion.npz", allow_pickle=False)
    names = [str(n) for n in recorded["segment_names"]]
    assert set(names) <= set(skeleton.segment_names)
    assert motion.n_frames == N_FRAMES
    joints = mocap.forward_kinematics(skeleton, motion).positions_m
    read = joints[:, [skeleton.index(n) for n in names]]
    np.testing.assert_allclose(read, recorded["joint_positions_m"], atol=BVH_POSITION_ATOL_M)


@pytest.mark.parametrize("character", CHARACTERS)
def test_character_xml_loads_in_mujoco_and_plays_the_motion(
        runs: dict[tuple[str, str], Run], character: str) -> None:
    run = runs[character, "physics"]
    model = mujoco.MjModel.from_xml_path(str(run.out_dir / "character.xml"))
    recorded = np.load(run.out_dir / "motion.npz", allow_pickle=False)
    qpos = recorded["qpos"]
    assert qpos.shape == (N_FRAMES, model.nq)
    names = [str(n) for n in recorded["segment_names"]]
    body_ids = [model.body(n).id for n in names]
    data = mujoco.MjData(model)
    for t in range(0, N_FRAMES, 97):  # a spread of frames
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.xpos[body_ids], recorded["joint_positions_m"][t],
                                   atol=MJCF_POSITION_ATOL_M)


def test_actor_targets_are_the_fitted_landmarks(runs: dict[tuple[str, str], Run]) -> None:
    run = runs["actor", "physics"]
    fitted = run.output("estimate")
    retargeted = run.output("retarget")
    assert retargeted.targets.names == fitted.skeleton.landmark_names
    assert retargeted.targets.n_frames == N_FRAMES
    np.testing.assert_allclose(retargeted.targets.positions_m, fitted.landmarks_m,
                               atol=ACTOR_TARGETS_ATOL_M, rtol=0.0)

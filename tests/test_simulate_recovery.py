"""The recovery ladder of the physical mapping (issue 11): no divergence ends a run.

The reproducer is real: the shared HDM05 `bd` trial onto a 0.5x character diverged at frame
5043 (42.0 s; a light hand spinning up about its forearm) and the stage used to give up. The
divergence belongs to that run's skeleton (a skeleton a fraction of a millimetre off misses
it), so the skeleton is kept in `data/hdm_bd_reproducer_skeleton.json` (the estimate of
commit f664860, skeleton fit stopped at 1e-5) and the trial is estimated on it (pass one). The
ladder's own rungs are exercised on a synthetic stance with a step made to fail on purpose.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import synthetic_scenes
from conftest import SHARED_DATA

import estimate
import mocap
import retarget
import simulate
from mocap.io.artifact import load_json, skeleton_from_dict
from mocap.io.character import load_character
from mocap.io.trial import read_trial
from mocap.markers import load_marker_set
from simulate import _ladder

HDM_BD = "hdm05/HDM_bd_05-01_01_120.c3d"
DIVERGED_FRAME = 5043  # where the stage gave up before the ladder
# Marker error on the frames around the recovered one [mm]: the ladder maps them, it does not
# just keep the run alive (the trial's mean is ~1.5 mm).
RECOVERED_ERROR_MEAN_MAX_MM = 5.0
REPRODUCER_SKELETON = Path(__file__).resolve().parent / "data" / "hdm_bd_reproducer_skeleton.json"


def _half_scale_inputs(shared_data: Path, tmp_path: Path, until: int
                       ) -> simulate.SimulateInputs:
    """HDM05 bd estimated, retargeted onto the actor at 0.5x, its first `until` frames."""
    path = tmp_path / "small.toml"
    path.write_text('name = "small"\ndescription = "the actor at 0.5x"\n\n[scale]\nall = 0.5\n')
    trial = read_trial(shared_data / HDM_BD)
    marker_set = load_marker_set("cmu")
    skeleton = skeleton_from_dict(load_json(REPRODUCER_SKELETON), str(REPRODUCER_SKELETON))
    est, _ = estimate.run(estimate.EstimateInputs(trial, marker_set, mocap.human_template(),
                                                  skeleton=skeleton), estimate.EstimateConfig())
    rt, _ = retarget.run(retarget.RetargetInputs(est.skeleton, est.motion, est.landmarks_m,
                                                 trial, load_character(str(path))),
                         retarget.RetargetConfig())
    targets = mocap.MarkerTrial(rt.targets.names, rt.targets.positions_m[:until],
                                rt.targets.rate_hz, rt.targets.source)
    weights = {m.name: m.weight for m in marker_set.markers
               if m.name in rt.character.landmark_names}
    return simulate.SimulateInputs(rt.character, targets, weights, rt.planted[:until],
                                   rt.floor_height_m)


@pytest.fixture(scope="module")
def half_scale_bd(tmp_path_factory: pytest.TempPathFactory) -> simulate.SimulateInputs:
    if not (SHARED_DATA / HDM_BD).is_file():
        pytest.skip(f"{SHARED_DATA / HDM_BD} is absent (it is not part of the repository)")
    return _half_scale_inputs(SHARED_DATA, tmp_path_factory.mktemp("bd"), DIVERGED_FRAME + 60)


def test_half_scale_hdm_bd_diverging_frame_is_recovered(
        half_scale_bd: simulate.SimulateInputs) -> None:
    # Without the inertia floor the light hand's twist spins up as it did: the ladder maps it.
    config = simulate.SimulateConfig(inertia_floor=0.0)
    out, report = simulate.run(half_scale_bd, config)
    assert np.all(np.isfinite(out.qpos))
    assert report.status == "recovered"
    frames = [r.frame for r in report.recovered_frames]
    near = [f for f in frames if abs(f - DIVERGED_FRAME) <= 10]
    assert near, frames
    rec = report.recovered_frames[frames.index(near[0])]
    assert rec.method in _ladder.RUNGS and "r_hand" in rec.trouble
    listed = report.to_dict()["recovered_frames"]
    assert listed["count"] == len(frames) and listed["list"][0]["method"] in _ladder.RUNGS
    err = np.linalg.norm(out.landmarks_m - out.targets_m, axis=-1)
    window = err[DIVERGED_FRAME - 30:DIVERGED_FRAME + 30]
    assert np.nanmean(window) * mocap.units.MM_PER_M <= RECOVERED_ERROR_MEAN_MAX_MM
    again, _ = simulate.run(half_scale_bd, config)
    assert np.array_equal(again.qpos, out.qpos)  # recovery is deterministic


def test_half_scale_hdm_bd_needs_no_recovery_by_default(
        half_scale_bd: simulate.SimulateInputs) -> None:
    # The default inertia floor keeps the hand's twist from spinning up at all.
    out, report = simulate.run(half_scale_bd, simulate.SimulateConfig())
    assert report.status == "ok", report.recovered_frames
    err = np.linalg.norm(out.landmarks_m - out.targets_m, axis=-1)
    window = err[DIVERGED_FRAME - 30:DIVERGED_FRAME + 30]
    assert np.nanmean(window) * mocap.units.MM_PER_M <= RECOVERED_ERROR_MEAN_MAX_MM


# --- the rungs, on a synthetic stance whose step fails on purpose ------------------------------

def _flaky(monkeypatch: pytest.MonkeyPatch, bad_frame: int, fails: object) -> list[int]:
    """Make frame `bad_frame` blow up whenever `fails(n_sub, damping_scaled)` says so; the
    substep counts of its steps are returned as they happen."""
    real = _ladder.run_frames
    calls: list[int] = []

    def run_frames(model, data, period_s, steps, ladder, hooks):  # type: ignore[no-untyped-def]
        base = np.array(model.dof_damping)

        def frame_step(t: int, n_sub: int) -> None:
            hooks.frame_step(t, n_sub)
            if t == bad_frame:
                calls.append(n_sub)
                damped = bool(np.any(model.dof_damping > base * 1.5))
                if fails(n_sub, damped):  # type: ignore[operator]
                    data.qpos[0] = np.nan  # what a blown-up step leaves behind

        wrapped = _ladder.Hooks(frame_step, hooks.prepare, hooks.checkpoint, hooks.rewind,
                                hooks.reseed)
        return real(model, data, period_s, steps, ladder, wrapped)

    monkeypatch.setattr(_ladder, "run_frames", run_frames)
    from simulate import _physics
    monkeypatch.setattr(_physics, "run_frames", run_frames)
    return calls


@pytest.fixture(scope="module")
def stance() -> simulate.SimulateInputs:
    scene = synthetic_scenes.stance(duration_s=0.4)
    return simulate.SimulateInputs(scene.character, scene.targets)


def _method(report: simulate.SimulateReport, frame: int) -> str:
    (rec,) = [r for r in report.recovered_frames if r.frame == frame]
    return rec.method


def test_substeps_first(monkeypatch: pytest.MonkeyPatch, stance: simulate.SimulateInputs
                        ) -> None:
    calls = _flaky(monkeypatch, 20, lambda n_sub, damped: n_sub < 4)
    _, report = simulate.run(stance, simulate.SimulateConfig())
    assert report.status == "recovered" and _method(report, 20) == "substeps"
    assert calls == [1, 2, 4]  # the step halved twice


def test_then_a_finer_window_from_before_the_frame(monkeypatch: pytest.MonkeyPatch,
                                                   stance: simulate.SimulateInputs) -> None:
    # Fails the first four times it is stepped (as planned, then 2x, 4x and 8x finer), then
    # passes: the window rung, from 0.1 s before it, maps it.
    seen: list[int] = []

    def fails(n_sub: int, damped: bool) -> bool:
        seen.append(n_sub)
        return len(seen) <= 4
    _flaky(monkeypatch, 20, fails)
    _, report = simulate.run(stance, simulate.SimulateConfig())
    (rec,) = report.recovered_frames
    assert (rec.frame, rec.method) == (20, "smaller_step")
    assert rec.from_frame == 20 - round(0.1 * stance.targets.rate_hz)


def test_then_stronger_damping(monkeypatch: pytest.MonkeyPatch,
                               stance: simulate.SimulateInputs) -> None:
    _flaky(monkeypatch, 20, lambda n_sub, damped: not damped)
    _, report = simulate.run(stance, simulate.SimulateConfig())
    assert _method(report, 20) == "damping"


def test_then_ik_at_rest_and_the_run_goes_on(monkeypatch: pytest.MonkeyPatch,
                                             stance: simulate.SimulateInputs) -> None:
    _flaky(monkeypatch, 20, lambda n_sub, damped: True)
    out, report = simulate.run(stance, simulate.SimulateConfig())
    assert _method(report, 20) == "ik_reseed"
    assert np.all(np.isfinite(out.qpos))
    assert report.marker_error_mm.mean <= 5.0


def test_fails_only_when_no_rung_maps_the_frame(monkeypatch: pytest.MonkeyPatch,
                                                stance: simulate.SimulateInputs) -> None:
    _flaky(monkeypatch, 20, lambda n_sub, damped: True)
    from simulate import _physics
    monkeypatch.setattr(_physics, "_reseeder",
                        lambda *args, **kwargs: (lambda t, q: False))
    with pytest.raises(mocap.SimulateError) as exc:
        simulate.run(stance, simulate.SimulateConfig())
    text = str(exc.value)
    assert "frame 20" in text and repr(stance.character.name) in text
    for rung in _ladder.RUNGS:
        assert rung in text


def test_good_frames_pay_nothing(stance: simulate.SimulateInputs) -> None:
    _, report = simulate.run(stance, simulate.SimulateConfig())
    assert report.status == "ok" and report.recovered_frames == ()


# --- a 2x character landing --------------------------------------------------------------------

# The issue: no sole more than 10 mm into the floor, landings included [mm].
SOLE_DEPTH_MAX_MM = 10.0


def test_double_size_jump_lands_without_sinking() -> None:
    # The synthetic jump scaled 2x about the origin (the same timing: it lands at 2.8 m/s).
    scene = synthetic_scenes.jump()
    character = scene.character.scaled(2.0, "double")
    targets = mocap.MarkerTrial(scene.targets.names, scene.targets.positions_m * 2.0,
                                scene.targets.rate_hz)
    inputs = simulate.SimulateInputs(character, targets, planted=scene.planted,
                                     floor_height_m=2.0 * scene.floor_height_m)
    out, report = simulate.run(inputs, simulate.SimulateConfig())
    assert report.status == "ok" and report.landing_frames > 0
    model = mujoco.MjModel.from_xml_string(out.mjcf_xml)
    data = mujoco.MjData(model)
    boxes = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_contact")]
    bottom = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)])
    lowest = np.inf
    for q in out.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for g in boxes:
            corners = data.geom_xpos[g] + (bottom * model.geom_size[g]) @ data.geom_xmat[
                g].reshape(3, 3).T
            lowest = min(lowest, float(corners[:, 2].min()))
    depth_mm = (out.floor_height_m - lowest) * mocap.units.MM_PER_M
    assert depth_mm <= SOLE_DEPTH_MAX_MM
    assert report.marker_error_mm.mean <= 2.0 * 5.0  # the 1.x scene's bound, scaled

"""The floor against the whole body (issue 11): a sole swept fast along it off its tags
clears it, a frame that leaves a contact too deep is stepped again finer."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_scenes

import simulate
from simulate import _floor, _ladder, _model, _physics
from simulate.config import SimulateConfig

# 1 mm marker noise moves the rigid fit of a foot by ~1 mm: the sole's height is known to that.
SOLE_FIT_ATOL_M = 0.002


def _model_of(scene: synthetic_scenes.Scene) -> _model.CharacterModel:
    params = _model.ModelParams(timestep_s=1.0 / 120.0, servo_frequency_hz=3.0,
                                servo_damping_ratio=1.0, body_damping_per_s=0.0,
                                total_mass_kg=None, contact_time_constant_s=0.002,
                                contact_damping_ratio=1.0, friction_sliding=1.0,
                                joint_limits=False)
    return _model.build_character(scene.character, scene.floor_height_m, params)


def test_a_sole_swept_fast_along_the_floor_off_its_tags_clears_it() -> None:
    # The stance (soles flat on the floor), its left foot's landmarks slid forward at 1 m/s
    # from frame 60 to 120 with the tags off there: that foot's targets rise by the clearance
    # (half of it scaled with the leg) less the sole's height; the planted right foot and the
    # slow frames stay as they are.
    scene = synthetic_scenes.stance(duration_s=1.5, noise_m=0.0)
    cm = _model_of(scene)
    config = SimulateConfig()
    targets = np.array(scene.targets.positions_m)
    foot = cm.feet[0]
    on_foot = [i for i, lm in enumerate(scene.character.landmarks) if lm.segment in foot.segments]
    rate = scene.targets.rate_hz
    slide = np.zeros(targets.shape[0])
    slide[60:120] = (np.arange(60) + 1) / rate  # 1 m/s
    slide[120:] = slide[119]
    targets[:, on_foot, 0] += slide[:, None]
    planted = np.ones((targets.shape[0], 2), dtype=bool)
    planted[50:130, 0] = False
    heights = _floor.lowest_sole_m(cm, targets, np.zeros(planted.shape), rate)
    lift = _floor.swing_lift_m(cm, config, targets, planted, rate, np.zeros(planted.shape))
    fast = slice(66, 114)  # away from the speed window's ramps at the slide's ends
    clearance = config.swing_clearance_m * (0.5 + 0.5 * _model.size_scale(cm.character))
    np.testing.assert_allclose(lift[fast, 0], clearance - heights[fast, 0], atol=1e-12)
    assert np.all(np.abs(heights[fast, 0]) < SOLE_FIT_ATOL_M)  # the sole on the floor
    assert np.all(lift[:, 1] == 0.0) and np.all(lift[planted[:, 0], 0] == 0.0)
    assert np.all(lift[:55, 0] == 0.0)  # untagged, but still


def test_a_frame_left_too_deep_is_stepped_again_finer(monkeypatch: pytest.MonkeyPatch) -> None:
    # A depth hook that reads 20 mm after frame 20 whenever that frame ran at fewer than 4
    # steps: the ladder re-steps frames 19 and 20 2x, then 4x finer, and keeps that.
    scene = synthetic_scenes.stance(duration_s=0.4)
    inputs = simulate.SimulateInputs(scene.character, scene.targets)
    real = _ladder.run_frames
    steps_of_20: list[int] = []

    def run_frames(model, data, period_s, steps, ladder, hooks):  # type: ignore[no-untyped-def]
        last = {"t": -1, "n": 1}

        def frame_step(t: int, n_sub: int) -> None:
            hooks.frame_step(t, n_sub)
            last.update(t=t, n=n_sub)
            if t == 20:
                steps_of_20.append(n_sub)

        def depth() -> float:
            return 0.02 if last["t"] == 20 and last["n"] < 4 else 0.0

        wrapped = _ladder.Hooks(frame_step, hooks.prepare, hooks.checkpoint, hooks.rewind,
                                hooks.reseed, depth)
        return real(model, data, period_s, steps, ladder, wrapped)

    monkeypatch.setattr(_physics, "run_frames", run_frames)
    _, report = simulate.run(inputs, simulate.SimulateConfig())
    (rec,) = [r for r in report.recovered_frames if r.frame == 20]
    assert (rec.method, rec.from_frame, rec.diverged) == ("substeps", 19, False)
    assert "20 mm into the floor" in rec.trouble
    assert steps_of_20 == [1, 2, 4]
    assert report.status == "ok"  # nothing diverged



def test_a_depth_retry_counts_every_frame_it_steps_again(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Frame 20 is deep (20 mm) unless stepped 4x finer, frame 21 unless stepped 2x finer.
    # Frame 21's retry steps frame 20 again too (it was recovered by a finer step): at 2x
    # frame 21 passes but frame 20 ends 20 mm deep again, so the retry goes on to 4x.
    scene = synthetic_scenes.stance(duration_s=0.4)
    inputs = simulate.SimulateInputs(scene.character, scene.targets)
    real = _ladder.run_frames
    steps_of_20: list[int] = []
    steps_of_21: list[int] = []

    def run_frames(model, data, period_s, steps, ladder, hooks):  # type: ignore[no-untyped-def]
        last = {"t": -1, "n": 1}

        def frame_step(t: int, n_sub: int) -> None:
            hooks.frame_step(t, n_sub)
            last.update(t=t, n=n_sub)
            {20: steps_of_20, 21: steps_of_21}.get(t, []).append(n_sub)

        def depth() -> float:
            deep = (last["t"] == 20 and last["n"] < 4) or (last["t"] == 21 and last["n"] < 2)
            return 0.02 if deep else 0.0

        wrapped = _ladder.Hooks(frame_step, hooks.prepare, hooks.checkpoint, hooks.rewind,
                                hooks.reseed, depth)
        return real(model, data, period_s, steps, ladder, wrapped)

    monkeypatch.setattr(_physics, "run_frames", run_frames)
    _, report = simulate.run(inputs, simulate.SimulateConfig())
    (rec,) = [r for r in report.recovered_frames if r.frame == 21]
    assert (rec.method, rec.from_frame) == ("substeps", 20)
    assert "at best" not in rec.trouble  # 4x kept both frames within the depth
    assert steps_of_20 == [1, 2, 4, 2, 4]
    assert steps_of_21 == [1, 2, 4]

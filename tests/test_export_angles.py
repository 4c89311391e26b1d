"""The actor's joint angles as a run writes them: in actor_motion.npz and actor_angles.mot."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

import mocap
from mocap.angles import joint_angles_deg
from mocap.io.mot import read_mot
from mocap.units import axis_angle_to_quat
from pipeline.export import ActorExportConfig, run_export_actor

# write_mot prints 8 decimals (times and angles alike).
MOT_ATOL_DEG = 1e-8


def test_export_actor_writes_the_joint_angles(tmp_path: Path) -> None:
    template = mocap.human_template()
    n = 12
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (n, len(template.segments), 1))
    knee = np.deg2rad(np.linspace(0.0, 60.0, n))
    rotations[:, template.index("l_shank")] = axis_angle_to_quat(
        knee[:, None] * np.array([0.0, 1.0, 0.0]))
    motion = mocap.Motion(120.0, template.segment_names, np.zeros((n, 3)), rotations)
    estimate_output = SimpleNamespace(
        skeleton=template, motion=motion,
        landmarks_m=mocap.landmark_positions(template, motion))
    _, report = run_export_actor({"estimate": estimate_output}, ActorExportConfig(), tmp_path)
    assert "actor_angles.mot" in report.files
    expected = joint_angles_deg(template, motion)
    with np.load(tmp_path / "actor_motion.npz") as npz:
        assert tuple(npz["joint_angle_names"]) == expected.names
        np.testing.assert_array_equal(npz["joint_angles_deg"], expected.degrees)
    names, time_s, values = read_mot(tmp_path / "actor_angles.mot")
    assert tuple(names) == expected.names
    np.testing.assert_allclose(time_s, np.arange(n) / 120.0, atol=MOT_ATOL_DEG)  # 8 decimals
    np.testing.assert_allclose(values, expected.degrees, atol=MOT_ATOL_DEG, equal_nan=True)
    np.testing.assert_allclose(expected.column("l_knee_flexion"), np.rad2deg(knee), atol=1e-9)

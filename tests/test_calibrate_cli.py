"""`marionette calibrate`, `run --skeleton`, `--static` and `batch --subject`, with the real
stages on slices of the bundled CMU 01_01 and HDM05 trials (issue 10 item 4).

The slices are written as TRC files named like their databases' files (`01_01.trc`,
`HDM_mm_01.trc`), so that the subject regexes of the issue find their subjects. The skeleton
fit uses fewer frames than by default (`FAST`): these tests check the plumbing (what runs, what
is cached, what is written); `tests/test_calibrate.py` checks the numbers.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

from mocap.io.artifact import load_json, save_json, skeleton_to_dict
from mocap.io.trc import write_trc
from mocap.io.trial import read_trial
from mocap.skeleton import human_template
from pipeline import cli, setup
from pipeline.lock import read_lock

DATA = Path(__file__).resolve().parents[1] / "examples" / "data"
CMU_TRIAL = DATA / "cmu" / "01_01.c3d"
HDM_TRIAL = DATA / "hdm05" / "HDM_mm_01-02_03_120.c3d"
SLICE_FRAMES = 240
FAST = ("--set", "estimate.n_fit_frames=60")
CMU_SUBJECT = r"(\d+)_\d+"  # issue 10's regexes
HDM_SUBJECT = r"HDM_([a-z]+)_"
BOTH_SUBJECTS = r"^(?:HDM_)?(\d+|[a-z]+)_"  # "01" and "mm" from the slices' names
ACTOR_FILES = {"actor_skeleton.json", "actor.bvh", "actor_motion.npz", "actor_angles.mot"}
MOTION_KEYS = {"segment_names", "joint_positions_m", "marker_names", "landmarks_m", "rate_hz",
               "joint_angle_names", "joint_angles_deg"}


@pytest.fixture(scope="module")
def slices(tmp_path_factory) -> dict[str, Path]:
    """Two 240-frame slices of CMU 01_01 (subject "01") and two of HDM05 (subject "mm")."""
    for path in (CMU_TRIAL, HDM_TRIAL):
        if not path.exists():
            pytest.skip(f"{path} is absent (bundled sample data)")
    folder = tmp_path_factory.mktemp("slices")
    out = {}
    for path, names in ((CMU_TRIAL, ("01_01", "01_02")), (HDM_TRIAL, ("HDM_mm_01", "HDM_mm_02"))):
        trial = read_trial(path)
        for k, name in enumerate(names):
            out[name] = folder / f"{name}.trc"
            write_trc(out[name], trial.frames(k * SLICE_FRAMES, (k + 1) * SLICE_FRAMES))
    return out


@pytest.fixture(autouse=True)
def private_cache(monkeypatch, tmp_path: Path) -> Path:
    monkeypatch.setenv("MARIONETTE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def hits(out: Path) -> dict[str, bool]:
    lock = read_lock(out / "run.lock.json")
    return {name: t.cache_hit for name, t in lock.timings.items()}


def calibrate(capsys, out: Path, *markers: Path) -> tuple[int, str, str]:
    return run_cli(capsys, "calibrate", "--markers", *map(str, markers), "--out", str(out),
                   *FAST)


def test_calibrate_writes_one_skeleton_and_a_second_call_is_fully_cached(
        capsys, slices: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "subject01"
    code, stdout, err = calibrate(capsys, out, slices["01_01"], slices["01_02"])
    assert code == 0, err
    assert {p.name for p in out.iterdir()} == {"actor_skeleton.json", "report.json",
                                               "run.lock.json"}
    doc = load_json(out / "actor_skeleton.json")
    assert set(doc) == set(skeleton_to_dict(human_template()))  # a run's schema
    skeleton = setup.load_skeleton_file(out / "actor_skeleton.json")
    assert skeleton.segment_names == human_template().segment_names
    report = load_json(out / "report.json")["calibrate"]
    assert [t["frames"] for t in report["trials"]] == [SLICE_FRAMES, SLICE_FRAMES]
    assert [s.name for s in read_lock(out / "run.lock.json").stages] == \
        ["calibrate", "export_calibration"]
    assert hits(out) == {"calibrate": False, "export_calibration": False}
    assert "actor_skeleton.json" in stdout and "--skeleton" in stdout

    first = (out / "actor_skeleton.json").read_bytes()
    # Again, the files listed the other way round: the same set of trials, fully cached.
    code, _, err = calibrate(capsys, out, slices["01_02"], slices["01_01"])
    assert code == 0, err
    assert hits(out) == {"calibrate": True, "export_calibration": True}
    assert (out / "actor_skeleton.json").read_bytes() == first


def test_run_with_a_given_skeleton_is_the_estimate_stage_with_pass_one_only(
        capsys, slices: dict[str, Path], tmp_path: Path) -> None:
    cal = tmp_path / "cal"
    assert calibrate(capsys, cal, slices["01_01"], slices["01_02"])[0] == 0
    given = cal / "actor_skeleton.json"
    out = tmp_path / "run"
    args = ("--markers", str(slices["01_02"]), "--skeleton", str(given), "--until", "estimate",
            "--out", str(out))
    code, stdout, err = run_cli(capsys, "run", *args)
    assert code == 0, err
    lock = read_lock(out / "run.lock.json")
    assert [s.name for s in lock.stages] == ["estimate", "export_actor"]
    assert "skeleton" in lock.stage("estimate").inputs
    assert ACTOR_FILES <= {p.name for p in out.iterdir()}
    assert (out / "actor_skeleton.json").read_bytes() == given.read_bytes()
    with np.load(out / "actor_motion.npz") as npz:
        assert set(npz.files) == MOTION_KEYS
        assert npz["landmarks_m"].shape[0] == SLICE_FRAMES
    report = load_json(out / "report.json")["estimate"]
    assert report["fit"]["status"] == "given" and "fit" not in report["timings_s"]
    assert "given" in stdout

    code, stdout, _ = run_cli(capsys, "status", *args)
    assert code == 0 and stdout.splitlines()[0].split()[:2] == ["estimate", "fresh"]
    # Without --skeleton it is another estimate (its key does not read the skeleton).
    code, stdout, _ = run_cli(capsys, "status", "--markers", str(slices["01_02"]), "--until",
                              "estimate", "--out", str(out))
    assert code == 0 and stdout.splitlines()[0].split()[:2] == ["estimate", "stale"]


def test_a_skeleton_that_does_not_match_is_a_clear_error_and_writes_nothing(
        capsys, slices: dict[str, Path], tmp_path: Path) -> None:
    doc = skeleton_to_dict(human_template())
    del doc["landmarks"]["LFHD"]
    doc["landmark_order"].remove("LFHD")
    bad = tmp_path / "bad_skeleton.json"
    save_json(bad, doc)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", "--markers", str(slices["01_01"]), "--skeleton",
                           str(bad), "--out", str(out))
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "LFHD" in err and "marionette calibrate" in err and "--marker-set cmu" in err
    assert not out.exists()
    code, _, err = run_cli(capsys, "run", "--markers", str(slices["01_01"]), "--skeleton",
                           str(tmp_path / "none.json"), "--out", str(out))
    assert code == 2 and "--skeleton" in err and "no such file" in err


def test_static_is_threaded_through_run_and_calibrate(
        capsys, slices: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    static = str(slices["01_02"])
    code, _, err = run_cli(capsys, "run", "--markers", str(slices["01_01"]), "--static", static,
                           "--until", "estimate", "--out", str(out))
    assert code == 0, err
    assert (out / "actor_skeleton.json").exists()
    code, _, err = run_cli(capsys, "calibrate", "--markers", str(slices["01_01"]), "--static",
                           static, "--out", str(tmp_path / "cal"))
    assert code == 0, err
    assert (tmp_path / "cal" / "actor_skeleton.json").exists()
    # The static trial enters the estimate's key only when given.
    inputs = setup.run_inputs(slices["01_01"], marker_set=None, character=None, units=None,
                              up=None, registry=setup.load_registry(), static=static)
    stages = setup.registry_stages(setup.load_registry(), inputs)
    estimate_stage = next(s for s in stages if s.name == "estimate")
    assert "static" in estimate_stage.depends_on
    plain = setup.registry_stages(setup.load_registry(), inputs[:2])
    assert "static" not in next(s for s in plain if s.name == "estimate").depends_on


@pytest.fixture(scope="module")
def cluster_address():
    distributed = pytest.importorskip("distributed", reason="dask.distributed not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  silence_logs=logging.ERROR, dashboard_address=":0") as c:
        yield c.scheduler_address


@pytest.mark.parametrize("backend", ["pool", "dask"])
def test_batch_subject_calibrates_once_per_subject_and_runs_pass_one_only(
        backend: str, request, capsys, slices: dict[str, Path], tmp_path: Path,
        private_cache: Path) -> None:
    where = (["--scheduler", request.getfixturevalue("cluster_address")] if backend == "dask"
             else ["--workers", "2"])
    out = tmp_path / "batch"
    argv = ("batch", "--markers", *map(str, slices.values()), "--subject", BOTH_SUBJECTS,
            "--until", "estimate", "--out", str(out), *FAST, *where)
    code, stdout, err = run_cli(capsys, *argv)
    assert code == 0, stdout + err
    summary = json.loads((out / "summary.json").read_text())
    cals = {c["subject"]: c for c in summary["calibrations"]}
    assert set(cals) == {"01", "mm"}
    assert all(c["executed"] == ["calibrate", "export_calibration"] for c in cals.values())
    assert len(list((private_cache / "calibrate").glob("*/*/meta.json"))) == 2
    for subject in cals:
        assert (out / "subjects" / subject / "actor_skeleton.json").is_file()
    rows = {r["trial"]: r for r in summary["rows"]}
    assert {r["subject"] for r in rows.values()} == {"01", "mm"}
    for name, row in rows.items():
        assert row["status"] == "ok", row["error"]
        assert row["executed"] == ["estimate", "export_actor"]
        assert row["reports"]["estimate.fit.status"] == "given"
        report = load_json(out / name / "report.json")["estimate"]
        assert "fit" not in report["timings_s"]
        skel = out / "subjects" / row["subject"] / "actor_skeleton.json"
        assert (out / name / "actor_skeleton.json").read_bytes() == skel.read_bytes()
    assert "2 subjects calibrated" in stdout

    code, stdout, err = run_cli(capsys, *argv)
    assert code == 0, stdout + err
    summary = json.loads((out / "summary.json").read_text())
    assert all(not c["executed"] for c in summary["calibrations"])
    assert all(not r["executed"] for r in summary["rows"])


def test_the_issue_s_regexes_find_the_subjects(slices: dict[str, Path]) -> None:
    from pipeline.batch import subjects_of

    cmu = [slices["01_01"], slices["01_02"]]
    hdm = [slices["HDM_mm_01"], slices["HDM_mm_02"]]
    assert set(subjects_of(cmu, CMU_SUBJECT).values()) == {"01"}
    assert set(subjects_of(hdm, HDM_SUBJECT).values()) == {"mm"}
    assert set(subjects_of([Path("HDM_bd_01-01_01_120.c3d")], HDM_SUBJECT).values()) == {"bd"}


@pytest.mark.parametrize(("extra", "message"), [
    (("--subject", r"(\d+)_\d+x"), r"matches none of the files"),
    (("--subject", r"(\d+)_\d+"), r"does not match 2 of the 4 files.*HDM_mm_01.trc"),
    (("--subject", r"\d+_\d+"), r"has no group"),
    (("--subject", r"(\d+"), r"not a regular expression"),
    (("--subject", BOTH_SUBJECTS, "--static", "{subject}_static.trc"),
     r"for subject '01': 01_static.trc: no such file"),
    (("--subject", BOTH_SUBJECTS, "--skeleton", "x.json"), r"give one of them"),
])
def test_batch_subject_errors_stop_before_anything_runs(capsys, slices: dict[str, Path],
                                                        tmp_path: Path, monkeypatch, extra,
                                                        message) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "batch"
    code, _, err = run_cli(capsys, "batch", "--markers", *map(str, slices.values()),
                           "--out", str(out), *extra)
    assert code == 2, err
    assert re.search(message, err), err
    assert not out.exists()

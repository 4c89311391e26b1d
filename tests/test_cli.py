"""The `marionette` command on stand-in stages: exit codes, messages, status, show, clean."""

from __future__ import annotations

import dataclasses
import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import stand_in_stages as si

import pipeline
from pipeline import cli, setup
from pipeline.lock import read_lock

USER_ERROR = 2
REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def registry(monkeypatch, tmp_path: Path):
    """The stand-ins as `pipeline.stages`, a private cache and working folder."""
    monkeypatch.setitem(sys.modules, "pipeline.stages", si)
    monkeypatch.setattr(pipeline, "stages", si, raising=False)
    monkeypatch.setenv("MARIONETTE_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("STAND_IN_SLEEP", raising=False)
    monkeypatch.chdir(tmp_path)
    si.CALLS.clear()
    return si


@pytest.fixture
def numbers(tmp_path: Path) -> Path:
    path = tmp_path / "numbers.txt"
    path.write_text("1\n2\n3\n4\n")
    return path


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_run_then_rerun_is_all_cached(capsys, numbers: Path) -> None:
    code, out, err = run_cli(capsys, "run", "--markers", str(numbers), "--out", "out")
    assert code == 0, err
    assert [line.split()[:2] for line in out.splitlines()[:3]] == [
        ["scale", "computed"], ["offset", "computed"], ["export", "computed"]]
    assert (Path("out") / "values.csv").is_file()
    code, out, _ = run_cli(capsys, "run", "--markers", str(numbers), "--out", "out")
    assert code == 0
    assert [line.split()[1] for line in out.splitlines()[:3]] == ["cached"] * 3
    assert si.CALLS == {"scale": 1, "offset": 1, "export": 1}
    assert err == ""  # stderr is not a terminal here: no progress lines


def test_set_and_config_file_override_and_status_says_why(capsys, numbers: Path,
                                                          tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text("[offset]\noffset_m = 2.0\n")
    args = ["--markers", str(numbers), "--out", "out", "--config", str(toml)]
    assert run_cli(capsys, "run", *args)[0] == 0
    code, out, _ = run_cli(capsys, "status", *args)
    assert code == 0
    assert [line.split()[:2] for line in out.splitlines()] == [
        ["scale", "fresh"], ["offset", "fresh"], ["export", "fresh"]]
    code, out, _ = run_cli(capsys, "status", *args, "--set", "offset.offset_m=3")
    lines = out.splitlines()
    assert "fresh" in lines[0]
    assert "stale" in lines[1] and "(config changed)" in lines[1]
    assert "stale" in lines[2] and "(upstream changed)" in lines[2]
    code, out, _ = run_cli(capsys, "run", *args, "--set", "offset.offset_m=3")
    assert [line.split()[1] for line in out.splitlines()[:3]] == ["cached", "computed",
                                                                  "computed"]
    assert read_lock(Path("out")).stage("offset").config["offset_m"] == 3.0
    numbers.write_text("5\n")
    _, out, _ = run_cli(capsys, "status", *args)
    assert "(input file changed)" in out.splitlines()[0]
    _, out, _ = run_cli(capsys, "status", *args, "--units", "mm", "--until", "scale")
    assert len(out.splitlines()) == 1 and "input options changed" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "--out", "o"], "needs --markers"),
    (["run", "--markers", "absent.txt", "--out", "o"], "--markers absent.txt: no such file"),
    (["run", "--markers", "{n}", "--out", "o", "--set", "offset.offst=1"],
     "unknown key offset.offst; valid keys of [offset]: offset_m (float)"),
    (["run", "--markers", "{n}", "--out", "o", "--set", "scale.factor=big"],
     "scale.factor must be float; got 'big'"),
    (["run", "--markers", "{n}", "--out", "o", "--config", "absent.toml"],
     "cannot read config file absent.toml"),
    (["run", "--markers", "{n}", "--out", "o", "--until", "simulate"], "--until 'simulate'"),
    (["run", "--markers", "{n}", "--out", "o", "--marker-set", "nope"],
     "--marker-set 'nope': not a built-in marker set (cmu, plug_in_gait)"),
    (["show", "scale", "--out", "nowhere"], "no run.lock.json"),
    (["inspect", "absent.c3d"], "absent.c3d: no such file"),
    # --skeleton/--static on a registry whose stages read neither; calibrate without stages.
    (["run", "--markers", "{n}", "--out", "o", "--skeleton", "{n}"],
     "--skeleton: no stage of this run reads it"),
    (["status", "--markers", "{n}", "--out", "o", "--static", "{n}"],
     "--static: no stage of this run reads it"),
    (["run", "--markers", "{n}", "--out", "o", "--skeleton", "absent.json"],
     "--skeleton absent.json: no such file"),
    (["calibrate", "--markers", "{n}", "--out", "o"], "it cannot calibrate a subject"),
    (["calibrate", "--markers", "absent*.c3d", "--out", "o"], "no files match"),
])
def test_user_errors_exit_2_with_one_line_and_no_traceback(capsys, numbers: Path, argv,
                                                           message: str) -> None:
    argv = [a.replace("{n}", str(numbers)) for a in argv]
    code, out, err = run_cli(capsys, *argv)
    assert code == USER_ERROR
    assert err.startswith("marionette: error: ") and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_usage_errors_and_help(capsys) -> None:
    code, _, err = run_cli(capsys, "run", "--units", "inch")
    assert code == USER_ERROR and "invalid choice: 'inch'" in err
    assert run_cli(capsys, "frobnicate")[0] == USER_ERROR
    code, out, _ = run_cli(capsys, "--help")
    assert code == 0 and "status" in out and "inspect" in out


def test_unexpected_exceptions_propagate(monkeypatch, capsys, numbers: Path) -> None:
    def broken(values, config):
        raise RuntimeError("a bug, not bad input")

    monkeypatch.setattr(si, "STAGES", (dataclasses.replace(si.SCALE, run=broken),))
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["run", "--markers", str(numbers), "--out", "o"])


def test_show_prints_the_summary_and_writes_debug_pictures(capsys, numbers: Path) -> None:
    assert run_cli(capsys, "run", "--markers", str(numbers), "--out", "out")[0] == 0
    code, out, err = run_cli(capsys, "show", "offset", "--out", "out")
    assert code == 0, err
    assert '"mean": 6.0' in out and '"n": 4' in out
    assert "values" in out and "float64" in out and "(4,)" in out
    png = Path("out") / "debug" / "offset" / "values.png"
    image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    # offset values 3, 5, 7, 9 spread over 0..255 in an 8-row strip
    assert image.shape == (8, 4)
    assert np.array_equal(image[0], [0, 85, 170, 255])
    code, out, _ = run_cli(capsys, "show", "export", "--out", "out")
    assert code == 0 and "values.csv" in out and "sub/summary.json" in out
    code, _, err = run_cli(capsys, "show", "simulate", "--out", "out")
    assert code == USER_ERROR and "'simulate' is not in" in err and "export, offset, scale" in err


def test_clean_removes_the_cache(capsys, numbers: Path, tmp_path: Path) -> None:
    run_cli(capsys, "run", "--markers", str(numbers), "--out", "out")
    code, out, _ = run_cli(capsys, "clean", "--stage", "offset")
    assert code == 0 and "removed 1 offset entries" in out
    code, out, _ = run_cli(capsys, "status", "--markers", str(numbers), "--out", "out")
    assert "(not cached)" in out.splitlines()[1] and "fresh" in out.splitlines()[0]
    code, out, _ = run_cli(capsys, "clean")
    assert code == 0 and "removed 2 entries" in out
    (tmp_path / "mine").mkdir()
    code, _, err = run_cli(capsys, "clean", "--cache", str(tmp_path / "mine"))
    assert code == USER_ERROR and "not a marionette cache" in err


def test_demo_wires_the_bundled_sample(capsys, monkeypatch, tmp_path: Path) -> None:
    assert setup.demo_markers().is_file()
    code, out, err = run_cli(capsys, "status", "--demo")
    assert code == 0, err
    assert [line.split()[1] for line in out.splitlines()] == ["stale"] * 3
    args = cli.build_parser().parse_args(["run", "--demo"])
    cli._apply_demo(args)
    assert (args.markers, args.marker_set, args.character, Path(args.out)) == (
        str(REPO_ROOT / "examples" / "data" / "cmu" / "01_01.c3d"), "cmu", "toon",
        Path("runs") / "demo")
    monkeypatch.delattr(si, "character_input")
    code, _, err = run_cli(capsys, "status", "--demo")
    assert code == USER_ERROR and "--character 'toon'" in err
    # Outside a source checkout (an installed package) the sample is not there: say so.
    monkeypatch.setattr(setup, "SOURCE_ROOT", tmp_path / "site-packages")
    code, _, err = run_cli(capsys, "run", "--demo")
    assert code == USER_ERROR and "source checkout" in err and "--markers FILE" in err
    assert len(err.strip().splitlines()) == 1


def test_inspect_calls_the_trial_summary(capsys, monkeypatch, tmp_path: Path) -> None:
    seen = {}

    def read_trial(path, *, units=None, up=None):
        seen.update(path=Path(path), units=units, up=up)
        return "trial"

    fake = types.ModuleType("mocap.io.trial")
    fake.read_trial = read_trial
    fake.summarize_trial = lambda trial: {"trial": trial, "markers": 41}
    fake.format_summary = lambda summary: f"markers: {summary['markers']}"
    monkeypatch.setitem(sys.modules, "mocap.io.trial", fake)
    data = tmp_path / "walk.trc"
    data.write_text("x")
    code, out, _ = run_cli(capsys, "inspect", str(data), "--units", "mm", "--up", "y")
    assert code == 0 and out.strip() == "markers: 41"
    assert seen == {"path": data, "units": "mm", "up": "y"}


def test_inspect_reads_the_bundled_c3d(capsys) -> None:
    pytest.importorskip("mocap.io.trial", reason="mocap.io.trial (read_trial) not written yet")
    code, out, err = run_cli(capsys, "inspect", str(REPO_ROOT / "examples" / "data" / "cmu" /
                                                    "01_01.c3d"))
    assert code == 0, err
    assert out.strip()


def test_progress_line_on_a_terminal() -> None:
    import io

    from pipeline.progress import stage_progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Tty()
    with stage_progress("estimate", stream) as line:
        line.set("cached")
    assert stream.getvalue().endswith("\n") and "estimate" in stream.getvalue()
    assert "cached" in stream.getvalue()
    quiet = io.StringIO()
    with stage_progress("estimate", quiet):
        pass
    assert quiet.getvalue() == ""
    with pytest.raises(ValueError), stage_progress("simulate", stream):
        raise ValueError("boom")
    assert "simulate" in stream.getvalue().splitlines()[-1]
    assert "failed" in stream.getvalue().splitlines()[-1]


def test_run_ends_with_a_summary_table(capsys, monkeypatch, numbers: Path) -> None:
    import importlib

    import estimate
    import simulate
    from pipeline.summary import format_run_summary, headline_columns, headline_lines, headlines

    code, out, _ = run_cli(capsys, "run", "--markers", str(numbers), "--out", "out")
    assert code == 0
    assert any(line.startswith("total") for line in out.splitlines())
    assert "offset    mean / count  6.00 / 4" in out.splitlines()  # the stand-in's headline
    reports = {"simulate": {"marker_error_mm": {"mean": 2.04, "p95": 4.5, "max": 9.0},
                            "method": "physics",
                            "limb_reach_deg": {"left_knee": {"output_markers_deg": 171.04,
                                                             "data_markers_deg": 170.2}}},
               "estimate": {"residuals": {"median_frame_rms_m": 0.0031}}}
    monkeypatch.delitem(sys.modules, "pipeline.stages")  # the real registry, for this test
    real_stages = importlib.import_module("pipeline.stages").STAGES
    real = [s for s in real_stages if s.name in ("estimate", "simulate")]
    assert [s.headline for s in real] == [estimate.headline, simulate.headline]
    heads = headlines(real, reports)
    rows = headline_lines(heads)
    assert ("estimate", "marker residual, median frame RMS", "3.1 mm") in rows
    assert ("simulate", "marker error mean / p95", "2.0 / 4.5 mm") in rows
    assert ("simulate", "method", "physics") in rows
    assert ("simulate", "left knee reach, output / data", "171.0 / 170.2 deg") in rows
    # Figures the reports lack are left out of the text, and blank in the batch's columns.
    assert not [r for r in rows if r[1].startswith(("marker residual, p95", "frames/s"))]
    columns = headline_columns(heads)
    assert columns["simulate.marker_error_mean_mm"] == 2.04
    assert columns["estimate.residual_median_frame_rms_mm"] == pytest.approx(3.1)
    assert columns["simulate.frames_per_s"] is None
    text = format_run_summary([("estimate", False, 1.5), ("simulate", True, 0.25)], heads)
    assert "total" in text and "1.75 s" in text and "computed" in text and "cached" in text

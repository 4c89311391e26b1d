"""The commands that compute nothing import no stage code: `--help`, `status`, `inspect`
(issue 12: `marionette status` on a cached run within 3x the time of `import numpy`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
# What only computing a stage needs.
HEAVY = ("scipy.signal", "scipy.interpolate", "scipy.optimize", "casadi", "cv2", "mujoco",
         "estimate.stage", "estimate.calibration", "retarget.stage", "simulate.stage",
         "pipeline.preview", "pipeline.debug_images")


def heavy_modules_after(argv: list[str], repeat: int = 1) -> list[str]:
    code = ("import json, sys\nfrom pipeline.cli import main\n"
            f"for _ in range({repeat}):\n    assert main({argv!r}) == 0\n"
            f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not DEMO.is_file(), reason="the demo sample is absent")
def test_status_imports_no_stage_code(tmp_path: Path) -> None:
    argv = ["status", "--markers", str(DEMO), "--character", "toon", "--out",
            str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]
    heavy_modules_after(argv)  # the first call fills the library-version memo
    assert (tmp_path / "cache" / "library_versions.json").is_file()
    assert heavy_modules_after(argv) == []


@pytest.mark.skipif(not DEMO.is_file(), reason="the demo sample is absent")
def test_inspect_imports_no_stage_code() -> None:
    assert heavy_modules_after(["inspect", str(DEMO)]) == []


def test_help_imports_no_stage_code() -> None:
    code = ("import json, sys\nfrom pipeline.cli import main\nmain(['--help'])\n"
            f"print(json.dumps([m for m in {HEAVY + ('pipeline.stages',)!r} "
            "if m in sys.modules]))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []

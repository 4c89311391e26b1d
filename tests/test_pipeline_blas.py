"""BLAS runs one thread per process once `pipeline` is imported, even after numpy (the thread
count changes the last bits of the outputs, and it is in no cache key)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = """
import ctypes, sys
sys.path.insert(0, {root!r})
import numpy, scipy.linalg  # first: their OpenBLAS starts with its default thread count
import pipeline
from pipeline._blas import loaded_openblas
counts = []
for path in loaded_openblas():
    lib = ctypes.CDLL(path)
    for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                 "openblas_get_num_threads64_", "openblas_get_num_threads"):
        getter = getattr(lib, name, None)
        if getter is not None:
            counts.append(getter())
            break
print(counts)
"""


def run_script(env_extra: dict[str, str]) -> list[int]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    env.update(env_extra)
    done = subprocess.run([sys.executable, "-c", SCRIPT.format(root=str(ROOT))], env=env,
                          capture_output=True, text=True, timeout=120, check=True)
    return ast.literal_eval(done.stdout.strip())  # a list of ints


def test_pipeline_pins_an_openblas_loaded_before_it() -> None:
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc/self/maps (Linux)")
    counts = run_script({})
    if not counts:
        pytest.skip("numpy/scipy here are not built on OpenBLAS")
    assert counts == [1] * len(counts)


def test_a_users_setting_wins() -> None:
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc/self/maps (Linux)")
    counts = run_script({"OPENBLAS_NUM_THREADS": "2"})
    if not counts:
        pytest.skip("numpy/scipy here are not built on OpenBLAS")
    assert counts == [2] * len(counts)

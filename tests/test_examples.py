"""The example configuration and the bundled data the README points to are valid."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.config import load_config
from pipeline.stages import STAGES

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = {s.config_section: s.config_type for s in STAGES}


def test_example_config_loads_and_equals_the_defaults() -> None:
    config = load_config(ROOT / "examples" / "config.toml", SECTIONS)
    for section, config_type in SECTIONS.items():
        # The example spells out defaults: it must not drift from the code.
        assert dataclasses.asdict(config[section]) == dataclasses.asdict(config_type()), section


def test_bundled_data_is_present_and_small() -> None:
    data = ROOT / "examples" / "data"
    for name in ("cmu/01_01.c3d", "cmu/01.asf", "cmu/01_01.amc",
                 "hdm05/HDM_mm_01-02_03_120.c3d", "PROVENANCE.md"):
        assert (data / name).is_file(), name
    total_mb = sum(p.stat().st_size for p in data.rglob("*") if p.is_file()) / 2**20
    assert total_mb < 20.0  # the repository's data budget

"""Run configuration: TOML sections -> frozen config dataclasses, errors that name the key."""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
from stand_in_stages import STAGES, OffsetConfig, ScaleConfig

from mocap.errors import ConfigError
from pipeline.config import config_to_dict, describe_type, load_config, parse_override

SECTIONS = {s.config_section: s.config_type for s in STAGES}


class Method(enum.Enum):
    IK = "ik"
    PHYSICS = "physics"


@dataclass(frozen=True, kw_only=True)
class RichConfig:
    rate_hz: float = 120.0
    iterations: int = 10
    strict: bool = False
    method: Method = Method.PHYSICS
    solver: Literal["lm", "gn"] = "lm"
    floor_m: float | None = None
    names: tuple[str, ...] = ()
    weights: Mapping[str, float] = field(default_factory=dict)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "run.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_file_sections_become_frozen_configs_with_defaults_elsewhere(tmp_path: Path) -> None:
    path = write(tmp_path, """
[scale]
factor = 3
tags = ["a", "b"]

[offset]
mode = "subtract"
weights = { LFHD = 2, RFHD = 0.5 }
window = [1, 4]
""")
    cfg = load_config(path, SECTIONS)
    assert cfg["scale"] == ScaleConfig(factor=3.0, tags=("a", "b"))
    assert isinstance(cfg["scale"].factor, float)  # int accepted for a float, stored as float
    assert cfg["offset"].weights == {"LFHD": 2.0, "RFHD": 0.5}
    assert cfg["offset"].window == (1, 4)
    assert cfg["export"] == SECTIONS["export"]()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg["scale"].factor = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg["extra"] = 1  # type: ignore[index]


def test_unknown_section_names_the_valid_sections(tmp_path: Path) -> None:
    path = write(tmp_path, "[simulat]\nmethod = 'ik'\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path, SECTIONS)
    msg = str(exc.value)
    assert "[simulat]" in msg and str(path) in msg
    assert "export, offset, scale" in msg


def test_unknown_key_names_the_key_and_the_valid_keys_with_types(tmp_path: Path) -> None:
    path = write(tmp_path, "[offset]\noffset = 2.0\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path, SECTIONS)
    msg = str(exc.value)
    assert "offset.offset" in msg
    for expected in ("offset_m (float)", "mode (one of 'add', 'subtract')",
                     "weights (Mapping[str, float])", "window (tuple[int, int])"):
        assert expected in msg


@pytest.mark.parametrize(("section", "text", "key", "wanted"), [
    ("scale", "factor = 'big'", "scale.factor", "float"),
    ("scale", "factor = true", "scale.factor", "float"),
    ("scale", "tags = 'a'", "scale.tags", "tuple[str, ...]"),
    ("scale", "tags = [1, 2]", "scale.tags", "tuple[str, ...]"),
    ("offset", "mode = 'multiply'", "offset.mode", "one of 'add', 'subtract'"),
    ("offset", "weights = { LFHD = 'x' }", "offset.weights", "Mapping[str, float]"),
    ("offset", "window = [1, 2, 3]", "offset.window", "tuple[int, int]"),
    ("offset", "window = [1.5, 2]", "offset.window", "tuple[int, int]"),
    ("export", "decimals = 2.0", "export.decimals", "int"),
])
def test_wrong_type_names_key_and_type(tmp_path: Path, section: str, text: str, key: str,
                                       wanted: str) -> None:
    path = write(tmp_path, f"[{section}]\n{text}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path, SECTIONS)
    assert key in str(exc.value)
    assert f"must be {wanted}" in str(exc.value)


def test_validation_in_post_init_becomes_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"\[scale\].*factor must be finite and non-zero"):
        load_config({"scale": {"factor": 0.0}}, SECTIONS)


def test_unreadable_and_invalid_toml_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(tmp_path / "absent.toml", SECTIONS)
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[scale\nfactor = 1"), SECTIONS)


def test_overrides_win_over_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "[scale]\nfactor = 3.0\n[offset]\nweights = { A = 1.0 }\n")
    cfg = load_config(path, SECTIONS, ["scale.factor=5", "offset.mode=subtract",
                                       "offset.weights.B=2.5", "scale.tags=['x']"])
    assert cfg["scale"].factor == 5.0
    assert cfg["scale"].tags == ("x",)
    assert cfg["offset"].mode == "subtract"  # a bare word is taken as a string
    assert cfg["offset"].weights == {"A": 1.0, "B": 2.5}
    assert load_config(path, SECTIONS)["scale"].factor == 3.0


@pytest.mark.parametrize("text", ["factor=2", "scale.=2", ".factor=2", "scale.factor"])
def test_malformed_override_says_the_form(text: str) -> None:
    with pytest.raises(ConfigError, match="SECTION.KEY=VALUE"):
        parse_override(text)


def test_override_errors_name_key() -> None:
    with pytest.raises(ConfigError, match="unknown section 'simulate'"):
        load_config(None, SECTIONS, ["simulate.method=ik"])
    with pytest.raises(ConfigError, match=r"scale\.factr.*factor \(float\)"):
        load_config(None, SECTIONS, ["scale.factr=2"])
    with pytest.raises(ConfigError, match="scale.factor must be float; got 'abc'"):
        load_config(None, SECTIONS, ["scale.factor=abc"])


def test_rich_types_enum_optional_literal() -> None:
    cfg = load_config({"rich": {"method": "ik", "floor_m": 0, "solver": "gn", "strict": True,
                                "iterations": 3}}, {"rich": RichConfig})["rich"]
    assert cfg.method is Method.IK and cfg.floor_m == 0.0 and isinstance(cfg.floor_m, float)
    assert cfg.solver == "gn" and cfg.strict is True and cfg.iterations == 3
    with pytest.raises(ConfigError, match="rich.method must be one of 'ik', 'physics'"):
        load_config({"rich": {"method": "fem"}}, {"rich": RichConfig})
    with pytest.raises(ConfigError, match="rich.iterations must be int"):
        load_config({"rich": {"iterations": True}}, {"rich": RichConfig})
    assert describe_type(float | None) == "float or none"


def test_config_to_dict_is_canonical_asdict() -> None:
    a = OffsetConfig(offset_m=2, weights={"B": 1.0, "A": 2}, window=(1, 2))
    b = load_config({"offset": {"offset_m": 2.0, "weights": {"A": 2.0, "B": 1.0},
                                "window": [1, 2]}}, SECTIONS)["offset"]
    da, db = config_to_dict(a), config_to_dict(b)
    assert da == db
    assert isinstance(da["offset_m"], float) and isinstance(da["weights"]["A"], float)
    assert da["window"] == [1, 2]
    plain = config_to_dict(ScaleConfig(factor=1.5, tags=("t",)))
    assert plain == {"factor": 1.5, "tags": ["t"]}
    assert config_to_dict(RichConfig())["method"] == "physics"
    with pytest.raises(ConfigError):
        config_to_dict({"factor": 1.0})


def test_a_subject_table_gives_the_estimate_its_measurements(tmp_path: Path) -> None:
    import estimate

    path = tmp_path / "run.toml"
    path.write_text("[subject]\nLKneeWidth = 0.102\nLLegLength = 0.86\n")
    config = load_config(path, {"estimate": estimate.EstimateConfig})
    assert dict(config["estimate"].subject) == {"LKneeWidth": 0.102, "LLegLength": 0.86}
    path.write_text("[subject]\nLKneeWidth = 102\n")
    with pytest.raises(ConfigError, match="millimetres"):
        load_config(path, {"estimate": estimate.EstimateConfig})
    path.write_text("[subject]\nLKneeWidth = 0.1\n[estimate]\nsubject = { LKneeWidth = 0.1 }\n")
    with pytest.raises(ConfigError, match="once"):
        load_config(path, {"estimate": estimate.EstimateConfig})


def test_a_commands_defaults_yield_to_the_file_and_the_overrides(tmp_path: Path) -> None:
    defaults = {"scale": {"factor": 5.0, "not_a_key": 1}, "nosuch": {"x": 1}}
    assert load_config(None, SECTIONS, (), defaults)["scale"].factor == 5.0
    path = write(tmp_path, "[scale]\nfactor = 3.0\n")
    assert load_config(path, SECTIONS, (), defaults)["scale"].factor == 3.0
    assert load_config(None, SECTIONS, ["scale.factor=4"], defaults)["scale"].factor == 4.0

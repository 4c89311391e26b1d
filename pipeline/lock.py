"""`OUT/run.lock.json`: what a run used and produced, stage by stage (schema 1).

Form:

    {
      "schema": 1,
      "versions": {"numpy": "2.4.6", ...},
      "stages": [
        {"name": "estimate", "key": "<sha256>", "version": 1, "config_section": "estimate",
         "config": {...},
         "inputs": {"trial": {"files": [{"path": "a.c3d", "sha256": "..."}],
                              "params": {"units": null, "up": null}},
                    ...},
         "output_hash": "<sha256>"},
        {"name": "retarget", ..., "inputs": {"estimate": {"stage_key": "<sha256>"}, ...}}
      ],
      "this_run": {"total_s": 1.2,
                   "stages": {"estimate": {"cache_hit": false, "seconds": 1.1,
                                           "lock_wait_s": 0.0}}}
    }

Everything outside `this_run` is a function of the inputs and config: two runs of the same
inputs and config write identical files once `this_run` (timings, cache hits) is dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap._frozen import frozen_mapping
from mocap.errors import FileFormatError
from mocap.io.artifact import load_json, save_json

__all__ = [
    "LOCK_NAME",
    "LOCK_SCHEMA",
    "LockedStage",
    "RunLock",
    "StageTiming",
    "read_lock",
    "write_lock",
]

LOCK_SCHEMA = 1
LOCK_NAME = "run.lock.json"
_HEX = set("0123456789abcdef")


def _is_hash(value: Any) -> bool:
    return isinstance(value, str) and len(value) == 64 and set(value) <= _HEX


@dataclass(frozen=True)
class LockedStage:
    """One stage of a run: its key, what went in, what came out.

    Attributes:
        name: stage name.
        key: the cache key (sha256 hex).
        version: the stage's STAGE_VERSION.
        config_section: the TOML section its config came from.
        config: that config as plain data.
        inputs: dependency name -> `{"stage_key": key}` (an upstream stage) or
            `{"files": [{"path", "sha256"}], "params": {...}}` (a run input).
        output_hash: sha256 over the artifact bytes, exported files and entry meta.
    """

    name: str
    key: str
    version: int
    config_section: str
    config: Mapping[str, Any]
    inputs: Mapping[str, Mapping[str, Any]]
    output_hash: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "config", frozen_mapping(self.config))
        object.__setattr__(self, "inputs", frozen_mapping(
            {k: frozen_mapping(v) for k, v in self.inputs.items()}))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "key": self.key, "version": self.version,
                "config_section": self.config_section, "config": _thaw(self.config),
                "inputs": _thaw(self.inputs), "output_hash": self.output_hash}


@dataclass(frozen=True)
class StageTiming:
    """What happened to one stage in this particular run (not part of the reproducible part)."""

    cache_hit: bool
    seconds: float
    lock_wait_s: float = 0.0


@dataclass(frozen=True)
class RunLock:
    """The parsed lock file; `stages` in run order."""

    stages: tuple[LockedStage, ...]
    versions: Mapping[str, str]
    timings: Mapping[str, StageTiming] = field(default_factory=dict)
    total_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "stages", tuple(self.stages))
        object.__setattr__(self, "versions", frozen_mapping(self.versions))
        object.__setattr__(self, "timings", frozen_mapping(self.timings))

    def stage(self, name: str) -> LockedStage | None:
        for s in self.stages:
            if s.name == name:
                return s
        return None

    def stable_dict(self) -> dict[str, Any]:
        """The reproducible part: equal for equal inputs and config."""
        return {"schema": LOCK_SCHEMA, "versions": dict(self.versions),
                "stages": [s.to_dict() for s in self.stages]}

    def to_dict(self) -> dict[str, Any]:
        doc = self.stable_dict()
        doc["this_run"] = {
            "total_s": self.total_s,
            "stages": {n: {"cache_hit": t.cache_hit, "seconds": t.seconds,
                           "lock_wait_s": t.lock_wait_s} for n, t in self.timings.items()},
        }
        return doc

    @classmethod
    def from_dict(cls, doc: Any, source: str = LOCK_NAME) -> RunLock:
        """Parse and check a lock document; raises FileFormatError naming `source`."""
        def bad(msg: str) -> FileFormatError:
            return FileFormatError(f"{source}: {msg}")

        if not isinstance(doc, Mapping):
            raise bad("not a JSON object")
        if doc.get("schema") != LOCK_SCHEMA:
            raise bad(f"lock schema {doc.get('schema')!r}; this version reads {LOCK_SCHEMA}")
        unknown = sorted(set(doc) - {"schema", "versions", "stages", "this_run"})
        if unknown:
            raise bad(f"unknown keys {unknown}; valid: schema, stages, this_run, versions")
        versions = doc.get("versions")
        if not isinstance(versions, Mapping) or \
                not all(isinstance(v, str) for v in versions.values()):
            raise bad("'versions' must map library names to version strings")
        raw_stages = doc.get("stages")
        if not isinstance(raw_stages, list):
            raise bad("'stages' must be a list")
        stages = []
        for i, s in enumerate(raw_stages):
            where = f"stages[{i}]"
            if not isinstance(s, Mapping):
                raise bad(f"{where} is not an object")
            need = {"name": str, "key": str, "version": int, "config_section": str,
                    "config": Mapping, "inputs": Mapping, "output_hash": str}
            for k, t in need.items():
                if not isinstance(s.get(k), t) or (t is int and isinstance(s.get(k), bool)):
                    raise bad(f"{where}.{k} must be {t.__name__}; got {s.get(k)!r}")
            extra = sorted(set(s) - set(need))
            if extra:
                raise bad(f"{where} has unknown keys {extra}; valid: {sorted(need)}")
            if not _is_hash(s["key"]) or not _is_hash(s["output_hash"]):
                raise bad(f"{where} ({s['name']}): key and output_hash must be sha256 hex")
            for dep, rec in s["inputs"].items():
                _check_input(rec, f"{where}.inputs.{dep}", bad)
            stages.append(LockedStage(s["name"], s["key"], s["version"], s["config_section"],
                                      s["config"], s["inputs"], s["output_hash"]))
        names = [s.name for s in stages]
        if len(set(names)) != len(names):
            raise bad(f"stage names repeat: {names}")
        timings: dict[str, StageTiming] = {}
        total_s = 0.0
        run = doc.get("this_run", {})
        if not isinstance(run, Mapping):
            raise bad("'this_run' must be an object")
        total_s = run.get("total_s", 0.0)
        if not isinstance(total_s, int | float) or isinstance(total_s, bool):
            raise bad("this_run.total_s must be a number")
        for name, t in (run.get("stages") or {}).items():
            if not isinstance(t, Mapping) or not isinstance(t.get("cache_hit"), bool) or \
                    not isinstance(t.get("seconds"), int | float):
                raise bad(f"this_run.stages.{name} needs cache_hit (bool) and seconds")
            timings[name] = StageTiming(t["cache_hit"], float(t["seconds"]),
                                        float(t.get("lock_wait_s", 0.0)))
        return cls(tuple(stages), dict(versions), timings, float(total_s))


def _check_input(rec: Any, where: str, bad: Any) -> None:
    if not isinstance(rec, Mapping):
        raise bad(f"{where} is not an object")
    if "stage_key" in rec:
        if set(rec) != {"stage_key"} or not _is_hash(rec["stage_key"]):
            raise bad(f"{where}: an upstream input is {{\"stage_key\": <sha256>}}")
        return
    if set(rec) != {"files", "params"} or not isinstance(rec["files"], list) or \
            not isinstance(rec["params"], Mapping):
        raise bad(f"{where}: a run input is {{\"files\": [...], \"params\": {{...}}}}")
    for f in rec["files"]:
        if not isinstance(f, Mapping) or not isinstance(f.get("path"), str) or \
                not _is_hash(f.get("sha256")):
            raise bad(f"{where}: each file is {{\"path\": str, \"sha256\": <sha256>}}")


def _thaw(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_thaw(v) for v in value]
    return value


def read_lock(path: str | Path) -> RunLock:
    """Read and validate a run.lock.json (a folder means `<folder>/run.lock.json`)."""
    path = Path(path)
    if path.is_dir():
        path = path / LOCK_NAME
    return RunLock.from_dict(load_json(path), str(path))


def write_lock(path: str | Path, lock: RunLock) -> Path:
    """Write the lock atomically; returns the file written."""
    path = Path(path)
    if path.is_dir():
        path = path / LOCK_NAME
    save_json(path, lock.to_dict())
    return path

"""The generic step runner: stage definitions in, cached results and `OUT/run.lock.json` out.

A run is a list of `StageDef`s in dependency order plus named `RunInput`s (the marker trial,
the marker set, the character). For each stage the engine computes its key from its own config
section, its version, the keys of its upstream stages and the content hashes of the run inputs
it reads, plus library versions. A cached entry with that key is used as is; otherwise the
stage's inputs are built from upstream outputs (loaded from the cache only when needed) and
the stage runs, its result stored atomically under the key's lock. A stage that writes files
(export) writes them into a staging folder; they are kept in its entry and copied into OUT,
each file atomically. The run ends by writing `OUT/run.lock.json`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mocap._frozen import frozen_mapping
from mocap.errors import (
    CacheError,
    FileFormatError,
    MarionetteError,
    PipelineError,
    format_choices,
)
from mocap.io.artifact import save_json
from mocap.io.atomic import atomic_copy
from mocap.report import Figure
from pipeline.cache import (
    TMP_PREFIX,
    Cache,
    Entry,
    cache_key,
    canonical_json,
    jsonable,
    library_versions,
    resolve_cache_dir,
)
from pipeline.config import config_to_dict
from pipeline.lock import LOCK_NAME, LockedStage, RunLock, StageTiming, read_lock, write_lock

__all__ = [
    "RunInput",
    "RunResult",
    "StageDef",
    "StageResult",
    "StageStatus",
    "load_output",
    "run",
    "status",
]

log = logging.getLogger(__name__)

REPORT_NAME = "report.json"  # every stage's report of the run, by stage name

Progress = Callable[[str], contextlib.AbstractContextManager[Any]]


class ArtifactReader(Protocol):
    """What `StageDef.output_type` must do: rebuild an output from its cached artifact."""

    def from_artifact(self, arrays: Mapping[str, np.ndarray], doc: Any) -> Any: ...


@dataclass(frozen=True)
class StageDef:
    """How the engine runs one stage.

    Attributes:
        name: stage name (also its cache folder): letters, digits, `_`, `-`.
        version: the stage's STAGE_VERSION, bumped by hand when its results change.
        config_section: the TOML section of its config (`[simulate]`).
        config_type: its frozen config dataclass (instances feed the key via asdict).
        depends_on: names of upstream stages and run inputs it reads, e.g.
            `("estimate", "trial", "character")`. Only these reach `build_inputs`.
        build_inputs: `build_inputs(deps) -> Inputs`, where deps maps each name of
            `depends_on` to the upstream output or the loaded run input.
        run: `run(inputs, config) -> (output, report)`; for a stage that writes files,
            `run(inputs, config, out_dir) -> (output, report)` where out_dir is an empty staging
            folder whose contents end up in OUT. Outputs have `to_artifact()` (or are None for
            a file-writing stage), reports `to_dict()` (or are dicts, or None).
        output_type: the output class, whose `from_artifact(arrays, doc)` reloads a cached
            output (or any object with that method, e.g. one that imports the class on first
            use); None only for a file-writing stage (nothing downstream reads it).
        writes_files: True for export, the one kind of stage allowed to write into OUT.
        debug_images: optional `debug_images(output) -> {name: image}` for `marionette show`
            (uint8 images, H x W or H x W x 3 BGR).
        headline: optional `headline(report) -> tuple[Figure, ...]`: the stage's fixed, named
            figures, read from its report as stored (`mocap.report`); the run summary and the
            batch summary show them. The engine itself does not call it.
    """

    name: str
    version: int
    config_section: str
    config_type: type[Any]
    depends_on: tuple[str, ...]
    build_inputs: Callable[[Mapping[str, Any]], Any]
    run: Callable[..., tuple[Any, Any]]
    output_type: type[Any] | ArtifactReader | None = None
    writes_files: bool = False
    debug_images: Callable[[Any], Mapping[str, np.ndarray]] | None = None
    headline: Callable[[Mapping[str, Any]], tuple[Figure, ...]] | None = None

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name) or \
                self.name.startswith(("-", ".")):
            raise PipelineError(f"stage name {self.name!r}: use letters, digits, '_' and '-'")
        if not isinstance(self.version, int) or isinstance(self.version, bool) or \
                self.version < 0:
            raise PipelineError(f"stage {self.name!r}: version must be an int >= 0; got "
                                f"{self.version!r}")
        if not dataclasses.is_dataclass(self.config_type):
            raise PipelineError(f"stage {self.name!r}: config_type must be a dataclass")
        object.__setattr__(self, "depends_on", tuple(self.depends_on))
        if self.output_type is None and not self.writes_files:
            raise PipelineError(f"stage {self.name!r}: output_type (with from_artifact) is "
                                "required unless the stage writes files")


@dataclass(frozen=True)
class RunInput:
    """A run-level input: what stages read besides upstream outputs.

    Attributes:
        name: the name stages list in `depends_on` ("trial", "marker_set", "character").
        load: `load() -> object`, called only when a stage that reads it must run.
        files: files whose content enters the keys (hashed, memoised by size and mtime).
        params: other JSON-able facts that change what `load` returns (units, up axis, the
            name of a built-in), which enter the keys too.
    """

    name: str
    load: Callable[[], Any]
    files: tuple[Path, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "files", tuple(Path(f) for f in self.files))
        object.__setattr__(self, "params",
                           frozen_mapping(jsonable(dict(self.params), f"input {self.name}")))


@dataclass(frozen=True)
class StageResult:
    """What happened to one stage of a run.

    Attributes:
        name: stage name.
        key: its cache key.
        cache_hit: True when the result came from the cache (also after waiting for another
            process that computed it).
        seconds: wall time spent on the stage in this run [s] (loading or computing).
        lock_wait_s: time spent waiting for another process holding the key's lock [s].
        report: the stage report as stored (`report.to_dict()`, non-finite floats as None).
        output_hash: sha256 over the entry's artifact, files and meta (not its timings or
            report).
    """

    name: str
    key: str
    cache_hit: bool
    seconds: float
    lock_wait_s: float
    report: Mapping[str, Any]
    output_hash: str


@dataclass(frozen=True)
class RunResult:
    """The outcome of `run`: one StageResult per stage that ran, in order."""

    stages: tuple[StageResult, ...]
    out_dir: Path
    lock_path: Path
    cache_dir: Path

    @property
    def executed(self) -> tuple[str, ...]:
        """Names of the stages that were computed (not taken from the cache)."""
        return tuple(s.name for s in self.stages if not s.cache_hit)

    def __getitem__(self, name: str) -> StageResult:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(f"stage {name!r} did not run; ran: {[s.name for s in self.stages]}")


@dataclass(frozen=True)
class StageStatus:
    """Whether `run` would take a stage from the cache (fresh) or compute it, and why."""

    name: str
    key: str
    fresh: bool
    reasons: tuple[str, ...] = ()


# --- planning -------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Planned:
    stage: StageDef
    config: Any
    config_dict: Mapping[str, Any]
    key: str
    key_inputs: Mapping[str, Any]    # fingerprints that entered the key (no paths)
    lock_inputs: Mapping[str, Any]   # the same with file paths, for run.lock.json


def _check_stages(stages: Sequence[StageDef]) -> None:
    seen: set[str] = set()
    sections: set[str] = set()
    for s in stages:
        if s.name in seen:
            raise PipelineError(f"two stages are named {s.name!r}")
        if s.config_section in sections:
            raise PipelineError(f"two stages use config section [{s.config_section}]")
        seen.add(s.name)
        sections.add(s.config_section)


def _select(stages: Sequence[StageDef], until: str | None) -> list[StageDef]:
    names = [s.name for s in stages]
    if until is None:
        return list(stages)
    if until not in names:
        raise PipelineError(f"--until {until!r}: no such stage; stages: {', '.join(names)}")
    by_name = {s.name: s for s in stages}
    wanted: set[str] = set()
    todo = [until]
    while todo:
        n = todo.pop()
        if n in wanted:
            continue
        wanted.add(n)
        todo.extend(d for d in by_name[n].depends_on if d in by_name)
    # A file-writing stage (export) comes along whenever every stage it reads is selected, so
    # `--until estimate` still writes the actor's files.
    for s in stages:
        stage_deps = [d for d in s.depends_on if d in by_name]
        if s.writes_files and stage_deps and all(d in wanted for d in stage_deps):
            wanted.add(s.name)
    return [s for s in stages if s.name in wanted]


def _check_force(stages: Sequence[StageDef], force: Iterable[str]) -> set[str]:
    names = [s.name for s in stages]
    forced = set(force)
    if "all" in forced:
        return set(names)
    unknown = sorted(forced - set(names))
    if unknown:
        raise PipelineError(f"--force {unknown[0]!r}: no such stage; stages: "
                            f"{', '.join(names)} (or 'all')")
    return forced


def _plan(stages: Sequence[StageDef], selected: Sequence[StageDef],
          inputs: Mapping[str, RunInput], configs: Mapping[str, Any], cache: Cache,
          versions: Mapping[str, str]) -> list[_Planned]:
    keys: dict[str, str] = {}
    order = {s.name: i for i, s in enumerate(stages)}
    by_name = {s.name: s for s in stages}
    file_fps: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {}
    planned = []
    for stage in selected:
        cfg = configs.get(stage.config_section)
        if cfg is None:
            try:
                cfg = stage.config_type()
            except (TypeError, ValueError, MarionetteError) as exc:
                raise PipelineError(f"stage {stage.name!r} has no [{stage.config_section}] "
                                    f"config and no defaults: {exc}") from None
        if not isinstance(cfg, stage.config_type):
            raise PipelineError(
                f"config [{stage.config_section}] is a {type(cfg).__name__}; stage "
                f"{stage.name!r} needs a {stage.config_type.__name__}")
        cfg_dict = jsonable(config_to_dict(cfg), f"[{stage.config_section}]")
        key_inputs: dict[str, Any] = {}
        lock_inputs: dict[str, Any] = {}
        for dep in stage.depends_on:
            if dep in order:
                if order[dep] >= order[stage.name]:
                    raise PipelineError(f"stage {stage.name!r} depends on {dep!r}, which comes "
                                        "after it; list stages in dependency order")
                if by_name[dep].output_type is None:
                    raise PipelineError(f"stage {stage.name!r} depends on {dep!r}, which "
                                        "writes files and has no output to read")
                key_inputs[dep] = lock_inputs[dep] = {"stage_key": keys[dep]}
            elif dep in inputs:
                if dep not in file_fps:
                    file_fps[dep] = _fingerprint(inputs[dep], cache)
                key_inputs[dep], lock_inputs[dep] = file_fps[dep]
            else:
                raise PipelineError(
                    f"stage {stage.name!r} needs input {dep!r}, which this run was not given; "
                    f"inputs given: {format_choices(inputs)}")
        key = cache_key(stage.name, stage.version, cfg_dict, key_inputs, versions)
        keys[stage.name] = key
        planned.append(_Planned(stage, cfg, cfg_dict, key, key_inputs, lock_inputs))
    cache.file_hashes.save()
    return planned


def _fingerprint(inp: RunInput, cache: Cache) -> tuple[dict[str, Any], dict[str, Any]]:
    hashes = []
    for path in inp.files:
        try:
            hashes.append(cache.file_hashes.sha256(path))
        except OSError as exc:
            raise FileFormatError(
                f"input {inp.name!r}: cannot read {path}: {exc.strerror}") from None
    params = dict(inp.params)
    return ({"sha256": hashes, "params": params},
            {"files": [{"path": str(p), "sha256": h} for p, h in zip(inp.files, hashes,
                                                                      strict=True)],
             "params": params})


def _as_mapping(inputs: Mapping[str, RunInput] | Sequence[RunInput]) -> dict[str, RunInput]:
    if isinstance(inputs, Mapping):
        return dict(inputs)
    out: dict[str, RunInput] = {}
    for inp in inputs:
        if inp.name in out:
            raise PipelineError(f"two run inputs are named {inp.name!r}")
        out[inp.name] = inp
    return out


# --- running --------------------------------------------------------------------------------

def _report_dict(report: Any, stage: str) -> Any:
    if report is None:
        return {}
    if hasattr(report, "to_dict"):
        return report.to_dict()
    if isinstance(report, Mapping):
        return dict(report)
    raise PipelineError(f"stage {stage!r} returned a report without to_dict(): {report!r}")


def _install(entry: Entry, out_dir: Path) -> None:
    """Copy an entry's files into OUT, each file atomically (no half-written file in OUT)."""
    src_root = entry.files_dir
    if not src_root.is_dir():
        return
    for src in sorted(src_root.rglob("*")):
        if not src.is_file():
            continue
        atomic_copy(src, out_dir / src.relative_to(src_root))


class _Run:
    """One run's state: loaded inputs, loaded outputs, entries."""

    def __init__(self, planned: Sequence[_Planned], inputs: Mapping[str, RunInput],
                 cache: Cache, versions: Mapping[str, str], forced: set[str]) -> None:
        self.planned = {p.stage.name: p for p in planned}
        self.inputs = inputs
        self.cache = cache
        self.versions = versions
        self.forced = forced
        self.loaded_inputs: dict[str, Any] = {}
        self.outputs: dict[str, Any] = {}
        self.entries: dict[str, Entry] = {}

    def downstream(self, name: str) -> set[str]:
        """The planned stages that depend on `name`, directly or through others."""
        below: set[str] = set()
        frontier = {name}
        while frontier:
            frontier = {n for n, p in self.planned.items()
                        if n not in below and frontier & set(p.stage.depends_on)}
            below |= frontier
        return below

    def dep_value(self, name: str) -> Any:
        if name in self.planned:
            return self.output(name)
        if name not in self.loaded_inputs:
            self.loaded_inputs[name] = self.inputs[name].load()
        return self.loaded_inputs[name]

    def output(self, name: str) -> Any:
        """The output of an earlier stage of this run, loading it from its entry if needed."""
        if name in self.outputs:
            return self.outputs[name]
        p = self.planned[name]
        entry = self.entries[name]
        try:
            arrays, doc = entry.load_artifact()
            assert p.stage.output_type is not None
            value = p.stage.output_type.from_artifact(arrays, doc)
        except (MarionetteError, KeyError, ValueError, TypeError) as exc:
            self.cache.remove_damaged(name, p.key, f"from_artifact failed: {exc!r}")
            self.entries[name], _, _ = self.compute(p)
            if name not in self.outputs:  # another process stored it meanwhile: load that
                return self.output(name)
            return self.outputs[name]
        self.outputs[name] = value
        return value

    def compute(self, p: _Planned) -> tuple[Entry, bool, float]:
        """Take the key's lock, then use an entry that appeared meanwhile or compute one.

        Returns (entry, computed, seconds waited for the lock).
        """
        stage, key = p.stage, p.key
        forced = stage.name in self.forced
        with self.cache.lock(stage.name, key) as waited_s:
            entry, damaged = self.cache.lookup(stage.name, key)
            if entry is not None and not forced:
                return entry, False, waited_s
            if damaged is not None:
                self.cache.remove_damaged(stage.name, key, damaged)
            previous = entry
            deps = {d: self.dep_value(d) for d in stage.depends_on}
            t0 = time.perf_counter()
            stage_inputs = stage.build_inputs(deps)
            t1 = time.perf_counter()
            staging = None
            try:
                if stage.writes_files:
                    parent = self.cache.entry_dir(stage.name, key).parent
                    staging = Path(tempfile.mkdtemp(dir=parent,
                                                    prefix=f"{TMP_PREFIX}{key}-staging-"))
                    output, report = stage.run(stage_inputs, p.config, staging)
                else:
                    output, report = stage.run(stage_inputs, p.config)
                t2 = time.perf_counter()
                if output is None:
                    if not stage.writes_files:
                        raise PipelineError(f"stage {stage.name!r} returned no output")
                    arrays, doc = {}, None
                else:
                    arrays, doc = output.to_artifact()
                meta = {"version": stage.version, "config_section": stage.config_section,
                        "config": p.config_dict, "inputs": p.key_inputs,
                        "report": _report_dict(report, stage.name),
                        "versions": dict(self.versions),
                        "timings": {"build_inputs_s": t1 - t0, "run_s": t2 - t1,
                                    "created_unix_s": time.time()}}
                entry = self.cache.write(stage.name, key, arrays, doc, meta, staging,
                                         replace=previous is not None)
            finally:
                if staging is not None:
                    shutil.rmtree(staging, ignore_errors=True)
            if previous is not None and previous.output_hash != entry.output_hash:
                # The stages downstream were keyed on the old result: recompute them too, so
                # none of them serves an entry built on the output just replaced.
                below = self.downstream(stage.name)
                log.warning("stage %s recomputed (forced) gave a different result than its "
                            "cached entry: it is not deterministic, or its version was not "
                            "bumped after a change; recomputing what depends on it too (%s)",
                            stage.name, ", ".join(sorted(below)) or "nothing")
                self.forced |= below
            if output is not None:
                self.outputs[stage.name] = output
            return entry, True, waited_s


def run(inputs: Mapping[str, RunInput] | Sequence[RunInput],
        config: Mapping[str, Any] | None = None, *, out_dir: str | Path,
        stages: Sequence[StageDef], cache_dir: str | Path | None = None,
        until: str | None = None, force: Iterable[str] = (),
        progress: Progress | None = None) -> RunResult:
    """Run the stages (cached), copy exported files into OUT and write OUT/run.lock.json.

    Args:
        inputs: the run inputs (by name, or a sequence of RunInput).
        config: config section -> config instance (`load_config`); missing sections use the
            config class's defaults.
        out_dir: OUT, where exported files and run.lock.json go.
        stages: the stage definitions in dependency order (the registry's `STAGES`,
            e.g. `pipeline.stages.STAGES`; the engine imports no registry itself).
        cache_dir: the cache root (default: $MARIONETTE_CACHE, else ./.marionette/cache).
        until: run only this stage and the stages it depends on.
        force: stage names to recompute even when cached ("all" for every stage).
        progress: `progress(stage_name)` -> context manager shown around each stage
            (e.g. `pipeline.progress.stage_progress`); its value's `set(word)` names the outcome.

    Returns:
        A RunResult: per stage its key, hit or miss, time and report.

    Raises:
        PipelineError: unknown --until/--force stage, missing input, bad stage list.
        MarionetteError: whatever a stage or an input loader raises for bad input.
    """
    all_stages = tuple(stages)
    _check_stages(all_stages)
    selected = _select(all_stages, until)
    forced = _check_force(all_stages, force)
    inputs_map = _as_mapping(inputs)
    cache = Cache(resolve_cache_dir(cache_dir))
    cache.ensure_root()
    versions = library_versions(cache.root)
    t_run = time.perf_counter()
    planned = _plan(all_stages, selected, inputs_map, dict(config or {}), cache, versions)
    state = _Run(planned, inputs_map, cache, versions, forced)
    out = Path(out_dir)
    results = []
    for p in planned:
        name = p.stage.name
        cm = progress(name) if progress is not None else contextlib.nullcontext()
        with cm as line:
            t0 = time.perf_counter()
            entry = None
            waited_s = 0.0
            if name not in forced:
                entry, damaged = cache.lookup(name, p.key)
                if damaged is not None:
                    entry = None  # compute() removes it under the lock
            if entry is None:
                entry, computed, waited_s = state.compute(p)
            else:
                computed = False
            state.entries[name] = entry
            if p.stage.writes_files:
                out.mkdir(parents=True, exist_ok=True)
                _install(entry, out)
            seconds = time.perf_counter() - t0
            if line is not None and hasattr(line, "set"):
                line.set("done" if computed else "cached")
        results.append(StageResult(name, p.key, not computed, seconds, waited_s,
                                   frozen_mapping(entry.report), entry.output_hash))
    lock = RunLock(
        stages=tuple(LockedStage(p.stage.name, p.key, p.stage.version, p.stage.config_section,
                                 p.config_dict, p.lock_inputs, r.output_hash)
                     for p, r in zip(planned, results, strict=True)),
        versions=versions,
        timings={r.name: StageTiming(r.cache_hit, r.seconds, r.lock_wait_s) for r in results},
        total_s=time.perf_counter() - t_run,
    )
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / REPORT_NAME, {r.name: jsonable(dict(r.report), r.name) for r in results})
    lock_path = write_lock(out / LOCK_NAME, lock)
    return RunResult(tuple(results), out, lock_path, cache.root)


# --- status and loading ---------------------------------------------------------------------

def _same(a: Any, b: Any) -> bool:
    return canonical_json(jsonable(a, "")) == canonical_json(jsonable(b, ""))


def _stale_reasons(p: _Planned, prev: LockedStage | None, lock: RunLock | None,
                   versions: Mapping[str, str], upstream: set[str]) -> list[str]:
    if prev is None or lock is None:
        return ["not cached"]
    reasons = []
    if prev.version != p.stage.version:
        reasons.append("stage version changed")
    if not _same(prev.config, p.config_dict):
        reasons.append("config changed")
    for dep, rec in p.lock_inputs.items():
        old = prev.inputs.get(dep)
        if old is None:
            reasons.append(f"new input {dep!r}")
        elif dep in upstream:
            if old.get("stage_key") != rec["stage_key"]:
                reasons.append("upstream changed")
        else:
            old_hashes = [f.get("sha256") for f in old.get("files", [])]
            if old_hashes != [f["sha256"] for f in rec["files"]]:
                reasons.append("input file changed")
            if not _same(old.get("params", {}), rec["params"]):
                reasons.append("input options changed")
    if set(prev.inputs) - set(p.lock_inputs):
        reasons.append("inputs changed")
    if dict(lock.versions) != dict(versions):
        reasons.append("library versions changed")
    seen: set[str] = set()
    unique = [r for r in reasons if not (r in seen or seen.add(r))]  # type: ignore[func-returns-value]
    return unique or ["not cached"]


def status(inputs: Mapping[str, RunInput] | Sequence[RunInput],
           config: Mapping[str, Any] | None = None, *, out_dir: str | Path | None = None,
           stages: Sequence[StageDef], cache_dir: str | Path | None = None,
           until: str | None = None, force: Iterable[str] = ()) -> tuple[StageStatus, ...]:
    """Which stages `run` with these arguments would take from the cache, and why not.

    Reasons come from comparing each stage with its record in OUT/run.lock.json (when OUT
    has one): "config changed", "upstream changed", "input file changed", "input options
    changed", "stage version changed", "library versions changed"; "not cached" when the
    record matches (the cache was cleaned) or there is none; "forced"; "cached entry damaged".
    Nothing is computed or loaded; input files are hashed (memoised).
    """
    all_stages = tuple(stages)
    _check_stages(all_stages)
    selected = _select(all_stages, until)
    forced = _check_force(all_stages, force)
    inputs_map = _as_mapping(inputs)
    cache = Cache(resolve_cache_dir(cache_dir))
    with contextlib.suppress(CacheError):  # only the file-hash memo is written here
        cache.ensure_root()
    versions = library_versions(cache.root)
    planned = _plan(all_stages, selected, inputs_map, dict(config or {}), cache, versions)
    lock = None
    if out_dir is not None and (Path(out_dir) / LOCK_NAME).exists():
        lock = read_lock(Path(out_dir) / LOCK_NAME)
    upstream = {s.name for s in all_stages}
    result = []
    for p in planned:
        name = p.stage.name
        entry, damaged = cache.lookup(name, p.key)
        if name in forced:
            result.append(StageStatus(name, p.key, False, ("forced",)))
        elif entry is not None:
            result.append(StageStatus(name, p.key, True, ()))
        elif damaged is not None:
            result.append(StageStatus(name, p.key, False, ("cached entry damaged",)))
        else:
            prev = lock.stage(name) if lock is not None else None
            reasons = _stale_reasons(p, prev, lock, versions, upstream)
            result.append(StageStatus(name, p.key, False, tuple(reasons)))
    return tuple(result)


def load_output(stage: StageDef, key: str, cache_dir: str | Path | None = None) -> Any:
    """The cached output of `stage` under `key` (e.g. a key from OUT/run.lock.json).

    Raises:
        CacheError: there is no valid entry for the key.
    """
    cache = Cache(resolve_cache_dir(cache_dir))
    entry, damaged = cache.lookup(stage.name, key)
    if entry is None:
        why = f"its entry is damaged ({damaged})" if damaged else "it is not in the cache"
        raise CacheError(f"stage {stage.name!r} key {key[:12]}: {why} at {cache.root}; "
                            "run `marionette run` again to recompute it")
    if stage.output_type is None:
        raise PipelineError(f"stage {stage.name!r} has no output to load")
    arrays, doc = entry.load_artifact()
    return stage.output_type.from_artifact(arrays, doc)

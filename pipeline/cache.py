"""The content-addressed store: cache keys, entries, per-key locks and the file-hash memo.

An entry lives at `<root>/<stage>/<key[:2]>/<key>/` and holds

- `artifact.npz`: the stage output's arrays (`to_artifact`), plus the reserved array
  `__doc__` holding the output's JSON document (so NaN in it survives);
- `meta.json`: stage, key, version, config, input fingerprints, report, library versions, the
  sha256 of `artifact.npz` and of each exported file, and timings;
- `files/`: only for a stage that writes files (export): the files it wrote.

Entries are written into a temporary directory beside their final place and renamed into it,
so a reader sees a complete entry or none. A `<key>.lock` file (fcntl.flock) serialises
processes computing the same key. An entry that fails its checks is warned about, removed and
recomputed. Nothing is pickled.
"""

from __future__ import annotations

import contextlib
import enum
import errno
import fcntl
import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import CacheError, FileFormatError
from mocap.io.artifact import load_json, load_npz, save_json, save_npz
from mocap.io.atomic import atomic_write

__all__ = [
    "ARTIFACT_NAME",
    "CACHE_ENV",
    "DOC_ARRAY",
    "Cache",
    "Entry",
    "FileHashes",
    "cache_key",
    "canonical_json",
    "default_cache_dir",
    "jsonable",
    "library_versions",
    "output_hash",
    "resolve_cache_dir",
    "sha256_file",
]

log = logging.getLogger(__name__)

CACHE_ENV = "MARIONETTE_CACHE"
ARTIFACT_NAME = "artifact.npz"
META_NAME = "meta.json"
FILES_NAME = "files"
DOC_ARRAY = "__doc__"
META_SCHEMA = 1
TMP_PREFIX = ".tmp-"
FILE_HASHES_NAME = "file_hashes.json"
TAG_NAME = "CACHEDIR.TAG"
# The standard tag (https://bford.info/cachedir/): backup tools skip the folder, and `clean`
# refuses to delete a folder that does not carry it.
TAG_TEXT = ("Signature: 8a477f597d28d172789f06886806bc55\n"
            "# This file is a cache directory tag created by marionette.\n")
# Libraries whose versions enter every key: label -> module.
LIBRARIES = {"numpy": "numpy", "scipy": "scipy", "casadi": "casadi", "mujoco": "mujoco",
             "opencv": "cv2", "ezc3d": "ezc3d"}
# A file modified less than this long ago is hashed but not memoised: its mtime may not yet
# tell a later same-size rewrite apart (the "racy timestamp" problem git also guards against).
_RACY_WINDOW_NS = 2_000_000_000


# --- keys -----------------------------------------------------------------------------------

def canonical_json(payload: Any) -> str:
    """The one text form hashed into keys: sorted keys, no whitespace."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"))


def cache_key(stage: str, version: int, config: Mapping[str, Any],
              inputs: Mapping[str, Any], versions: Mapping[str, str]) -> str:
    """sha256 hex of the canonical JSON of everything a stage's result depends on.

    Args:
        stage: stage name.
        version: the stage's hand-bumped `STAGE_VERSION`.
        config: that stage's own config section, as `config_to_dict` gives it.
        inputs: dependency name -> fingerprint (`{"stage_key": ...}` for an upstream stage,
            `{"sha256": [...], "params": {...}}` for a run input).
        versions: library name -> version string (`library_versions()`).
    """
    payload = {"stage": stage, "version": int(version), "config": dict(config),
               "inputs": dict(inputs), "versions": dict(versions)}
    return hashlib.sha256(canonical_json(payload).encode("utf-8")).hexdigest()


LIBRARY_VERSIONS_NAME = "library_versions.json"
# 2: versions from the installed distributions' metadata (1 held imported `__version__`s,
# which differ for OpenCV: "5.1.0" against its wheel's "5.1.0.95").
_MEMO_SCHEMA = 2


# The distributions that install each library's module, most likely first: their recorded
# version is read from the installed metadata (a few ms) instead of importing the module
# (casadi and OpenCV cost over a second of imports that a run with a given skeleton and no
# preview does not otherwise pay).
DISTRIBUTIONS = {"numpy": ("numpy",), "scipy": ("scipy",), "casadi": ("casadi",),
                 "mujoco": ("mujoco",), "ezc3d": ("ezc3d",),
                 "cv2": ("opencv-contrib-python-headless", "opencv-python-headless",
                         "opencv-contrib-python", "opencv-python")}


def _import_version(module: str) -> str:
    """The installed distribution's version of `module` (`importlib.metadata`), else the
    imported module's `__version__`. One source per library whether or not it is imported
    yet, so a cache key never depends on the import order."""
    for dist in DISTRIBUTIONS.get(module, ()):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            return importlib.metadata.version(dist)
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return "not installed"
    return str(getattr(mod, "__version__", "unknown"))


def _module_stamp(module: str) -> list[Any] | None:
    """Where `module` would be imported from, and that file's (size, mtime_ns, inode), found
    without importing it; None when it is not installed."""
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    try:
        st = os.stat(spec.origin)
    except OSError:
        return None
    return [spec.origin, st.st_size, st.st_mtime_ns, st.st_ino]


@functools.cache
def _library_versions(memo_dir: Path | None) -> tuple[tuple[str, str], ...]:
    """The versions (`_import_version`), read once per installed file: the memo in
    `memo_dir` (the cache root) keeps each by the file it would be imported from."""
    memo_path = memo_dir / LIBRARY_VERSIONS_NAME if memo_dir is not None else None
    memo: dict[str, Any] = {}
    if memo_path is not None and memo_path.is_file():
        with contextlib.suppress(FileFormatError, OSError):
            doc = load_json(memo_path)
            if isinstance(doc, dict) and doc.get("schema") == _MEMO_SCHEMA and \
                    isinstance(doc.get("libraries"), dict):
                memo = dict(doc["libraries"])
    found, dirty = [], False
    for label, module in LIBRARIES.items():
        if memo_path is None:
            found.append((label, _import_version(module)))
            continue
        stamp = _module_stamp(module)
        rec = memo.get(module)
        if isinstance(rec, dict) and rec.get("stamp") == stamp and \
                isinstance(rec.get("version"), str):
            version = rec["version"]
        else:
            version = _import_version(module)
        found.append((label, version))
        if stamp is not None and rec != {"stamp": stamp, "version": version}:
            memo[module] = {"stamp": stamp, "version": version}
            dirty = True
    if dirty and memo_path is not None and memo_dir is not None and memo_dir.is_dir():
        try:  # a memo only: losing it costs import time, not correctness
            save_json(memo_path, {"schema": _MEMO_SCHEMA, "libraries": memo})
        except OSError as exc:
            log.warning("cannot write library-version memo %s: %s", memo_path, exc)
    return tuple(found)


def library_versions(memo_dir: str | Path | None = None) -> dict[str, str]:
    """Versions of numpy, scipy, casadi, mujoco, opencv (cv2) and ezc3d: their installed
    distributions' (`importlib.metadata`; OpenCV's wheel version, "5.1.0.95"), or an imported
    module's `__version__` where no known distribution is installed. Nothing is imported for
    an installed one; `memo_dir` (the cache root) keeps the versions in `library_versions.json`
    by the size, mtime and inode of the file each would be imported from.
    """
    return dict(_library_versions(Path(memo_dir).absolute() if memo_dir is not None else None))


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def jsonable(value: Any, where: str) -> Any:
    """`value` as strict JSON data: numpy scalars and arrays unwrapped, tuples as lists.

    Non-finite floats become None (strict JSON has no NaN). Anything else that JSON cannot
    hold raises CacheError naming `where`.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist(), where)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, str | int):
        return value
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, enum.Enum):
        return jsonable(value.value, where)
    raise CacheError(f"{where}: {type(value).__name__} value {value!r} is not JSON-able")


def _numpy_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} value {value!r} is not JSON-able")


def output_hash(meta: Mapping[str, Any]) -> str:
    """sha256 of what a stage computed: its artifact's bytes and its files (via their sha256).

    Only the content counts: the key, the config, the input fingerprints, the versions, the
    report (wall-clock figures such as frames/s) and the timings are left out, so a
    deterministic stage gives the same hash whenever it computes the same result, also under
    another key (a setting that changes nothing, a refactoring).
    """
    content = {"artifact_sha256": meta.get("artifact_sha256"), "files": meta.get("files", {})}
    return hashlib.sha256(canonical_json(content).encode("utf-8")).hexdigest()


# --- the cache root -------------------------------------------------------------------------

def default_cache_dir() -> Path:
    return Path.cwd() / ".marionette" / "cache"


def resolve_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """The cache root: `cache_dir` if given, else $MARIONETTE_CACHE, else ./.marionette/cache."""
    if cache_dir is not None and str(cache_dir) != "":
        return Path(cache_dir).expanduser().absolute()
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser().absolute()
    return default_cache_dir()


class FileHashes:
    """sha256 of input files, memoised by (path, size, mtime_ns, inode) in file_hashes.json."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._memo: dict[str, Any] | None = None
        self._dirty = False

    def _load(self) -> dict[str, Any]:
        if self._memo is None:
            self._memo = {}
            if self.path.exists():
                try:
                    doc = load_json(self.path)
                    if isinstance(doc, dict) and doc.get("schema") == 1 and \
                            isinstance(doc.get("files"), dict):
                        self._memo = dict(doc["files"])
                    else:
                        raise FileFormatError(f"{self.path}: not a file-hash memo")
                except FileFormatError as exc:
                    log.warning("ignoring unreadable file-hash memo %s (%s)", self.path, exc)
        return self._memo

    def sha256(self, file: str | Path) -> str:
        """Content hash of `file` (reads it only when its size or mtime changed)."""
        path = Path(file).absolute()
        st = path.stat()
        memo = self._load()
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        rec = memo.get(str(path))
        if isinstance(rec, dict) and rec.get("stamp") == stamp and \
                isinstance(rec.get("sha256"), str):
            return rec["sha256"]
        digest = sha256_file(path)
        if time.time_ns() - st.st_mtime_ns > _RACY_WINDOW_NS:
            memo[str(path)] = {"stamp": stamp, "sha256": digest}
            self._dirty = True
        return digest

    def save(self) -> None:
        if not self._dirty or self._memo is None:
            return
        try:
            save_json(self.path, {"schema": 1, "files": self._memo})
            self._dirty = False
        except OSError as exc:  # a memo only: losing it costs time, not correctness
            log.warning("cannot write file-hash memo %s: %s", self.path, exc)


@dataclass(frozen=True)
class Entry:
    """A complete, verified cache entry."""

    stage: str
    key: str
    path: Path
    meta: Mapping[str, Any]

    @property
    def artifact_path(self) -> Path:
        return self.path / ARTIFACT_NAME

    @property
    def files_dir(self) -> Path:
        return self.path / FILES_NAME

    @property
    def output_hash(self) -> str:
        return output_hash(self.meta)

    @property
    def report(self) -> Mapping[str, Any]:
        return self.meta.get("report", {})

    def load_artifact(self) -> tuple[dict[str, np.ndarray], Any]:
        """The stage output's (arrays, doc), as `to_artifact` returned them."""
        arrays = load_npz(self.artifact_path)
        if DOC_ARRAY not in arrays:
            raise FileFormatError(f"{self.artifact_path}: no {DOC_ARRAY} array")
        doc = json.loads(str(arrays.pop(DOC_ARRAY)))
        return arrays, doc


class Cache:
    """The content-addressed store under one root directory."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).absolute()
        self.file_hashes = FileHashes(self.root / FILE_HASHES_NAME)

    def ensure_root(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            tag = self.root / TAG_NAME
            if not tag.exists():
                atomic_write(tag, TAG_TEXT.encode("utf-8"))
        except OSError as exc:
            raise CacheError(f"cannot create cache directory {self.root}: {exc.strerror}; "
                             f"choose another with --cache DIR or ${CACHE_ENV}") from None

    def entry_dir(self, stage: str, key: str) -> Path:
        return self.root / stage / key[:2] / key

    # --- reading ----------------------------------------------------------------------------

    def _verify(self, stage: str, key: str) -> Entry:
        """The entry at (stage, key), fully checked; raises FileFormatError if it is damaged."""
        path = self.entry_dir(stage, key)
        meta = load_json(path / META_NAME)
        if not isinstance(meta, dict) or meta.get("schema") != META_SCHEMA:
            raise FileFormatError(f"{path / META_NAME}: not a schema-{META_SCHEMA} entry")
        if meta.get("stage") != stage or meta.get("key") != key:
            raise FileFormatError(f"{path / META_NAME}: names stage {meta.get('stage')!r} key "
                                  f"{meta.get('key')!r}")
        try:
            digest = sha256_file(path / ARTIFACT_NAME)
        except OSError as exc:
            raise FileFormatError(f"{path / ARTIFACT_NAME}: {exc.strerror}") from None
        if digest != meta.get("artifact_sha256"):
            raise FileFormatError(f"{path / ARTIFACT_NAME}: sha256 does not match meta.json")
        files = meta.get("files", {})
        if not isinstance(files, dict):
            raise FileFormatError(f"{path / META_NAME}: 'files' is not a table")
        for rel, want in files.items():
            try:
                got = sha256_file(path / FILES_NAME / rel)
            except OSError as exc:
                raise FileFormatError(f"{path / FILES_NAME / rel}: {exc.strerror}") from None
            if got != want:
                raise FileFormatError(f"{path / FILES_NAME / rel}: sha256 does not match")
        return Entry(stage, key, path, meta)

    def lookup(self, stage: str, key: str) -> tuple[Entry | None, str | None]:
        """(entry, None) when a valid entry exists; (None, None) when there is none;
        (None, reason) when one exists but is damaged (it is left for `remove_damaged`)."""
        if not self.entry_dir(stage, key).is_dir():
            return None, None
        try:
            return self._verify(stage, key), None
        except FileFormatError as exc:
            return None, str(exc)

    def remove_damaged(self, stage: str, key: str, reason: str) -> None:
        path = self.entry_dir(stage, key)
        log.warning("cache entry %s is unreadable (%s); removing it and recomputing", path,
                    reason)
        self._discard(path)

    def _discard(self, path: Path) -> None:
        if not path.exists():
            return
        # Rename first, so no reader ever sees a half-deleted entry.
        trash = path.parent / f"{TMP_PREFIX}{path.name}-trash-{os.getpid()}-{time.time_ns()}"
        try:
            os.rename(path, trash)
        except FileNotFoundError:
            return
        shutil.rmtree(trash, ignore_errors=True)

    # --- locking and writing ----------------------------------------------------------------

    @contextlib.contextmanager
    def lock(self, stage: str, key: str) -> Iterator[float]:
        """Hold the per-key lock; yields the seconds spent waiting for another process."""
        parent = self.entry_dir(stage, key).parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(parent / f"{key}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise CacheError(f"cannot create a lock in {parent}: {exc.strerror}") from None
        t0 = time.perf_counter()
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                log.info("waiting for another process computing %s %s", stage, key[:12])
                fcntl.flock(fd, fcntl.LOCK_EX)
            waited_s = time.perf_counter() - t0
            # Holding the lock, no one else writes this key: leftovers of writers that were
            # killed are safe to delete.
            for stale in parent.glob(f"{TMP_PREFIX}{key}-*"):
                shutil.rmtree(stale, ignore_errors=True)
            yield waited_s
        finally:
            os.close(fd)  # releases the flock

    def write(self, stage: str, key: str, arrays: Mapping[str, np.ndarray], doc: Any,
              meta: Mapping[str, Any], files_src: Path | None = None,
              replace: bool = False) -> Entry:
        """Store a new entry atomically and return it (call while holding `lock(stage, key)`).

        Args:
            arrays, doc: the output's `to_artifact()`.
            meta: stage, version, config, inputs, report, versions, timings (the checksums
                are added here).
            files_src: a folder of files the stage wrote (export), copied into `files/`.
            replace: an existing entry is replaced (a forced recompute); otherwise an entry
                that appeared meanwhile wins and ours is discarded.
        """
        final = self.entry_dir(stage, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        if DOC_ARRAY in arrays:
            raise CacheError(f"stage {stage!r}: array name {DOC_ARRAY!r} is reserved")
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f"{TMP_PREFIX}{key}-"))
        try:
            try:
                doc_text = json.dumps(doc, sort_keys=True, default=_numpy_default)
            except (TypeError, ValueError) as exc:
                raise CacheError(f"stage {stage!r}: to_artifact() document is not JSON-able "
                                 f"({exc})") from None
            payload = {k: np.asarray(arrays[k]) for k in sorted(arrays)}
            payload[DOC_ARRAY] = np.array(doc_text)
            save_npz(tmp / ARTIFACT_NAME, payload)
            files: dict[str, str] = {}
            if files_src is not None:
                shutil.copytree(files_src, tmp / FILES_NAME)
                for p in sorted((tmp / FILES_NAME).rglob("*")):
                    if p.is_file():
                        files[p.relative_to(tmp / FILES_NAME).as_posix()] = sha256_file(p)
            full = dict(meta)
            full.update(schema=META_SCHEMA, stage=stage, key=key,
                        artifact_sha256=sha256_file(tmp / ARTIFACT_NAME), files=files)
            save_json(tmp / META_NAME, jsonable(full, f"{stage} meta"))
            if replace:
                self._discard(final)
            try:
                os.rename(tmp, final)
            except OSError as exc:
                if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
                # Someone else's complete entry is already there: keep theirs.
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return self._verify(stage, key)

    # --- maintenance ------------------------------------------------------------------------

    def is_marionette_cache(self) -> bool:
        return (self.root / TAG_NAME).is_file()

    def clean(self, stage: str | None = None) -> int:
        """Delete every entry (or one stage's); returns the number of entries removed."""
        if not self.root.exists():
            return 0
        if not self.is_marionette_cache():
            raise CacheError(
                f"{self.root} is not a marionette cache (it has no {TAG_NAME}); not deleting it")
        if stage is not None:
            if not stage or "/" in stage or stage.startswith("."):
                raise CacheError(f"not a stage name: {stage!r}")
            targets = [self.root / stage]
        else:
            targets = [p for p in self.root.iterdir() if p.is_dir()]
        count = 0
        for target in targets:
            if target.is_dir():
                count += sum(1 for p in target.glob("*/*") if p.is_dir()
                             and not p.name.startswith(TMP_PREFIX))
                shutil.rmtree(target)
        if stage is None:
            (self.root / FILE_HASHES_NAME).unlink(missing_ok=True)
        return count

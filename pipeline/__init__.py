"""The pipeline: estimate -> retarget -> simulate -> export as cached, content-addressed steps.

The only layer that touches the filesystem and the cache. `run` is the Python API the
`marionette` command calls; stage definitions (`StageDef`) plug into it, by default the real
ones from `pipeline.stages` (imported only when needed).
"""

from pipeline.cache import cache_key, library_versions, resolve_cache_dir
from pipeline.config import config_to_dict, load_config
from pipeline.engine import (
    RunInput,
    RunResult,
    StageDef,
    StageResult,
    StageStatus,
    load_output,
    run,
    status,
)
from pipeline.lock import RunLock, read_lock, write_lock

__all__ = [
    "RunInput",
    "RunLock",
    "RunResult",
    "StageDef",
    "StageResult",
    "StageStatus",
    "cache_key",
    "config_to_dict",
    "library_versions",
    "load_config",
    "load_output",
    "read_lock",
    "resolve_cache_dir",
    "run",
    "status",
    "write_lock",
]

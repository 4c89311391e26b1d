"""The pipeline: estimate -> retarget -> simulate -> export as cached, content-addressed steps.

The only layer that touches the filesystem and the cache. `run` is the Python API the
`marionette` command calls; stage definitions (`StageDef`) plug into it, by default the real
ones from `pipeline.stages` (imported only when needed).
"""

import os as _os

# Bit-identical results need one BLAS thread: multi-threaded reductions change the last bits,
# and the thread count is not part of any cache key. The stages' matrices are small, so one
# thread is also the fastest. Must happen before numpy is first imported; a user's explicit
# setting wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from pipeline.cache import cache_key, library_versions, resolve_cache_dir  # noqa: E402
from pipeline.config import config_to_dict, load_config  # noqa: E402
from pipeline.engine import (  # noqa: E402
    RunInput,
    RunResult,
    StageDef,
    StageResult,
    StageStatus,
    load_output,
    run,
    status,
)
from pipeline.lock import RunLock, read_lock, write_lock  # noqa: E402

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

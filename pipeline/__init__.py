"""The pipeline: estimate -> retarget -> simulate -> export as cached, content-addressed steps.

The only layer that touches the filesystem and the cache. `run` is the Python API the
`marionette` command calls; stage definitions (`StageDef`) plug into it, passed explicitly
(the real ones are `pipeline.stages.STAGES`; run setup is `pipeline.setup`).

Importing this package pins BLAS/OpenMP to one thread per process (`pipeline._blas`): before
numpy loads through the variables, and for a numpy or scipy already loaded through their
OpenBLAS, so results are bit-identical whatever was imported first. A user's explicit
setting wins.
"""

from pipeline._blas import pin_blas_threads as _pin_blas_threads

_pin_blas_threads()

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

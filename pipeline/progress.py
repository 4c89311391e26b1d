"""A per-stage progress line on stderr: a spinner with elapsed time, then the outcome.

    estimate    /    3.2 s    (while it runs)
    estimate    done 41.7 s   (when it finished)
    retarget    cached 0.0 s

Stages are pure and report nothing while they run, so this shows the stage name and elapsed
time only. Nothing is written when the stream is not a terminal (logs and pipes stay clean).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator
from typing import TextIO

__all__ = ["StageLine", "stage_progress"]

_FRAMES = "|/-\\"
_PERIOD_S = 0.1


class StageLine:
    """The handle a running stage's line gives the engine: it sets the final word."""

    def __init__(self) -> None:
        self.outcome = "done"

    def set(self, outcome: str) -> None:
        """Set the word shown when the line closes ("done", "cached", ...)."""
        self.outcome = outcome


@contextlib.contextmanager
def stage_progress(name: str, stream: TextIO | None = None,
                   enabled: bool | None = None) -> Iterator[StageLine]:
    """Show `name`, a spinner and the elapsed seconds while the block runs.

    Args:
        name: the stage name.
        stream: where to draw (default: sys.stderr).
        enabled: force on or off; default: on only when `stream` is a TTY.
    """
    out = stream if stream is not None else sys.stderr
    if enabled is None:
        enabled = bool(getattr(out, "isatty", lambda: False)())
    line = StageLine()
    if not enabled:
        yield line
        return
    t0 = time.perf_counter()
    stop = threading.Event()
    width = max(12, len(name) + 1)

    def draw(symbol: str) -> None:
        out.write(f"\r{name:<{width}}{symbol} {time.perf_counter() - t0:6.1f} s")
        out.flush()

    def spin() -> None:
        i = 0
        while not stop.wait(_PERIOD_S):
            draw(_FRAMES[i % len(_FRAMES)])
            i += 1

    thread = threading.Thread(target=spin, name=f"progress-{name}", daemon=True)
    thread.start()
    try:
        yield line
    except BaseException:
        line.set("failed")
        raise
    finally:
        stop.set()
        thread.join()
        out.write(f"\r{name:<{width}}{line.outcome} {time.perf_counter() - t0:.1f} s\x1b[K\n")
        out.flush()

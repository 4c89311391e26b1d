"""The one progress display: a line on stderr, redrawn in place while work runs.

`ProgressLine` draws whatever text its `render(elapsed_s)` returns, every `period_s` from a
background thread (and on `draw()`), and closes with a final text and a newline. Nothing is
written when the stream is not a terminal (logs and pipes stay clean). Two displays use it:

`stage_progress`, the per-stage line of `marionette run`: a spinner with elapsed time, then the
outcome. Stages are pure and report nothing while they run, so it shows the stage name and
elapsed time only.

    estimate    /    3.2 s    (while it runs)
    estimate    done 41.7 s   (when it finished)
    retarget    cached 0.0 s

`TrialProgress`, the line of `marionette batch` over trials:

    batch  37/120  1 failed  12.4 trials/min  1,480 frames/s  elapsed 2:59  eta 6:41
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any, TextIO

__all__ = ["ProgressLine", "StageLine", "TrialProgress", "format_clock", "stage_progress"]

_FRAMES = "|/-\\"
STAGE_PERIOD_S = 0.1
TRIAL_PERIOD_S = 0.5
_CLEAR_TO_END = "\x1b[K"


def _is_terminal(stream: TextIO) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


class ProgressLine:
    """A line redrawn in place on a terminal while a block runs.

    Args:
        render: `render(elapsed_s) -> text` of the line (no newline).
        stream: where to draw (default: sys.stderr).
        enabled: force on or off; default: on only when `stream` is a terminal.
        period_s: how often the background thread redraws [s].
    """

    def __init__(self, render: Callable[[float], str], stream: TextIO | None = None,
                 enabled: bool | None = None, period_s: float = STAGE_PERIOD_S) -> None:
        self.render = render
        self.out = stream if stream is not None else sys.stderr
        self.enabled = _is_terminal(self.out) if enabled is None else bool(enabled)
        self.period_s = period_s
        self.t0 = time.perf_counter()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0

    def draw(self) -> None:
        """Redraw the line now (no-op when disabled)."""
        if not self.enabled:
            return
        with self._lock:
            self.out.write(f"\r{self.render(self.elapsed_s)}{_CLEAR_TO_END}")
            self.out.flush()

    def start(self) -> None:
        """Start the clock and, when enabled, the redrawing thread."""
        self.t0 = time.perf_counter()
        if self.enabled:
            self._thread = threading.Thread(target=self._spin, name="progress", daemon=True)
            self._thread.start()

    def _spin(self) -> None:
        while not self._stop.wait(self.period_s):
            self.draw()

    def close(self, final: str | None = None) -> None:
        """Stop redrawing and end the line with `final` (default: the rendered line)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if not self.enabled:
            return
        with self._lock:
            text = self.render(self.elapsed_s) if final is None else final
            self.out.write(f"\r{text}{_CLEAR_TO_END}\n")
            self.out.flush()


# --- the per-stage line of `marionette run` -------------------------------------------------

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
    handle = StageLine()
    width = max(12, len(name) + 1)
    turns = [0]

    def render(elapsed_s: float) -> str:
        symbol = _FRAMES[turns[0] % len(_FRAMES)]
        turns[0] += 1
        return f"{name:<{width}}{symbol} {elapsed_s:6.1f} s"

    line = ProgressLine(render, stream, enabled, STAGE_PERIOD_S)
    line.start()
    try:
        yield handle
    except BaseException:
        handle.set("failed")
        raise
    finally:
        line.close(f"{name:<{width}}{handle.outcome} {line.elapsed_s:.1f} s")


# --- the line over trials of `marionette batch` ---------------------------------------------

def format_clock(seconds: float) -> str:
    """Seconds as m:ss, or h:mm:ss from an hour."""
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class TrialProgress:
    """A progress line over trials on stderr (only on a terminal):

        batch  37/120  1 failed  12.4 trials/min  1,480 frames/s  elapsed 2:59  eta 6:41

    frames/s counts the frames of finished trials (cached ones too) per second of wall time.
    A trial counts as failed when its row's status is "failed".
    """

    def __init__(self, total: int, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.total = total
        self.done = 0
        self.failed = 0
        self.frames = 0
        self._line = ProgressLine(self._render, stream, enabled, TRIAL_PERIOD_S)

    @property
    def enabled(self) -> bool:
        return self._line.enabled

    def _render(self, elapsed: float) -> str:
        per_min = self.done / elapsed * 60.0 if elapsed > 0 else 0.0
        fps = self.frames / elapsed if elapsed > 0 else 0.0
        text = f"batch  {self.done}/{self.total}"
        if self.failed:
            text += f"  {self.failed} failed"
        text += f"  {per_min:.1f} trials/min  {fps:,.0f} frames/s  elapsed {format_clock(elapsed)}"
        if 0 < self.done < self.total:
            text += f"  eta {format_clock(elapsed / self.done * (self.total - self.done))}"
        return text

    def line(self) -> str:
        """The line as it would be drawn now."""
        return self._render(self._line.elapsed_s)

    def advance(self, row: Mapping[str, Any]) -> None:
        """Count one finished trial (its row: "status", "frames")."""
        self.done += 1
        self.failed += row.get("status") == "failed"
        self.frames += int(row.get("frames") or 0)
        self._line.draw()

    def __enter__(self) -> TrialProgress:
        self._line.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._line.close()

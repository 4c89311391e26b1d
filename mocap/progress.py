"""The one progress display: a line on a terminal, redrawn in place while work runs.

`ProgressLine` draws whatever text its `render(elapsed_s)` returns, every `period_s` from a
background thread (and on `draw()`), and closes with a final text and a newline. Nothing is
written when the stream is not a terminal (logs and pipes stay clean). `marionette run`'s
per-stage line and `marionette batch`'s line over trials (`pipeline.progress`) are drawn with
it; any long step may use it.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["ProgressLine", "format_clock"]

_CLEAR_TO_END = "\x1b[K"
# How often a line is redrawn by default [s]: fast enough for a spinner to look alive.
DEFAULT_PERIOD_S = 0.1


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
                 enabled: bool | None = None, period_s: float = DEFAULT_PERIOD_S) -> None:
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

def format_clock(seconds: float) -> str:
    """Seconds as m:ss, or h:mm:ss from an hour."""
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"



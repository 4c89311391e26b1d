"""The pipeline's progress lines on stderr, redrawn in place while work runs.

Both are drawn with the one progress display, `mocap.progress.ProgressLine`, which writes
nothing when the stream is not a terminal:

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
from collections.abc import Iterator, Mapping
from typing import Any, TextIO

from mocap.progress import ProgressLine, format_clock

__all__ = ["ProgressLine", "StageLine", "TrialProgress", "format_clock", "stage_progress"]

_FRAMES = "|/-\\"
STAGE_PERIOD_S = 0.1
TRIAL_PERIOD_S = 0.5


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

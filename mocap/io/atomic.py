"""The one way Marionette writes a file: into a temporary file beside it, then a rename.

A reader (another process, a crash mid-write, Ctrl-C) sees either the old file or the whole
new one, never half of it: the rename (`os.replace`) is atomic within a filesystem, and the
temporary file lives in the destination's folder so that it is on the same filesystem. The
temporary file is removed when the write fails. The parent folder is created when missing.

    atomic_write(path, b"bytes")                      # bytes
    atomic_write(path, lambda f: np.savez(f, **a))    # a function writing to a binary file
    atomic_copy(src, dest)                            # a copy of another file
    with atomic_path(path, suffix=".mp4") as tmp:     # a library that wants a file name
        write_video(tmp)
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_copy", "atomic_path", "atomic_write"]

TMP_SUFFIX = ".tmp"


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = TMP_SUFFIX) -> Iterator[Path]:
    """A fresh temporary file name beside `path`, renamed onto `path` when the block ends.

    Args:
        path: the file to write.
        suffix: the temporary file's suffix (for writers that choose a format by it, ".mp4").

    Yields:
        The temporary file (it exists, empty). When the block raises, it is removed and
        `path` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, data: bytes | Callable[[BinaryIO], object]) -> Path:
    """Write `data` (bytes, or a function that writes into a binary file) to `path` atomically.

    Returns:
        `path` as a Path.
    """
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        if isinstance(data, bytes | bytearray | memoryview):
            f.write(data)
        else:
            data(f)
    return path


def atomic_copy(src: str | Path, dest: str | Path) -> Path:
    """Copy the file `src` to `dest` atomically (contents only, as `shutil.copyfile`).

    Returns:
        `dest` as a Path.
    """
    dest = Path(dest)
    with atomic_path(dest) as tmp:
        shutil.copyfile(src, tmp)
    return dest

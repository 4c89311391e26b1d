"""Finding a batch's trials and naming each one's folder `DIR/<trial>/`."""

from __future__ import annotations

import glob
import os
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from mocap.errors import PipelineError

__all__ = ["find_trials", "trial_names"]


def find_trials(patterns: str | Sequence[str]) -> list[Path]:
    """The marker files matching glob patterns (or named directly), sorted, each once.

    Args:
        patterns: glob patterns (`**` recurses) or file names.

    Returns:
        Absolute paths, sorted by their text.

    Raises:
        PipelineError: a pattern matches no file, or names a directory.
    """
    if isinstance(patterns, str | os.PathLike):
        patterns = [str(patterns)]
    found: set[Path] = set()
    for pattern in patterns:
        pattern = str(pattern)
        if glob.has_magic(pattern):
            matches = [Path(m) for m in glob.glob(os.path.expanduser(pattern), recursive=True)]
            files = [m for m in matches if m.is_file()]
        else:
            path = Path(pattern).expanduser()
            if path.is_dir():
                raise PipelineError(f"--markers {pattern!r} is a folder; give a pattern such as "
                                    f"'{path / '*.c3d'}' (or '{path / '**' / '*.c3d'}')")
            files = [path] if path.is_file() else []
        if not files:
            raise PipelineError(f"--markers {pattern!r}: no files match")
        found.update(f.absolute() for f in files)
    return sorted(found, key=str)


def trial_names(paths: Sequence[str | Path]) -> list[str]:
    """A name per file for `DIR/<name>/`: its stem, made unique deterministically.

    Files whose stems clash (case-insensitively) get as many of their parent folders as it
    takes to tell them apart (`cmu-01_01`, `hdm05-01_01`); files in one folder that differ
    only by extension get it appended (`walk-c3d`, `walk-trc`). A name that still clashes gets
    `-2`, `-3`, ... (plain stems first, then in the order of the paths' text, skipping names
    taken by other files). The names depend only on the set of paths, not on their order.
    """
    abs_paths = [Path(p).absolute() for p in paths]
    names = [p.stem for p in abs_paths]
    groups: dict[str, list[int]] = defaultdict(list)
    for i, name in enumerate(names):
        groups[name.casefold()].append(i)
    for members in groups.values():
        if len(members) < 2:
            continue
        depth = max(len(abs_paths[i].parent.parts) - 1 for i in members)
        for k in range(1, depth + 1):
            cand = {i: "-".join([*abs_paths[i].parent.parts[1:][-k:], abs_paths[i].stem])
                    for i in members}
            if len({c.casefold() for c in cand.values()}) == len(members):
                for i, c in cand.items():
                    names[i] = c
                break
        else:
            for i in members:
                names[i] = f"{abs_paths[i].stem}-{abs_paths[i].suffix.lstrip('.')}"
    taken = {n.casefold() for n in names}
    claimed: set[str] = set()
    unique = list(names)
    order = sorted(range(len(names)),
                   key=lambda i: (names[i] != abs_paths[i].stem, str(abs_paths[i])))
    for i in order:
        name = names[i]
        if name.casefold() in claimed:
            n = 2
            while f"{name}-{n}".casefold() in taken:
                n += 1
            unique[i] = f"{name}-{n}"
            taken.add(unique[i].casefold())
        claimed.add(unique[i].casefold())
    return unique

"""The one character loader: a built-in name, a TOML spec, a MuJoCo humanoid or a BVH file.

`load_character(name_or_path)` returns what the retarget stage takes: a `CharacterSpec` (a
built-in or a `.toml` file) or a `Skeleton` (an `.xml`/`.mjcf` humanoid, a `.bvh` file's
skeleton). `locate_character` says, without reading anything, which file a name stands for:
its `files` are the files whose content decides the character (a cache key hashes them; for
a built-in, its TOML in the package data `mocap/data/characters/<name>.toml`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from mocap.character import CharacterSpec, character_from_skeleton, character_from_toml
from mocap.errors import RetargetError, format_choices
from mocap.io.bvh import read_bvh
from mocap.skeleton import Skeleton

__all__ = [
    "BUILTIN_CHARACTERS",
    "CHARACTER_SUFFIXES",
    "CharacterSource",
    "builtin_character_names",
    "load_character",
    "locate_character",
]

BUILTIN_CHARACTERS = ("actor", "child", "giant", "toon")
# File suffixes (lower case) of the character files the loader reads, by kind.
CHARACTER_SUFFIXES = {".toml": "toml", ".xml": "mjcf", ".mjcf": "mjcf", ".bvh": "bvh"}
_CHOICES = "the path of a .toml spec, a MuJoCo .xml/.mjcf humanoid or a .bvh file"


def _builtin_dir() -> Traversable:
    return resources.files("mocap") / "data" / "characters"


def builtin_character_names() -> tuple[str, ...]:
    """Names of the characters shipped in mocap/data/characters (`<name>.toml`)."""
    return tuple(sorted(p.name.removesuffix(".toml") for p in _builtin_dir().iterdir()
                        if p.name.endswith(".toml")))


@dataclass(frozen=True)
class CharacterSource:
    """Where a character comes from (nothing read yet).

    Attributes:
        name_or_path: what was asked for.
        path: the file that holds the character (a built-in's TOML in the package data).
        kind: "toml", "mjcf" or "bvh".
        builtin: the built-in's name; None for a user file.
    """

    name_or_path: str
    path: Path
    kind: str
    builtin: str | None = None

    @property
    def files(self) -> tuple[Path, ...]:
        """The files whose content decides the character (for cache keys)."""
        return (self.path,)


def locate_character(name_or_path: str | Path, *, must_exist: bool = True) -> CharacterSource:
    """The file a built-in name or a character path stands for.

    Args:
        name_or_path: a built-in name ("actor", "child", "giant", "toon") or a file path.
        must_exist: refuse a path that is not an existing file (False: leave that to reading).

    Raises:
        RetargetError: an unknown name or suffix, or a missing file; the message names it and
            lists the built-in characters and the file kinds.
    """
    text = str(name_or_path)
    builtins = builtin_character_names()
    if text in builtins:
        return CharacterSource(text, Path(str(_builtin_dir() / f"{text}.toml")), "toml", text)
    path = Path(text)
    kind = CHARACTER_SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise RetargetError(
            f"unknown character {text!r}; built-in characters: {format_choices(builtins)} (or "
            f"{_CHOICES})")
    if must_exist and not path.is_file():
        raise RetargetError(
            f"character {text!r}: not a built-in character ({format_choices(builtins)}) and no "
            f"such file ({_CHOICES})")
    return CharacterSource(text, path, kind)


def _read_toml(source: CharacterSource) -> CharacterSpec:
    if source.builtin is not None:
        resource = _builtin_dir() / f"{source.builtin}.toml"
        return character_from_toml(resource.read_text(encoding="utf-8"), name=source.builtin,
                                   source=f"built-in character {source.builtin!r}")
    try:
        body = source.path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RetargetError(
            f"cannot read character {source.path}: {exc.strerror or exc}") from None
    return character_from_toml(body, name=source.path.stem, source=str(source.path))


def load_character(name_or_path: str | Path) -> CharacterSpec | Skeleton:
    """A built-in character by name, or a character file by path.

    Args:
        name_or_path: "actor", "child", "giant", "toon", or the path of a `.toml` spec, a
            MuJoCo `.xml`/`.mjcf` humanoid or a `.bvh` file (its skeleton, read at the
            default units, through `character_from_skeleton`).

    Returns:
        A `CharacterSpec` (built-ins and TOML specs) or a character `Skeleton`.

    Raises:
        RetargetError: unknown name, unreadable or invalid TOML or MJCF file.
        FileFormatError: an unreadable or invalid BVH file.
    """
    source = locate_character(name_or_path, must_exist=False)
    if source.kind == "toml":
        return _read_toml(source)
    if source.kind == "mjcf":
        from mocap.io.mjcf_character import character_from_mjcf  # mujoco: only for MJCF
        from mocap.io.robot_mjcf import check_robot_mjcf

        if source.path.is_file():
            check_robot_mjcf(source.path)  # missing meshes, slide or extra free joints
        return character_from_mjcf(source.path)
    skeleton, _ = read_bvh(source.path)
    return character_from_skeleton(skeleton)

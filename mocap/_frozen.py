"""Helpers that make dataclass fields immutable (internal)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NoReturn

import numpy as np
import numpy.typing as npt


def readonly_array(value: npt.ArrayLike, shape_tail: tuple[int, ...] | None = None,
                   what: str = "array") -> np.ndarray:
    """A float64 copy of value, made read-only; shape_tail checks the trailing dimensions."""
    arr = np.array(value, dtype=float, copy=True)
    if shape_tail is not None:
        tail = arr.shape[arr.ndim - len(shape_tail):] if arr.ndim >= len(shape_tail) else None
        if tail is None or any(t != -1 and t != a for t, a in zip(shape_tail, tail, strict=True)):
            want = "(" + ", ".join("N" if t == -1 else str(t) for t in shape_tail) + ")"
            raise ValueError(f"{what} must have shape ..., {want}; got {arr.shape}")
    arr.setflags(write=False)
    return arr


def frozen_mapping(value: Mapping[str, Any] | None) -> Mapping[str, Any]:
    """A read-only view of a copy of value."""
    return MappingProxyType(dict(value or {}))


class ReadOnlyDict(dict[str, Any]):
    """A dict that refuses changes; `dataclasses.asdict`, `copy`, `pickle` and `json` treat it
    as a dict (config and character mappings that must stay JSON-able)."""

    def _refuse(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("this mapping is read-only; use dataclasses.replace")

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __deepcopy__(self, memo: dict[int, Any]) -> ReadOnlyDict:
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (dict(self),))

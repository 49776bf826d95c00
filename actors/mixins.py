"""A mixin on one object without touching its class process-wide (how our roads get their behaviour)."""

from __future__ import annotations

from typing import Any

_MIXED: dict[tuple[type, type], type] = {}


def mix_into(obj: Any, mixin: type, prefix: str = "") -> None:
    """Make `obj` an instance of a subclass of (`mixin`, its class), named `prefix` + its class's
    name; nothing to do if it already is a `mixin`. One subclass per (mixin, class), built once."""
    if isinstance(obj, mixin):
        return
    cls = type(obj)
    if (mixin, cls) not in _MIXED:
        _MIXED[mixin, cls] = type(f"{prefix}{cls.__name__}", (mixin, cls), {})
    obj.__class__ = _MIXED[mixin, cls]

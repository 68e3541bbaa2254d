"""A bounded memo for the engine's repeated per-frame computations.

The fusion reconstructs a frame set more than once (first pass, re-measured
points, second pass) with the same few cameras and points, so several steps
remember their recent results by their exact inputs.  Keys that hold ``id()``
of live objects (cameras) are safe only while those objects live: :meth:`Memo.put`
keeps them with the value, so no new object can take an id an entry still uses.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from typing import Any


class Memo:
    """The ``size`` most recently used results, by key (least recently used dropped first)."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"Memo size must be >= 1, got {size}")
        self.size = size
        self._entries: OrderedDict[Hashable, tuple[Any, Any]] = OrderedDict()

    def get(self, key: Hashable) -> Any | None:
        """The value remembered for ``key`` (now the most recent), or None."""
        hit = self._entries.get(key)
        if hit is None:
            return None
        self._entries.move_to_end(key)
        return hit[1]

    def put(self, key: Hashable, value: Any, owners: Any = ()) -> Any:
        """Remember ``value`` for ``key``, keeping ``owners`` (the objects whose ids the key
        holds) alive with it; returns ``value``."""
        self._entries[key] = (owners, value)
        self._entries.move_to_end(key)
        if len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)

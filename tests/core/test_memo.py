"""core.memo: the bounded memo behind the engine's per-frame caches."""

from __future__ import annotations

import gc
import weakref

import pytest
from limbscope.core.memo import Memo


def test_least_recently_used_entry_is_dropped_first():
    m = Memo(2)
    m.put("a", 1)
    m.put("b", 2)
    assert m.get("a") == 1  # "a" is now the most recent
    m.put("c", 3)
    assert (m.get("a"), m.get("b"), m.get("c")) == (1, None, 3) and len(m) == 2


def test_owners_stay_alive_while_their_entry_does():
    class Owner:
        pass

    m, o = Memo(1), Owner()
    ref = weakref.ref(o)
    assert m.put((id(o),), "value", owners=o) == "value"
    del o
    gc.collect()
    assert ref() is not None  # its id cannot be taken by a new object meanwhile
    m.put("other", 0)
    gc.collect()
    assert ref() is None


def test_size_must_be_positive():
    with pytest.raises(ValueError, match="Memo size"):
        Memo(0)

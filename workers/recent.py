"""A few recently used values per process, by key (the recording streams of the last
jobs, the geodesic solvers of the last source meshes)."""

from __future__ import annotations

import collections
from typing import Callable, Hashable, TypeVar

V = TypeVar("V")


def recent(cache: "collections.OrderedDict[Hashable, V]", key: Hashable, make: Callable[[], V],
           keep: int) -> tuple[V, bool]:
    """(cache[key], made now?): made by `make()` when missing; the key becomes the most
    recent and the oldest beyond `keep` are dropped."""
    value = cache.pop(key, None)
    made = value is None
    if made:
        value = make()
    cache[key] = value
    while len(cache) > keep:
        cache.popitem(last=False)
    return value, made

"""What a match computes of one input alone, kept for the next pairs that share it (in memory, per `Matcher`).

A batch matches many pairs among few shapes (all pairs of a dataset, one template onto many scans), and every
pair used to repeat its shapes' own work: the frame estimate, the decimation and hierarchy, the
Laplace-Beltrami bases and samples. Each is a function of the input's content and of the options that decide
it, so it is kept under a key made of both: the SHA-1 of the vertex and face arrays, then the work's own
settings. The least recently used entries go first (CAPACITY). Results are the same with and without the
cache: an entry is what computing it again would give.

Shapes: keys are tuples; values whatever the work returns.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np

from ud2e.mesh.io import Mesh

__all__ = ["CAPACITY", "ShapeCache", "content_key"]

CAPACITY = 96  # entries (a body's bases and preparation: about 4 MB): a shape's few entries times some 30 shapes


def content_key(mesh: Mesh) -> str:
    """SHA-1 of a mesh's vertex positions and faces (as float64 / int64 bytes, with their shapes)."""
    digest = hashlib.sha1()
    for array in (np.ascontiguousarray(mesh.verts, dtype=np.float64), np.ascontiguousarray(mesh.faces, dtype=np.int64)):
        digest.update(str(array.shape).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


class ShapeCache:
    """A least-recently-used map from (content key, work, settings...) to the work's result."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self.hits = self.misses = 0

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        """The value kept under `key`, or `make()` kept there now. An exception in `make` keeps nothing."""
        if key in self._items:
            self._items.move_to_end(key)
            self.hits += 1
            return self._items[key]
        value = make()
        self.misses += 1
        self._items[key] = value
        while len(self._items) > self.capacity:
            self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

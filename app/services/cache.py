"""A small thread-safe LRU map: the API process's caches (runs pages, metric series, series names).

Each cache's key carries the version of what it was computed from (the jobs table's revision for pages, the
run's ``updated_at`` for its series; ``storage.results`` keeps the latter moving with every write of points),
so an entry is never stale: a change makes new keys, and old ones fall out by age.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any, Hashable


class LruCache:
    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> Any | None:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)  # least recently used goes first
            return value

    def put(self, key: Hashable, value: Any) -> Any:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

"""One computation for many identical requests (the event loop's side of the API's caches).

When a change invalidates a page that 50 clients poll, the first request that misses starts the computation in
the thread pool and the others that miss on the same key await that same result, without a thread each: no
herd of identical queries, and no queue of threads handing a lock (and the GIL) to one another.
"""

from __future__ import annotations

import asyncio
import functools
from typing import Any, Callable, Hashable

from starlette.concurrency import run_in_threadpool


class SingleFlight:
    def __init__(self) -> None:
        self._running: dict[Hashable, asyncio.Future] = {}

    async def run(self, key: Hashable, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)`` in the thread pool, or the result of the run already going for ``key``.
        Its exception, if any, reaches every waiter. A waiter that goes away (client disconnect) does not
        cancel the run the others wait for."""
        future = self._running.get(key)
        if future is None:
            future = asyncio.ensure_future(run_in_threadpool(fn, *args, **kwargs))
            self._running[key] = future
            future.add_done_callback(functools.partial(self._done, key))
        return await asyncio.shield(future)

    def _done(self, key: Hashable, future: asyncio.Future) -> None:
        self._running.pop(key, None)
        if not future.cancelled():
            future.exception()  # retrieved, so asyncio logs nothing when every waiter had gone

    def __len__(self) -> int:
        return len(self._running)

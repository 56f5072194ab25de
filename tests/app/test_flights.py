"""app.flights.SingleFlight: concurrent misses of one key share one computation in the thread pool."""

import asyncio
import threading
import time

import pytest

from app.flights import SingleFlight


def test_concurrent_calls_of_one_key_share_one_run_and_other_keys_do_not():
    calls = []

    def compute(key):
        calls.append((key, threading.current_thread().name))
        time.sleep(0.1)
        return f"body {key} #{len(calls)}"

    async def main():
        flights = SingleFlight()
        results = await asyncio.gather(*(flights.run(k, compute, k) for k in ["a"] * 20 + ["b"] * 5))
        assert len(flights) == 0  # nothing left behind
        later = await flights.run("a", compute, "a")  # a run that has ended is not reused
        return results, later

    results, later = asyncio.run(main())
    assert sorted(k for k, _ in calls) == ["a", "a", "b"]
    assert len(set(results[:20])) == 1 and len(set(results[20:])) == 1 and results[0] != results[20]
    assert later not in results
    assert all(name != threading.main_thread().name for _, name in calls)  # the work ran in the thread pool


def test_an_error_reaches_every_waiter_and_a_waiter_that_leaves_cancels_nothing():
    calls = []

    def fail():
        calls.append(1)
        time.sleep(0.05)
        raise LookupError("no run with id 7")

    def slow():
        calls.append(2)
        time.sleep(0.2)
        return "done"

    async def main():
        flights = SingleFlight()
        errors = await asyncio.gather(*(flights.run("x", fail) for _ in range(5)), return_exceptions=True)
        assert all(isinstance(e, LookupError) and "id 7" in str(e) for e in errors)
        leaver = asyncio.ensure_future(flights.run("y", slow))
        stayer = asyncio.ensure_future(flights.run("y", slow))
        await asyncio.sleep(0.05)
        leaver.cancel()  # a client that disconnected
        with pytest.raises(asyncio.CancelledError):
            await leaver
        return await stayer

    assert asyncio.run(main()) == "done"
    assert calls == [1, 2]

"""core.io.frames: running an iterator ahead in a background thread."""
from __future__ import annotations

import threading

import pytest

from mocap.core.io.frames import run_ahead


def test_run_ahead_yields_everything_in_order_from_another_thread():
    seen = []

    def gen():
        for i in range(20):
            seen.append(threading.current_thread().name)
            yield i
    assert list(run_ahead(gen(), depth=3)) == list(range(20))
    assert set(seen) == {"mocap-run-ahead"}
    assert list(run_ahead(iter([]))) == []


def test_run_ahead_raises_at_the_failing_item_and_closes_the_source_when_stopped():
    def bad():
        yield 1
        raise ValueError("frame 2 is broken")
    it = run_ahead(bad())
    assert next(it) == 1
    with pytest.raises(ValueError, match="frame 2"):
        next(it)

    closed = threading.Event()

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()
    it = run_ahead(endless(), depth=2)
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    it.close()
    assert closed.wait(5)
    assert not any(t.name == "mocap-run-ahead" for t in threading.enumerate())

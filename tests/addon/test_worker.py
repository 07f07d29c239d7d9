"""The worker-thread step generator behind Acquire Model and Track."""
from __future__ import annotations

import threading
import time

import pytest

from mocap.addon.worker import Cancelled, thread_steps
from mocap.core.errors import MocapError


def _count(n, *, progress, delay=0.01, fail_at=None):
    for i in range(n):
        if i == fail_at:
            raise MocapError(f"bad frame {i}")
        time.sleep(delay)
        progress((i + 1) / n, f"frame {i + 1} of {n}")
    return threading.current_thread().name, n


def _drain(gen):
    steps = []
    while True:
        try:
            steps.append(next(gen))
        except StopIteration as stop:
            return steps, stop.value


def test_result_and_progress_come_back():
    steps, (thread_name, n) = _drain(thread_steps(_count, 20, poll_s=0.005))
    assert n == 20
    assert thread_name != threading.current_thread().name   # it ran elsewhere
    fractions = [f for f, _ in steps]
    assert fractions == sorted(fractions) and 0 < len(steps)
    assert all(0.0 <= f <= 1.0 for f in fractions)


def test_errors_are_raised_on_the_callers_thread():
    with pytest.raises(MocapError, match="bad frame 3"):
        _drain(thread_steps(_count, 10, fail_at=3, poll_s=0.005))


def test_closing_cancels_the_worker():
    seen = {}

    def slow(*, progress):
        try:
            for i in range(1000):
                time.sleep(0.005)
                progress(i / 1000, "working")
        except Cancelled:
            seen["cancelled"] = True
            raise
        seen["finished"] = True

    gen = thread_steps(slow, poll_s=0.005)
    for _ in range(3):
        next(gen)
    t0 = time.perf_counter()
    gen.close()
    assert seen == {"cancelled": True}          # stopped at its next progress call
    assert time.perf_counter() - t0 < 1.0

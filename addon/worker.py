"""Long core computations off Blender's main thread, as a step generator.

Acquisition and tracking are pure NumPy/OpenCV (``core``) and take seconds to minutes.
:func:`thread_steps` runs such a function in a worker thread and turns its progress
callbacks into the ``(fraction, message)`` steps that :class:`..operators._StepOperator`
shows in the status bar; closing the generator (Esc) asks the worker to stop at its next
progress call.  The worker never touches ``bpy`` data (BLENDER_NOTES.md: threads may run
NumPy but not bpy); its result is handed back through a queue and the operator writes
Blender data on the main thread.
"""
from __future__ import annotations

import queue
import threading
import time

from ..core.errors import MocapError

__all__ = ["Cancelled", "thread_steps"]


class Cancelled(MocapError):
    """The user cancelled a long operation."""


def thread_steps(fn, *args, poll_s: float = 0.05, **kwargs):
    """Run ``fn(*args, progress=callback, **kwargs)`` in a thread; yield its progress.

    ``callback(fraction, message)`` is what ``fn`` calls (fraction 0..1).  The generator
    yields ``(fraction, message)`` about every ``poll_s`` seconds while ``fn`` runs and
    returns its result; an exception raised by ``fn`` is re-raised here, on the caller's
    thread.  Closing the generator makes the next callback raise :class:`Cancelled` in
    the worker and waits for it to end.
    """
    events: queue.Queue = queue.Queue()
    stop = threading.Event()
    state = {"fraction": 0.0, "message": "starting"}

    def callback(fraction: float, message: str = "") -> None:
        if stop.is_set():
            raise Cancelled("cancelled")
        state["fraction"], state["message"] = float(min(max(fraction, 0.0), 1.0)), message

    def work():
        try:
            events.put(("ok", fn(*args, progress=callback, **kwargs)))
        except BaseException as exc:  # handed to the main thread, re-raised there
            events.put(("error", exc))

    thread = threading.Thread(target=work, name=f"mocap-{getattr(fn, '__name__', 'work')}", daemon=True)
    thread.start()
    try:
        while True:
            try:
                kind, value = events.get(timeout=poll_s)
            except queue.Empty:
                yield state["fraction"], state["message"]
                continue
            if kind == "error":
                raise value
            return value
    finally:
        if thread.is_alive():
            stop.set()
            thread.join()

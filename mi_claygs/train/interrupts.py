"""Ctrl-C between training iterations, never inside one."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Callable, Iterator


@contextlib.contextmanager
def interrupts_between_steps() -> Iterator[Callable[[], bool]]:
    """Holds a Ctrl-C (SIGINT) until the running iteration is done: yields a function that says
    whether one came. Raised inside a step, KeyboardInterrupt could leave the surfels half
    updated, or reach Dr.Jit inside a custom operation, which reports it as another error. A
    second Ctrl-C interrupts at once. Outside the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    got: list = []

    def handler(signum, frame):
        if got:
            raise KeyboardInterrupt
        got.append(signum)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: bool(got)
    finally:
        signal.signal(signal.SIGINT, previous)

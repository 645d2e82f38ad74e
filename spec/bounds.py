"""A time limit on a call into user code that runs in this process (an adapter, a map factory, a
scene reader): the interpreter's own alarm (`signal.setitimer`, SIGALRM), so a call that sleeps,
waits on a socket or loops in Python ends as `TimeLimitExceeded` after its limit, and whoever
made the call records a clear failure and goes on to a verdict.

    with deadline(seconds, what): ...      the block, bounded (None or 0: unbounded)

What it cannot bound: a call that never returns to the interpreter (a loop inside compiled
code); only a child process that can be killed bounds that (`mmtp conform --isolate`, an
encode's worker processes). It works in the main thread of a POSIX process (elsewhere it
bounds nothing, and says so through `available()`); limits nest, the inner one holding.

Standard library only.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager


class TimeLimitExceeded(TimeoutError):
    """A bounded call ran past its limit; the message names what it was and the limit."""


def available() -> bool:
    """Whether `deadline` can bound a call here (POSIX, the main thread)."""
    return hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()


@contextmanager
def deadline(seconds: float | None, what: str) -> Iterator[None]:
    """Run the block with a limit of `seconds` (None or 0: none); past it, `TimeLimitExceeded`
    naming `what` is raised inside the block (again every second, should the block swallow it)."""
    if not seconds or not available():
        yield
        return
    if not seconds > 0:
        raise ValueError(f"deadline: expected a number of seconds > 0, got {seconds!r}")
    start = time.monotonic()

    def expire(signum, frame):
        raise TimeLimitExceeded(f"{what} did not finish within {seconds:g} s (it ran {time.monotonic() - start:.1f} s)")

    previous_handler = signal.signal(signal.SIGALRM, expire)
    previous_left, previous_interval = signal.setitimer(signal.ITIMER_REAL, seconds, 1.0)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous_handler)
        if previous_left:  # an outer limit: what is left of it runs on
            left = max(previous_left - (time.monotonic() - start), 1e-3)
            signal.setitimer(signal.ITIMER_REAL, left, previous_interval)


__all__ = ["TimeLimitExceeded", "available", "deadline"]

"""A time limit on a call into user code that runs in this process (an adapter, a map factory, a
scene reader): the interpreter's own alarm (`signal.setitimer`, SIGALRM), so a call that sleeps,
waits on a socket or loops in Python ends as `TimeLimitExceeded` after its limit, and whoever
made the call records a clear failure and goes on to a verdict.

    with deadline(seconds, what, flag): ...    the block, bounded (None or 0: unbounded); past
                                               it: "WHAT did not finish within S s (FLAG sets the limit)"

`TimeLimitExceeded` is a BaseException, as KeyboardInterrupt is: user code's `except Exception`
does not swallow it, nor does a layer that turns a library's errors into messages; whoever set
the limit catches it. Should the block swallow it all the same, it is raised again every second.

What it cannot bound: a call that never returns to the interpreter (a loop inside compiled
code); only a child process that can be killed bounds that (`mmtp conform --isolate`, an
encode's worker processes). It works in the main thread of a POSIX process only: elsewhere
(a thread, Windows) the block runs unbounded, and `available()` says so. The previous SIGALRM
handler and timer are restored on the way out; limits nest, the one that ends first holding.

Standard library only.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager


class TimeLimitExceeded(BaseException):
    """A bounded call ran past its limit; the message names what it was and the limit."""


def available() -> bool:
    """Whether `deadline` can bound a call here (POSIX, the main thread)."""
    return hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()


@contextmanager
def deadline(seconds: float | None, what: str, flag: str | None = None) -> Iterator[None]:
    """Run the block with a limit of `seconds` (None or 0: none); past it, `TimeLimitExceeded`
    ("`what` did not finish within `seconds` s (`flag` sets the limit)") is raised inside the block."""
    if seconds is not None and not (isinstance(seconds, (int, float)) and seconds >= 0):
        raise ValueError(f"deadline: expected a number of seconds >= 0 or None, got {seconds!r}")
    previous_left, previous_interval = signal.getitimer(signal.ITIMER_REAL) if available() else (0.0, 0.0)
    if not seconds or not available() or 0 < previous_left <= seconds:  # unbounded, or an outer limit ends first
        yield
        return
    start = time.monotonic()
    armed = [True]  # False from the moment the block is over: an alarm then is no longer the block's

    def expire(signum, frame):
        if armed[0]:
            raise TimeLimitExceeded(f"{what} did not finish within {seconds:g} s"
                                    + (f" ({flag} sets the limit)" if flag else ""))

    previous_handler = signal.signal(signal.SIGALRM, expire)
    try:
        try:
            signal.setitimer(signal.ITIMER_REAL, seconds, 1.0)  # again every second, should it be swallowed
            yield
        finally:
            armed[0] = False
    finally:  # reached even if the alarm went off just as the block ended (then that is what propagates)
        armed[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous_handler)
        if previous_left:  # an outer timer: what is left of it runs on
            left = max(previous_left - (time.monotonic() - start), 1e-3)
            signal.setitimer(signal.ITIMER_REAL, left, previous_interval)


__all__ = ["TimeLimitExceeded", "available", "deadline"]

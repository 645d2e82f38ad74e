"""Repeated timings (median and spread after warm-up), thread limits, and peak memory.

Every figure of `mmtp bench` is `repeat(...)`'s median over `repeats` calls after `warmup`
calls, with the fastest and slowest call as its spread: on a shared machine the noise is
one-sided (other processes only ever slow a run down), so the spread says how far to trust
the median.

Threads: `thread_limits(n)` sets torch's intra-op threads and, through `threadpoolctl`, every
BLAS / OpenMP pool NumPy or torch loaded (the fix for BLAS oversubscribing a small shared
machine; no environment variables). The pools it saw are reported beside the figures.
"""

from __future__ import annotations

import contextlib
import resource
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any


def repeat(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> dict[str, Any]:
    """Time `fn()` `repeats` times after `warmup` untimed calls; seconds, wall clock."""
    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeat: expected repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return summary(times, warmup)


def summary(times: list[float], warmup: int = 0) -> dict[str, Any]:
    """Median, min and max of per-call seconds, with the calls themselves (`times_s`)."""
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "repeats": len(times), "warmup": warmup, "times_s": list(times)}


@contextlib.contextmanager
def thread_limits(threads: int) -> Iterator[list[dict[str, Any]]]:
    """Run with `threads` threads in torch (if imported) and in every BLAS/OpenMP pool; yields the pools."""
    from threadpoolctl import threadpool_info, threadpool_limits

    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    with threadpool_limits(limits=threads):
        if torch is not None:
            torch.set_num_threads(threads)
        try:
            yield [{"api": p.get("user_api"), "library": p.get("internal_api"), "threads": p.get("num_threads")}
                   for p in threadpool_info()]
        finally:
            if torch is not None:
                torch.set_num_threads(before)


def peak_rss_bytes() -> int:
    """This process's peak resident set size so far (Linux reports kilobytes)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(rss) * (1 if sys.platform == "darwin" else 1024)

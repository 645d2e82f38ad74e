"""The C port (`ports/c`) as an implementation under test: `mmtp conform --impl c`.

The factory builds the port with the system's C compiler if needed (`mmtp.ports.c.build`)
and runs it as a child process through the process protocol (`mmtp.conformance.process`),
exactly as `--impl "exec:$(python -m mmtp.ports.c.build)"` would: the suite sees it only
through its standard input and output. Capabilities: forward, attention, intermediates.
"""

from __future__ import annotations

from mmtp.spec import Config

from ..process import DEFAULT_START_TIMEOUT, DEFAULT_TIMEOUT, ProcessAdapter


def make_adapter(config: Config, timeout: float = DEFAULT_TIMEOUT,
                 start_timeout: float = DEFAULT_START_TIMEOUT) -> ProcessAdapter:
    """The built C port as a process adapter (`--timeout` and `--start-timeout` reach it)."""
    from mmtp.ports.c.build import build

    return ProcessAdapter([str(build())], config, timeout=timeout, start_timeout=start_timeout, label="c")

"""The `mmtp` command line. Each subsystem adds its own subcommands through `register`.

    mmtp params [--impl reference|torch] [--config FILE.json]   parameter counts, layer by layer
    mmtp conform --impl torch|reference|module:factory          the conformance suite
    mmtp scenes inspect|encode ...                              Argoverse and synthetic scenes

Nothing here imports torch until a subcommand that needs it runs. Errors are one line on
stderr naming what is wrong (exit 2); `--debug` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence

# Subsystems that contribute subcommands: each module has `register(subparsers)`.
SUBSYSTEMS = (
    "mmtp.params",
    "mmtp.conformance.cli",
    "mmtp.scenes.cli",
    "mmtp.ports.cli",
    "mmtp.conformance.vectors.cli",
    "mmtp.viz.cli",
    "mmtp.demo",
    "mmtp.training_cli",
    "mmtp.benchmarks.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mmtp", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBSYSTEMS:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"mmtp {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the user sees one line; --debug shows where it came from
        if args.debug:
            traceback.print_exc()
        kind = "" if isinstance(exc, (ValueError, FileNotFoundError)) else f"{type(exc).__name__}: "
        print(f"mmtp {args.command}: error: {kind}{exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

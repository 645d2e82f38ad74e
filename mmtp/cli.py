"""The `mmtp` command line. Each subsystem adds its own subcommands through `register`.

    mmtp params [--impl reference|torch] [--config FILE.json]   parameter counts, layer by layer
    mmtp conform --impl torch|reference|module:factory          the conformance suite
    mmtp scenes inspect|encode ...                              Argoverse and synthetic scenes

Nothing here imports torch until a subcommand that needs it runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# Subsystems that contribute subcommands: each module has `register(subparsers)`.
SUBSYSTEMS = ("mmtp.reference.cli", "mmtp.conformance.cli", "mmtp.scenes.cli")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mmtp", description=__doc__.split("\n")[0])
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBSYSTEMS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a real missing dependency inside the module: say so
                raise
            continue  # subsystem not built yet
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"mmtp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

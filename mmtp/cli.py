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
    parser = argparse.ArgumentParser(
        prog="mmtp", description="Multi-modal motion prediction (Huang, Mo and Lv, ICRA 2022): train, evaluate and "
        "predict with the model, check any implementation against its NumPy reference, draw its attention, "
        "encode Argoverse data. `mmtp COMMAND --help` for each command.")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBSYSTEMS:
        importlib.import_module(name).register(subparsers)
    return parser


def extra_providing(module: str) -> str | None:
    """The smallest of mmtp's extras (pyproject.toml's optional dependencies, read from the
    installed package's metadata) that installs the top-level module `module`; None when no
    extra does (then the missing module is not one of mmtp's optional dependencies)."""
    import importlib.metadata
    import re

    try:
        requirements = importlib.metadata.metadata("mmtp").get_all("Requires-Dist") or []
    except importlib.metadata.PackageNotFoundError:
        return None
    wanted = module.split(".")[0].lower().replace("-", "_")
    extras: dict[str, list[str]] = {}
    for requirement in requirements:
        found = re.match(r"\s*([A-Za-z0-9_.-]+)[^;]*;\s*extra\s*==\s*['\"]([^'\"]+)['\"]", requirement)
        if found:
            extras.setdefault(found.group(2), []).append(found.group(1).lower().replace("-", "_"))
    providing = [name for name, dists in extras.items() if wanted in dists]
    return min(providing, key=lambda name: (name == "dev", len(extras[name]), name), default=None)


def missing_extra_hint(exc: BaseException) -> str | None:
    """"install mmtp[EXTRA] ..." when exc, or what caused it, is a missing module that one of
    mmtp's extras installs; None otherwise."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, ModuleNotFoundError) and exc.name:
            extra = extra_providing(exc.name)
            if extra:
                return f"install mmtp[{extra}] (pip install 'mmtp[{extra}]'), which brings {exc.name.split('.')[0]}"
        exc = exc.__cause__ or exc.__context__
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (argparse printed it), or --help
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"mmtp {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `mmtp ... | head`: the reader has gone; nothing more to say
        sys.stderr.close()
        return 0
    except Exception as exc:  # the user sees one line; --debug shows where it came from
        if args.debug:
            traceback.print_exc()
        hint = missing_extra_hint(exc)
        kind = "" if isinstance(exc, (ValueError, FileNotFoundError)) or hint else f"{type(exc).__name__}: "
        message = " ".join(f"{kind}{exc}{': ' + hint if hint else ''}".split())  # one line, whatever a library said
        print(f"mmtp {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

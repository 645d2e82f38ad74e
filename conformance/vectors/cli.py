"""`mmtp vectors export DIR` and `mmtp vectors check DIR --impl ...` (docs/vectors.md).

    mmtp vectors export DIR [--config small|paper|FILE.json] [--seed 0] [--overwrite]
        real Argoverse 2 scenes are added when MMTP_ARGOVERSE2_DIR is set (--real N of them)
    mmtp vectors check DIR --impl reference|torch|torch64|onnx|keras|module:factory|exec:COMMAND [--json FILE]
        [--isolate] [--timeout S] [--start-timeout S]

`check` exits 0 when every supported output is within its tolerance (and at least one was
checked), 1 when one is not, nothing was checked (no case, nothing supported) or a `--require`d
capability is missing, 2 when the set is refused (a hash mismatch, a path leaving the folder, a
bad manifest: tolerances that are not finite numbers >= 0 included).
"""

from __future__ import annotations

import argparse
import os
import sys

from mmtp.spec import CONFIG_METAVAR, named_configs_help
from mmtp.spec.flags import IMPLEMENTATION, OPTIONAL_COUNT, SEED, ConfigArg, InputFolder, NewFolder, OutputFile

from ..adapters import adapters_help
from ..cli import REQUIRE, add_process_options


def _config(value: str):
    from mmtp.spec import Config

    return Config.resolve(value)


def _export(args: argparse.Namespace) -> int:
    from .export import export_vectors

    real = os.environ.get("MMTP_ARGOVERSE2_DIR") if args.real > 0 else None
    manifest = export_vectors(args.dir, _config(args.config), seed=args.seed, argoverse2_dir=real,
                              real_limit=args.real, overwrite=args.overwrite)
    size = sum(f["bytes"] for f in manifest["files"].values())
    print(f"wrote {len(manifest['cases'])} cases, {len(manifest['weights'])} weight groups, "
          f"{len(manifest['files'])} files ({size / 1e6:.2f} MB) to {args.dir}"
          + ("" if real else " (no real scenes: MMTP_ARGOVERSE2_DIR is not set)"))
    return 0


def _check(args: argparse.Namespace) -> int:
    from .check import check_vectors

    if os.getcwd() not in sys.path:  # like `python -m`: a factory in the current folder is importable
        sys.path.insert(0, os.getcwd())
    report = check_vectors(args.dir, args.impl, isolate=args.isolate, timeout=args.timeout,
                           start_timeout=args.start_timeout, require=args.require)
    print(report.table(every_row=args.every_row))
    if args.json:
        report.write_json(args.json)
        print(f"report written to {args.json}")
    return report.exit_code


def register(subparsers) -> None:
    p = subparsers.add_parser("vectors", help="golden vectors: export a language-neutral set, check an implementation")
    sub = p.add_subparsers(dest="vectors_command", metavar="ACTION")
    e = sub.add_parser("export", help="write a vector set from the reference (float64)")
    e.add_argument("dir", type=NewFolder(), metavar="DIR", help="a new (or, with --overwrite, an existing) folder for the set")
    e.add_argument("--config", type=ConfigArg(), default="small", metavar=CONFIG_METAVAR,
                   help=named_configs_help(default="small: a set of about 1 MB"))
    e.add_argument("--seed", type=SEED, default=0, help="weights and cases seed (default 0)")
    e.add_argument("--real", type=OPTIONAL_COUNT, default=1, metavar="N",
                   help="real Argoverse 2 scenarios to include from MMTP_ARGOVERSE2_DIR (default 1; 0 for none)")
    e.add_argument("--overwrite", action="store_true", help="replace the files of an existing set")
    e.set_defaults(func=_export)
    c = sub.add_parser("check", help="run an implementation through a vector set (exit 1 on any failure)")
    c.add_argument("dir", type=InputFolder(("vector set",)), metavar="DIR",
                   help="a vector set's folder (its manifest.json), e.g. tests/data/vectors/small")
    c.add_argument("--impl", required=True, type=IMPLEMENTATION, metavar="NAME|module:factory|exec:COMMAND",
                   help=f"a built-in adapter ({adapters_help()}), package.module:factory, or exec:COMMAND (a port "
                        "in any language, run as a child process: docs/protocol.md)")
    add_process_options(c)
    c.add_argument("--require", type=REQUIRE, default=(), metavar="CAP[,CAP...]",
                   help="capabilities the implementation must support (forward, loss, metrics, ...): an output "
                        "needing one that is not supported fails the run")
    c.add_argument("--json", type=OutputFile((".json",)), metavar="FILE",
                   help="also write the report as JSON (every case and output)")
    c.add_argument("--every-row", action="store_true",
                   help="one line per case and output (default: each output's worst case, failures in full)")
    c.set_defaults(func=_check)

    def usage(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=usage)


__all__ = ["register"]

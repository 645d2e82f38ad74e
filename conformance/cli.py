"""`mmtp conform`: run the conformance suite on an implementation; the exit code is the verdict.

    mmtp conform --impl torch                       the built-in torch model (float32)
    mmtp conform --impl reference                   the NumPy reference itself
    mmtp conform --impl mypkg.port:make_adapter     a third-party implementation
    mmtp conform --impl "exec:./my-port --flag"     a port in any language, over the process protocol
    mmtp conform --impl torch --isolate             an in-process adapter in a child process (timeouts)
    mmtp conform --impl torch64 --profile thorough --json report.json
    mmtp conform --list                             the checks, with what each needs

`module:factory` is imported with the current folder on the path (as `python -m` would).

Exit codes: 0 every selected check ran, none failed (passed, not supported, skipped or
xfail), at least one ran, and every `--require`d capability was there; 1 a check failed or
errored (an adapter raising anything, SystemExit(0) included, is an error), an expected
failure passed, nothing was checked (no check ran), a required capability was missing, or
the run did not complete; 2 a usage error (an unknown check or file, an implementation that
cannot be loaded).
Nothing here imports hypothesis or torch until the command runs.
"""

from __future__ import annotations

import argparse
import os
import sys

from mmtp.spec import CONFIG_METAVAR, named_configs_help
from mmtp.spec.flags import (IMPLEMENTATION, OPTIONAL_PROCESSES, SECONDS, SEED, ConfigArg, InputFile, NameList,
                             OutputFile, Text)

from .adapter import CAPABILITIES

from .adapters import ADAPTERS, adapters_help


REQUIRE = NameList(tuple(CAPABILITIES), "capabilities")


def _config_arg(value: str):
    """A named configuration stays a name (reports and reproduction commands name it); a file is read."""
    from mmtp.spec import NAMED_CONFIGS, Config

    return value if value in NAMED_CONFIGS else Config.resolve(value)


def add_process_options(parser) -> None:
    """`--isolate`, `--timeout` and `--start-timeout`, for `mmtp conform` and `mmtp vectors check`."""
    parser.add_argument("--isolate", action="store_true",
                        help="run the implementation (a name or module:factory) in a child process over the process "
                             "protocol, so that a hang, a crash or an exit fails the check instead of the run")
    parser.add_argument("--timeout", type=SECONDS, metavar="S",
                        help="seconds each request to a port in a child process (exec:, c or --isolate) may take, "
                             "its reply included, and each call into an in-process adapter (default 60)")
    parser.add_argument("--start-timeout", type=SECONDS, metavar="S",
                        help="seconds such a port may take to start and say hello, and an in-process adapter its "
                             "module's import and its factory (default 120)")


def _conform(args: argparse.Namespace) -> int:
    from .checks import all_checks
    from .runner import read_id_list, run_suite

    if args.list:
        for check in all_checks():
            print(f"{check.name:<42} needs {', '.join(check.requires):<28} {check.doc}")
        return 0
    if os.getcwd() not in sys.path:  # like `python -m`: a factory in the current folder is importable
        sys.path.insert(0, os.getcwd())
    if not args.impl:
        print(f"mmtp conform: error: --impl is required ({', '.join(ADAPTERS)}, package.module:factory or "
              "exec:COMMAND)",
              file=sys.stderr)
        return 2
    configs = [_config_arg(c) for c in args.config] if args.config else None
    skip = [p for f in args.skip for p in read_id_list(f)]
    xfail = [p for f in args.xfail for p in read_id_list(f)]

    def progress(result) -> None:
        if not args.quiet:
            print(f"  {result.name:<30} {result.status:<13} {result.examples:>4} examples  {result.seconds:5.1f}s",
                  file=sys.stderr, flush=True)

    report = run_suite(args.impl, profile=args.profile, seed=args.seed, checks=args.check or None,
                       configs=configs, skip=skip, xfail=xfail, shrink=not args.no_shrink, progress=progress,
                       blas_threads=args.blas_threads or None, isolate=args.isolate, timeout=args.timeout,
                       start_timeout=args.start_timeout, require=args.require)
    print(report.table())
    if args.stats:
        print("\n" + report.coverage())
    if args.junit_xml:
        try:
            report.write_junit_xml(args.junit_xml)
        except OSError as exc:
            print(f"mmtp conform: error: --junit-xml {args.junit_xml!r}: cannot write the report ({exc})",
                  file=sys.stderr)
            return 2
        print(f"JUnit XML report written to {args.junit_xml}")
    if args.json:
        try:
            report.write_json(args.json)
        except OSError as exc:  # say so rather than a traceback; the table above holds the verdict
            print(f"mmtp conform: error: --json {args.json!r}: cannot write the report ({exc})", file=sys.stderr)
            return 2
        print(f"report written to {args.json}")
    return report.exit_code


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "conform", help="run the conformance suite on an implementation (exit code = verdict)",
        description=__doc__.split("\n\n")[0])
    p.add_argument("--impl", type=IMPLEMENTATION, metavar="NAME|module:factory|exec:COMMAND",
                   help=f"a built-in adapter ({adapters_help()}), package.module:factory, or exec:COMMAND (a port "
                        "in any language, run as a child process: docs/protocol.md)")
    add_process_options(p)
    p.add_argument("--profile", choices=("ci", "thorough"), default="ci",
                   help="ci: few examples, small configuration (default); thorough: many, small and paper")
    p.add_argument("--seed", type=SEED, default=0, help="hypothesis seed (default 0); the same seed reproduces a run")
    p.add_argument("--json", type=OutputFile((".json",)), metavar="PATH", help="also write a machine-readable report")
    p.add_argument("--junit-xml", type=OutputFile((".xml",)), metavar="PATH", help="also write a JUnit XML report (one test case per check)")
    p.add_argument("--blas-threads", type=OPTIONAL_PROCESSES, default=1, metavar="N",
                   help="BLAS / OpenMP threads per process during the run (default 1; 0 leaves them as they are)")
    p.add_argument("--check", action="append", type=Text("a check name, a section or a glob", example="determinism.forward"), metavar="NAME",
                   help="run only these checks (a name, a section such as 'masking', or a glob); repeatable")
    p.add_argument("--config", action="append", type=ConfigArg(), metavar=CONFIG_METAVAR,
                   help="the configuration(s) to run on instead of the profile's, repeatable: " + named_configs_help(None))
    p.add_argument("--skip", action="append", default=[], type=InputFile(("id list",)), metavar="FILE",
                   help="a file of check names or patterns to skip, one a line")
    p.add_argument("--xfail", action="append", default=[], type=InputFile(("id list",)), metavar="FILE",
                   help="a file of checks expected to fail, one a line (a passing one fails the run)")
    p.add_argument("--no-shrink", action="store_true", help="report the first failing example without shrinking it")
    p.add_argument("--require", type=REQUIRE, default=(), metavar="CAP[,CAP...]",
                   help="capabilities the implementation must have (" + ", ".join(CAPABILITIES) + "): the run fails "
                        "if it lacks one or a check needing only these is not supported")
    p.add_argument("--list", action="store_true", help="list the checks and exit")
    p.add_argument("--stats", action="store_true",
                   help="also print, for each dimension of the contract's domain, how often each value was drawn")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=_conform)

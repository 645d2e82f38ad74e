"""Two JSON reports of `mmtp conform`, compared check for check: did a change of the suite (or
of an implementation) change any result?

    python -m mmtp.conformance.compare_reports OLD.json NEW.json [--rename batch.=batch_independence. ...]

Compared: the verdict, exit code, counts, dtype, capabilities, profile, seed, configurations
and the tolerance table; then, for every check (matched by name after the renames), its
status, configuration, number of examples, message, falsifying example and every comparison
(quantity, passed, max abs, max rel, err/tol, atol, rtol, reason, detail, size), with the
worst fraction of tolerance and where. Left out: wall times (`seconds`), the environment, the
check's one-line doc and the reproduction command (which name the check). Floats must be
equal exactly: the suite is deterministic from its seed.

Exit status 0 when the reports agree, 1 with one line per difference otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence

# The id renames of issue 14 (check ids equal their module's name).
ISSUE_14_RENAMES = (("batch.", "batch_independence."), ("wta.", "winner_take_all."))

TOP_LEVEL = ("verdict", "exit_code", "counts", "dtype", "capabilities", "profile", "seed", "configs", "tolerances",
             "worst_fraction_of_tolerance")
PER_CHECK = ("status", "config", "examples", "message", "falsifying_example", "worst_fraction_of_tolerance",
             "worst_quantity", "comparisons")
IGNORED_PER_CHECK = ("seconds", "doc", "reproduce", "name")


def renamed(name: str | None, renames: Sequence[tuple[str, str]]) -> str | None:
    """`name` with the first matching prefix replaced."""
    if name is None:
        return None
    for old, new in renames:
        if name.startswith(old):
            return new + name[len(old):]
    return name


def _checks(report: Mapping, renames) -> dict[tuple[str, str], dict]:
    return {(renamed(c["name"], renames), c["config"]): c for c in report["checks"]}


def differences(old: Mapping, new: Mapping, renames: Sequence[tuple[str, str]] = ISSUE_14_RENAMES) -> list[str]:
    """Every difference between two reports (old ids renamed), as lines; [] when they agree."""
    out = []
    for key in TOP_LEVEL:
        if old.get(key) != new.get(key):
            out.append(f"{key}: {old.get(key)!r} -> {new.get(key)!r}")
    where_old, where_new = old.get("worst_at"), new.get("worst_at")
    if renamed(where_old, renames) != where_new:
        out.append(f"worst_at: {where_old!r} -> {where_new!r}")
    a, b = _checks(old, renames), _checks(new, renames)
    if list(a) != list(b):
        out.append(f"checks: only in old {sorted(set(a) - set(b))}, only in new {sorted(set(b) - set(a))}"
                   + ("" if set(a) != set(b) else "; same checks in another order"))
    for key in a.keys() & b.keys():
        for field in PER_CHECK:
            if a[key].get(field) != b[key].get(field):
                out.append(f"{key[0]} [{key[1]}] {field}: {a[key].get(field)!r} -> {b[key].get(field)!r}")
        extra = set(a[key]) ^ set(b[key])
        if extra:
            out.append(f"{key[0]} [{key[1]}]: fields only on one side {sorted(extra)}")
    return out


def _rename_arg(text: str) -> tuple[str, str]:
    old, sep, new = text.partition("=")
    if not sep or not old:
        raise argparse.ArgumentTypeError(f"--rename {text!r}: expected OLD=NEW, a prefix of check ids")
    return old, new


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmtp.conformance.compare_reports", description=__doc__.split("\n\n")[0])
    parser.add_argument("old")
    parser.add_argument("new")
    parser.add_argument("--rename", action="append", type=_rename_arg, metavar="OLD=NEW",
                        help="a check-id prefix renamed between the reports (default: issue 14's renames)")
    args = parser.parse_args(argv)
    reports = []
    for path in (args.old, args.new):
        try:
            with open(path, encoding="utf-8") as f:
                reports.append(json.load(f))
        except (OSError, ValueError) as exc:
            print(f"compare_reports: error: {path!r}: {exc}", file=sys.stderr)
            return 2
    lines = differences(*reports, renames=tuple(args.rename) if args.rename else ISSUE_14_RENAMES)
    for line in lines:
        print(line)
    n = len(reports[1]["checks"])
    print(f"{args.old} vs {args.new}: " + (f"{len(lines)} differences" if lines else f"the same, check for check ({n} checks)"))
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())

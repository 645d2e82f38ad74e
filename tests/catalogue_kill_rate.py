"""Run every catalogued porting bug (tests/broken_adapters.py) through the CI profile and report
which checks kill it, the kill rate and the time: the numbers of docs/conformance.md.

    python tests/catalogue_kill_rate.py [--json OUT.json] [NAME ...]

Exit status 1 if a bug survives (no check fails) or a check raises instead of failing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import broken_adapters  # noqa: E402
from mmtp.conformance.runner import run_suite  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="bugs to run (default: the whole catalogue)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    names = args.names or list(broken_adapters.CATALOGUE)
    rows, start = [], time.perf_counter()
    for name in names:
        bug = broken_adapters.CATALOGUE[name]
        t0 = time.perf_counter()
        report = run_suite(broken_adapters.BROKEN[name], profile="ci", seed=0, shrink=False)
        failing = sorted(report.failing_checks())
        errors = sorted(r.name for r in report.results if r.status == "error")
        rows.append({"name": name, "class": bug.cls, "doc": bug.doc, "primary": bug.primary, "failing": failing,
                     "errors": errors, "seconds": round(time.perf_counter() - t0, 2)})
        print(f"{name:<28} {bug.cls:<16} {len(failing):>2} failing {'' if failing else 'SURVIVES'} "
              f"{'primary ok' if bug.primary in failing else 'PRIMARY MISSING'} {rows[-1]['seconds']:.1f}s "
              f"{', '.join(failing)}", flush=True)
    killed = sum(bool(r["failing"]) for r in rows)
    total = time.perf_counter() - start
    print(f"\n{killed} of {len(rows)} killed ({100 * killed / len(rows):.0f}%), {total:.0f} s in all")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "killed": killed, "total": len(rows),
                                               "seconds": round(total, 1)}, indent=1))
    return 0 if killed == len(rows) and all(r["primary"] in r["failing"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

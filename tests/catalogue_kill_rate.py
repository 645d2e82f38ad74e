"""Run every catalogued porting bug (tests/broken_adapters.py) through the CI profile and report
which checks kill it, the kill rate and the time: the numbers of docs/conformance.md.

    python tests/catalogue_kill_rate.py [--json OUT.json] [NAME ...]
        seed 0, every check: every check that fails for every bug
    python tests/catalogue_kill_rate.py --seeds 0-9 --until-killed [--json OUT.json] [NAME ...]
        each bug at each seed, its pinned check first, then the others one by one until one
        fails: whether the verdict depends on the seed

Exit status 1 if a bug survives at some seed (no check fails) or a check raises instead of
failing where the catalogue says it fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import broken_adapters  # noqa: E402
from mmtp.conformance.checks import all_checks  # noqa: E402
from mmtp.conformance.runner import run_suite  # noqa: E402


def seeds_of(text: str) -> list[int]:
    """"0-9" or "0,3,5" -> the seeds."""
    out = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        out += list(range(int(low), int(high or low) + 1))
    return out


def first_killing(name: str, seed: int) -> tuple[str | None, str | None, int]:
    """(the first check that fails for bug `name` at `seed`, its status, checks run), the pinned one first."""
    bug = broken_adapters.CATALOGUE[name]
    order = [bug.primary] + [c.name for c in all_checks() if c.name != bug.primary]
    for i, check in enumerate(order, 1):
        report = run_suite(broken_adapters.BROKEN[name], profile="ci", seed=seed, shrink=False, checks=[check])
        result = report.result(check)
        if result.status in ("failed", "error"):
            return check, result.status, i
    return None, None, len(order)


def until_killed(names: list[str], seeds: list[int]) -> tuple[list[dict], bool]:
    rows, ok = [], True
    for name in names:
        bug = broken_adapters.CATALOGUE[name]
        t0 = time.perf_counter()
        by_seed = {}
        for seed in seeds:
            check, status, _ = first_killing(name, seed)
            by_seed[seed] = {"check": check, "status": status}
        killed = [s for s, r in by_seed.items() if r["check"]]
        primary = [s for s, r in by_seed.items() if r["check"] == bug.primary and r["status"] == bug.outcome]
        ok &= len(killed) == len(seeds)
        rows.append({"name": name, "class": bug.cls, "primary": bug.primary, "killed_at": killed,
                     "primary_at": primary, "by_seed": by_seed, "seconds": round(time.perf_counter() - t0, 2)})
        print(f"{name:<32} {bug.cls:<16} killed at {len(killed)}/{len(seeds)} seeds, by {bug.primary} at "
              f"{len(primary)}/{len(seeds)} {rows[-1]['seconds']:.1f}s"
              + ("" if len(killed) == len(seeds) else f"  SURVIVES at {sorted(set(seeds) - set(killed))}"), flush=True)
    return rows, ok


def every_check(names: list[str], seed: int) -> tuple[list[dict], bool]:
    rows = []
    for name in names:
        bug = broken_adapters.CATALOGUE[name]
        t0 = time.perf_counter()
        report = run_suite(broken_adapters.BROKEN[name], profile="ci", seed=seed, shrink=False)
        failing = sorted(report.failing_checks())
        errors = sorted(r.name for r in report.results if r.status == "error")
        rows.append({"name": name, "class": bug.cls, "doc": bug.doc, "primary": bug.primary, "failing": failing,
                     "errors": errors, "seconds": round(time.perf_counter() - t0, 2)})
        print(f"{name:<28} {bug.cls:<16} {len(failing):>2} failing {'' if failing else 'SURVIVES'} "
              f"{'primary ok' if bug.primary in failing else 'PRIMARY MISSING'} {rows[-1]['seconds']:.1f}s "
              f"{', '.join(failing)}", flush=True)
    return rows, all(r["failing"] and r["primary"] in r["failing"] for r in rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="bugs to run (default: the whole catalogue)")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--seeds", default="0", help="hypothesis seeds, e.g. 0-9 (default 0)")
    parser.add_argument("--until-killed", action="store_true",
                        help="per bug and seed, run the pinned check first and stop at the first failing check")
    args = parser.parse_args(argv)
    names = args.names or list(broken_adapters.CATALOGUE)
    seeds = seeds_of(args.seeds)
    start = time.perf_counter()
    if args.until_killed:
        rows, ok = until_killed(names, seeds)
        killed = sum(len(r["killed_at"]) == len(seeds) for r in rows)
        summary = f"{killed} of {len(rows)} killed at every one of seeds {args.seeds}"
    else:
        if len(seeds) != 1:
            parser.error("every check at several seeds is a long run: give one seed, or --until-killed")
        rows, ok = every_check(names, seeds[0])
        killed = sum(bool(r["failing"]) for r in rows)
        summary = f"{killed} of {len(rows)} killed ({100 * killed / len(rows):.0f}%) at seed {seeds[0]}"
    total = time.perf_counter() - start
    print(f"\n{summary}, {total:.0f} s in all")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "killed": killed, "total": len(rows), "seeds": seeds,
                                               "seconds": round(total, 1)}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

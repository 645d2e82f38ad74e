"""Mutation testing of the project's own code with mutmut, and docs/mutation.md from its results.

    python tests/mutation.py                  every group below, then docs/mutation.md
    python tests/mutation.py spec loss        some groups (the table keeps the others' last results)
    python tests/mutation.py --report-only    docs/mutation.md from the last results

The configuration is `[tool.mutmut]` in pyproject.toml (what is mutated, which tests run);
tests/conftest.py makes the tests import the mutated copy. Each mutant runs the selected tests
that reach the function it changes; it is killed when one fails. A survivor is either a gap in
the tests (a test to write) or equivalent to the original (no input can tell them apart):
those are listed in EQUIVALENT below with the reason, and left out of the kill rate. Mutants no
selected test reaches ("no tests") count as not killed.

Not part of the default test run (it takes tens of minutes on the 2-core machine).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import re
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUPS = {  # name: mutmut's glob of mutant names
    "spec": "spec.*",
    "encoding": "scenes.encoding.*",
    "loss": "reference.loss.*",
    "metrics": "reference.metrics.*",
    "training": "torch_impl.training.*",
}
RESULTS = ROOT / "docs" / "mutation-results.json"  # the last results per mutant (the table is made from it)

# Survivors judged equivalent to the original: no valid input distinguishes them. Reviewed one by
# one (`mutmut show NAME` prints the change); the reason beside each.
EQUIVALENT: dict[str, str] = {}


def run_mutmut(names: list[str], jobs: int) -> None:
    """`mutmut run` under `nice` (the machine is shared), `jobs` mutants at a time."""
    start = time.perf_counter()
    subprocess.run(["nice", "-n", "10", sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs), *names],
                   cwd=ROOT, check=False)
    print(f"mutmut run ({len(names)} names or globs): {time.perf_counter() - start:.0f} s", flush=True)


def read_results() -> dict[str, str]:
    """{mutant name: status} for every mutant mutmut knows."""
    text = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout
    out = {}
    for line in text.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in name:
            out[name] = status
    return out


def change_of(name: str) -> str:
    """The changed line of a mutant, from `mutmut show`."""
    text = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=ROOT, capture_output=True,
                          text=True).stdout
    added = [line[1:].strip() for line in text.splitlines() if line.startswith("+") and not line.startswith("+++")]
    return added[0] if added else "?"


def module_of(name: str) -> str:
    """reference.loss.x_loss__mutmut_3 -> reference/loss.py (classes: spec.config.xǁConfigǁ... too)."""
    head = re.split(r"\.x[_ǁ]", name, maxsplit=1)[0]
    return head.replace(".", "/") + ".py"


def table(results: dict[str, str]) -> tuple[str, list[str]]:
    by_module: dict[str, Counter] = defaultdict(Counter)
    for name, status in results.items():
        kind = "equivalent" if name in EQUIVALENT and status == "survived" else status
        by_module[module_of(name)][kind] += 1
    lines = ["| module | mutants | killed (a test failed, or ran past 60x its time) | survived | no tests | equivalent | "
             "killed of the non-equivalent |",
             "|---|---|---|---|---|---|---|"]
    below = []
    total = Counter()
    for module in sorted(by_module):
        c = by_module[module]
        killed = c["killed"] + c["timeout"] + c["segfault"]
        counted = sum(c.values()) - c["equivalent"]
        rate = killed / counted if counted else 1.0
        total.update(c)
        if rate < 0.9:
            below.append(module)
        timeouts = f" ({c['timeout']} by a timeout)" if c["timeout"] else ""
        lines.append(f"| `{module}` | {sum(c.values())} | {killed}{timeouts} | {c['survived'] + c['suspicious']} | "
                     f"{c['no tests']} | {c['equivalent']} | {100 * rate:.1f}% |")
    killed = total["killed"] + total["timeout"] + total["segfault"]
    counted = sum(total.values()) - total["equivalent"]
    lines.append(f"| all | {sum(total.values())} | {killed} | {total['survived'] + total['suspicious']} | "
                 f"{total['no tests']} | {total['equivalent']} | {100 * killed / max(counted, 1):.1f}% |")
    return "\n".join(lines), below


def write_report(results: dict[str, str], seconds: dict[str, float]) -> None:
    text, below = table(results)
    survivors = sorted(n for n, s in results.items() if s in ("survived", "suspicious", "no tests")
                       and n not in EQUIVALENT)
    equivalents = sorted(n for n in EQUIVALENT if results.get(n) == "survived")
    page = ROOT / "docs" / "mutation.md"
    head = page.read_text().split("<!-- results -->")[0] if page.exists() else "# Mutation testing\n\n"
    body = ["<!-- results -->", "", text, ""]
    if seconds:
        body.append("Run times of `mutmut run` (2-core CPU dev machine, shared with other jobs): "
                    + ", ".join(f"{g} {s:.0f} s" for g, s in seconds.items()) + ".")
        body.append("")
    body.append("Below 90%: " + (", ".join(f"`{m}`" for m in below) if below else "none") + ".")
    body += ["", "### Survivors judged equivalent", ""]
    body += [f"- `{n}`: `{change_of(n)}` — {EQUIVALENT[n]}" for n in equivalents] or ["None."]
    body += ["", "### Survivors not killed (tests to write)", ""]
    body += [f"- `{n}` ({results[n]}): `{change_of(n)}`" for n in survivors] or ["None."]
    page.write_text(head + "\n".join(body) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("groups", nargs="*", help=f"groups to run: {', '.join(GROUPS)} (default: all)")
    parser.add_argument("--report-only", action="store_true", help="write docs/mutation.md from the last results")
    parser.add_argument("--mutants", metavar="GLOB", action="append", default=[],
                        help="run only these mutants (mutmut's names, e.g. 'torch_impl.training.state.*'), as a group")
    parser.add_argument("--only", choices=["all", "unfinished", "not-killed"], default="all",
                        help="which mutants of the groups to run: all of them (default), those without a result "
                             "(to go on after an interruption), or those the last results did not count as killed")
    parser.add_argument("--jobs", type=int, default=2, help="mutants run at a time (default 2)")
    args = parser.parse_args(argv)
    unknown = [g for g in args.groups if g not in GROUPS]
    if unknown:
        parser.error(f"unknown groups {unknown}; known are {list(GROUPS)}")
    groups = [GROUPS[g] for g in (args.groups or ([] if args.mutants else list(GROUPS)))] + args.mutants
    saved = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"results": {}, "seconds": {}}
    if not args.report_only:
        for glob in groups:
            start = time.perf_counter()
            pattern = re.compile(fnmatch.translate(glob))
            names = [glob]
            if args.only != "all" and (ROOT / "mutants").is_dir():
                current = read_results()  # a mutant whose function changed since is "not checked" again
                names = sorted(n for n, status in current.items() if pattern.match(n) and (
                    status == "not checked" or args.only == "not-killed" and n not in EQUIVALENT
                    and saved["results"].get(n, status) not in ("killed", "timeout", "segfault")))
                if not names:
                    continue
            run_mutmut(names, args.jobs)
            if args.only == "all":
                saved["seconds"][glob] = round(time.perf_counter() - start)
            fresh = read_results()
            saved["results"] = {**{k: v for k, v in saved["results"].items()
                                   if not pattern.match(k) or (args.only != "all" and k in fresh)},
                                **{k: v for k, v in fresh.items() if pattern.match(k) and v != "not checked"}}
            RESULTS.write_text(json.dumps(saved, indent=1, sort_keys=True) + "\n")
    write_report(saved["results"], saved["seconds"])
    _, below = table(saved["results"])
    print(table(saved["results"])[0])
    return 1 if below else 0


if __name__ == "__main__":
    sys.exit(main())

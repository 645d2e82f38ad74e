"""The conformance report: one check's result, the whole run's report, and how both are written
(the table `mmtp conform` prints, the JSON file, the failure lines with the reproduction command).

    report.table()              the human-readable table, then each failure in full
    report.to_dict()            the JSON report (format REPORT_FORMAT, strict JSON: no NaN/inf floats)
    failure_lines(result)       what a failed check says: message, failing comparisons, example, command

The runner (`mmtp.conformance.runner`) fills these in; nothing here runs a check.
"""

from __future__ import annotations

import math
import platform
import sys
from dataclasses import dataclass, field

import hypothesis
import numpy as np

from mmtp.spec.files import write_json, write_text

from .compare import Comparison, Worst, _fmt
from .tolerances import table as tolerance_table

REPORT_FORMAT = "mmtp-conformance-report/1"

STATUSES = ("passed", "failed", "error", "not supported", "skipped", "xfail", "xpass")
FAILING = ("failed", "error", "xpass")


@dataclass
class CheckResult:
    name: str
    doc: str
    status: str
    config: str
    examples: int = 0
    seconds: float = 0.0
    comparisons: list[Comparison] = field(default_factory=list)  # worst per quantity, or the failing example's
    message: str = ""
    falsifying_example: str | None = None
    reproduce: str | None = None
    requires: tuple[str, ...] = ()  # the capabilities the check needs

    @property
    def worst(self) -> Comparison | None:
        w = Worst()
        w.add(self.comparisons)
        return w.worst()

    def to_dict(self) -> dict:
        worst = self.worst
        return {
            "name": self.name, "doc": self.doc, "status": self.status, "config": self.config,
            "examples": self.examples, "seconds": round(self.seconds, 3), "message": self.message,
            "worst_fraction_of_tolerance": None if worst is None else _json(worst.ratio),
            "worst_quantity": None if worst is None else worst.quantity,
            "falsifying_example": self.falsifying_example, "reproduce": self.reproduce,
            "comparisons": [c.to_dict() for c in self.comparisons],
        }


def _json(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    return v


@dataclass
class Report:
    implementation: str
    adapter_name: str
    version: str
    dtype: str
    capabilities: list[str]
    profile: str
    seed: int
    configs: dict[str, dict]
    results: list[CheckResult]
    seconds: float
    warnings: list[str] = field(default_factory=list)
    planned: int | None = None  # how many (check, configuration) results the run was to produce
    threads: dict = field(default_factory=dict)  # the BLAS thread limit and the pools' sizes
    drawn: dict = field(default_factory=dict)  # {"drawn" | "constructed": {"dimension=value": examples}}
    required: list[str] = field(default_factory=list)  # capabilities the run demands (`--require`)

    @property
    def complete(self) -> bool:
        """Every selected check produced a result (a run cut short never passes)."""
        return self.planned is None or len(self.results) >= self.planned

    def unmet(self) -> list[str]:
        """Why a run without a failure still does not pass: it checked nothing (no check ran: each
        was not supported or skipped), or a capability it was required to have is not declared,
        or a check needing only required capabilities was not supported."""
        reasons = []
        if not any(r.status not in ("not supported", "skipped") for r in self.results):
            reasons.append("no check ran: nothing was checked (every selected check was not supported or skipped)")
        lacking = [c for c in self.required if c not in self.capabilities]
        if lacking:
            reasons.append(f"--require {','.join(lacking)}: the implementation does not declare "
                           f"{'it' if len(lacking) == 1 else 'them'}")
        unsupported = sorted({r.name for r in self.results if r.status == "not supported" and r.requires
                              and set(r.requires) <= set(self.required)})
        if unsupported:
            reasons.append(f"--require: {len(unsupported)} check(s) needing only required capabilities were not "
                           f"supported: {unsupported[:5]}")
        return reasons

    @property
    def passed(self) -> bool:
        return self.complete and not any(r.status in FAILING for r in self.results) and not self.unmet()

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1

    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.results) for s in STATUSES if any(r.status == s for r in self.results)}

    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if r.status in FAILING]

    def failing_checks(self) -> set[str]:
        return {r.name for r in self.failures()}

    def result(self, name: str, config: str | None = None) -> CheckResult:
        for r in self.results:
            if r.name == name and (config is None or r.config == config):
                return r
        raise KeyError(name)

    def worst(self) -> tuple[float, str | None]:
        """The worst error as a fraction of its tolerance over every passed comparison, and where."""
        best, where = 0.0, None
        for r in self.results:
            if r.status != "passed":
                continue
            for c in r.comparisons:
                if math.isfinite(c.ratio) and c.ratio > best:
                    best, where = c.ratio, f"{r.name}: {c.quantity}"
        return best, where

    def to_dict(self) -> dict:
        worst, where = self.worst()
        return {
            "format": REPORT_FORMAT,
            "implementation": self.implementation, "adapter": self.adapter_name, "version": self.version,
            "dtype": self.dtype, "capabilities": self.capabilities,
            "profile": self.profile, "seed": self.seed, "configs": self.configs,
            "verdict": "passed" if self.passed else "failed", "exit_code": self.exit_code,
            "counts": self.counts(), "seconds": round(self.seconds, 3),
            "complete": self.complete, "planned": self.planned, "threads": self.threads,
            "required": self.required, "unmet": self.unmet(),
            "worst_fraction_of_tolerance": worst, "worst_at": where,
            "environment": {"python": sys.version.split()[0], "numpy": np.__version__,
                            "hypothesis": hypothesis.__version__, "platform": platform.platform()},
            "warnings": self.warnings,
            "drawn": self.drawn,
            "tolerances": tolerance_table(),
            "checks": [r.to_dict() for r in self.results],
        }

    def to_junit_xml(self) -> str:
        """A JUnit XML report: one <testsuite> of one <testcase> per check (and configuration);
        failed is <failure>, error <error>, not supported / skipped / xfail <skipped>, xpass a
        <failure>; the failure's text is its lines as the table prints them."""
        import xml.etree.ElementTree as ET

        counts = {"failures": sum(r.status in ("failed", "xpass") for r in self.results),
                  "errors": sum(r.status == "error" for r in self.results),
                  "skipped": sum(r.status in ("not supported", "skipped", "xfail") for r in self.results)}
        suites = ET.Element("testsuites")
        suite = ET.SubElement(suites, "testsuite", name=f"mmtp-conformance {self.implementation}",
                              tests=str(len(self.results)), time=f"{self.seconds:.3f}",
                              **{k: str(v) for k, v in counts.items()})
        props = ET.SubElement(suite, "properties")
        for key, value in (("adapter", self.adapter_name), ("version", self.version), ("dtype", self.dtype),
                           ("profile", self.profile), ("seed", self.seed), ("verdict", "passed" if self.passed
                                                                               else "failed")):
            ET.SubElement(props, "property", name=key, value=str(value))
        for r in self.results:
            case = ET.SubElement(suite, "testcase", classname=f"mmtp.conformance.{r.name.split('.')[0]}",
                                 name=f"{r.name}[{r.config}]", time=f"{r.seconds:.3f}")
            if r.status in ("failed", "xpass", "error"):
                tag = "error" if r.status == "error" else "failure"
                node = ET.SubElement(case, tag, message=(r.message or r.doc)[:500], type=r.status)
                node.text = "\n".join(failure_lines(r))
            elif r.status in ("not supported", "skipped", "xfail"):
                ET.SubElement(case, "skipped", message=f"{r.status}: {r.message}".rstrip(": "))
        if not self.complete:
            case = ET.SubElement(suite, "testcase", classname="mmtp.conformance", name="run completed")
            ET.SubElement(case, "error", message=f"{len(self.results)} of {self.planned} checks ran", type="incomplete")
        for reason in self.unmet():
            case = ET.SubElement(suite, "testcase", classname="mmtp.conformance", name="something was checked")
            ET.SubElement(case, "failure", message=reason, type="vacuous")
        return ET.tostring(suites, encoding="unicode", xml_declaration=True)

    def write_junit_xml(self, path) -> None:
        write_text(path, self.to_junit_xml() + "\n", what="JUnit XML report")

    def write_json(self, path) -> None:
        write_json(path, self.to_dict(), indent=2, what="report")

    def table(self) -> str:
        multi = len(self.configs) > 1
        lines = [f"mmtp conformance: {self.adapter_name}  [{self.version}]",
                 f"impl {self.implementation}, profile {self.profile}, seed {self.seed}, "
                 f"config {', '.join(self.configs)}, dtype {self.dtype}"
                 + (f", blas threads {self.threads.get('blas_limit') or 'as found'}" if self.threads else ""), ""]
        head = (f"{'check':<42} {'status':<13} {'examples':>8}  {'worst quantity':<46} {'max abs':>9} {'max rel':>9} "
                f"{'atol':>8} {'rtol':>8} {'err/tol':>8} {'time':>6}")
        lines += [head, "-" * len(head)]
        for r in self.results:
            name = f"{r.name} [{r.config}]" if multi else r.name
            w = r.worst
            if w is None:
                cells = f"{'':<46} {'':>9} {'':>9} {'':>8} {'':>8} {'':>8}"
            else:
                q = w.quantity if len(w.quantity) <= 46 else w.quantity[:43] + "..."
                cells = (f"{q:<46} {_fmt(w.max_abs):>9} {_fmt(w.max_rel):>9} {_fmt(w.atol):>8} {_fmt(w.rtol):>8} "
                         f"{_fmt(w.ratio):>8}")
            status = r.status.upper() if r.status in FAILING else r.status
            lines.append(f"{name:<42} {status:<13} {r.examples:>8}  {cells} {r.seconds:>5.1f}s")
        counts = ", ".join(f"{n} {s}" for s, n in self.counts().items())
        worst, where = self.worst()
        lines += ["", f"{len(self.results)} checks: {counts}; worst passing error {worst:.2g} of its tolerance"
                  + (f" ({where})" if where else "") + f"; {self.seconds:.1f} s",
                  f"verdict: {'PASSED' if self.passed else 'FAILED'}"
                  + ("" if self.complete else f" (the run did not complete: {len(self.results)} of {self.planned} "
                                              "checks ran)")]
        lines += [f"  not passed: {reason}" for reason in self.unmet()]
        for r in self.results:
            if r.status == "not supported":
                lines.append(f"  not supported: {r.name}: {r.message}")
        for warning in self.warnings:
            lines.append(f"  warning: {warning}")
        for r in self.failures():
            lines += [""] + [("  " if i else "") + line for i, line in enumerate(failure_lines(r))]
        return "\n".join(lines)


    def coverage(self) -> str:
        """`mmtp conform --stats`: for each dimension of the contract's domain (`mmtp.spec.domains`),
        how many examples drew each value and how many constructed it, and the values never drawn."""
        from mmtp.spec.domains import DIMENSIONS, undrawn, value_key

        drawn, built = self.drawn.get("drawn", {}), self.drawn.get("constructed", {})
        lines = [f"{'dimension':<32} {'value':<22} {'drawn':>7} {'constructed':>11}"]
        for d in DIMENSIONS.values():
            for v in d.values:
                key = f"{d.name}={value_key(v)}"
                lines.append(f"{d.name:<32} {value_key(v):<22} {drawn.get(key, 0):>7} {built.get(key, 0):>11}")
        missing, unbuilt = undrawn(drawn), undrawn(built)
        lines.append(f"never drawn: {', '.join(missing) if missing else 'none'}")
        lines.append(f"never constructed: {', '.join(unbuilt) if unbuilt else 'none'}")
        return "\n".join(lines)


def failure_lines(r: CheckResult) -> list[str]:
    """A failed (or errored, or xpass) check in full: what, the message, each failing comparison
    with its measured error and tolerance, the falsifying example, the reproduction command."""
    lines = [f"{r.status.upper()}: {r.name} [config {r.config}]: {r.doc}"]
    if r.message:
        lines.append(r.message)
    lines += [c.line() for c in r.comparisons if not c.passed]
    if r.falsifying_example:
        lines.append(f"falsifying example: {r.falsifying_example}")
    if r.reproduce:
        lines.append(f"reproduce: {r.reproduce}")
    return lines


__all__ = ["CheckResult", "FAILING", "REPORT_FORMAT", "Report", "STATUSES", "failure_lines"]

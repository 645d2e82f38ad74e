"""`mmtp vectors check DIR --impl ...`: run an implementation through a golden vector set.

The set is refused (ValueError, exit 2) before anything runs if its manifest is not of the
format, a path could leave the folder, or a file's sha256 differs (the message names the
file). Then, for each weight group, the adapter is built for the group's configuration
(`mmtp.conformance.load_adapter`, any built-in name or `module:factory`), given the group's
weights, and run on each case: `forward` (attention and intermediates where it declares
them), `loss` and `metrics` (Argoverse 1; Argoverse 2 where its `metrics` takes a
`convention`) on the case's stored predictions. Every output gets a row: the largest
absolute and relative errors, the tolerance of the adapter's dtype and its reason, and
passed / FAILED / not supported. The exit code is 0 when nothing failed and something was
checked, 1 otherwise: a set with no case, or an implementation that supports none of its
outputs, checked nothing and does not pass; with `require` (capabilities), an output needing a
required capability that is not supported fails the run too.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mmtp.spec import INPUT_KEYS, Config, load_weights
from mmtp.spec.files import write_json

from ..adapter import CAPABILITIES, BoundedAdapter, NotSupported, load_adapter
from .format import read_case_arrays, read_manifest, safe_path, verify_files

SECTIONS = {  # output section -> the capability it needs
    "forward": "forward", "intermediate": "intermediates", "loss": "loss",
    "metrics.argoverse1": "metrics", "metrics.argoverse2": "metrics",
}
_ATTENTION = ("forward.agent_attention", "forward.map_attention")


@dataclass
class Row:
    case: str
    output: str
    status: str  # passed, FAILED, not supported
    max_abs: float = 0.0
    max_rel: float = 0.0
    atol: float = 0.0
    rtol: float = 0.0
    ratio: float = 0.0  # the largest err / (atol + rtol |expected|); <= 1 passes
    reason: str = ""
    detail: str = ""


@dataclass
class VectorReport:
    implementation: str
    adapter: str
    dtype: str
    folder: str
    rows: list[Row]
    required: tuple[str, ...] = ()  # capabilities the run demands (`--require`)
    lacking: tuple[str, ...] = ()  # those of them the implementation lacks

    @property
    def failed(self) -> list[Row]:
        return [r for r in self.rows if r.status == "FAILED"]

    def unmet(self) -> list[str]:
        """Why a run without a failure does not pass: nothing was checked, or a required
        capability is missing."""
        reasons = []
        if not any(r.status == "passed" for r in self.rows):
            reasons.append("nothing was checked: " + ("the set holds no case" if not self.rows else
                                                      "the implementation supports none of the outputs"))
        if self.lacking:
            reasons.append(f"--require {','.join(self.lacking)}: the implementation does not support "
                           f"{'it' if len(self.lacking) == 1 else 'them'}")
        return reasons

    @property
    def passed(self) -> bool:
        return not self.failed and not self.unmet()

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1

    def worst(self) -> Row | None:
        passed = [r for r in self.rows if r.status == "passed"]
        return max(passed, key=lambda r: r.ratio) if passed else None

    def table(self, every_row: bool = False) -> str:
        """The report: by default one row per output (its worst case over the cases), the
        outputs the adapter does not support in one line, every failure in full; with
        `every_row`, one row per case and output."""
        head = f"{'case':<26} {'output':<44} {'status':<14} {'max abs':>9} {'max rel':>9} {'atol':>8} {'rtol':>8} {'err/tol':>8}"
        lines = [f"mmtp vectors check: {self.adapter} ({self.dtype}) on {self.folder}", head, "-" * len(head)]
        if every_row:
            shown = self.rows
        else:  # per output: a failed case if any, else the case nearest its tolerance
            by_output: dict[str, Row] = {}
            for r in self.rows:
                if r.status == "not supported":
                    continue
                best = by_output.get(r.output)
                if best is None or (r.status == "FAILED") > (best.status == "FAILED") or (
                        (r.status == "FAILED") == (best.status == "FAILED") and r.ratio > best.ratio):
                    by_output[r.output] = r
            shown = list(by_output.values())
        for r in shown:
            nums = "" if r.status == "not supported" else (
                f"{r.max_abs:9.2e} {r.max_rel:9.2e} {r.atol:8.1e} {r.rtol:8.1e} {r.ratio:8.2e}")
            lines.append(f"{r.case:<26} {r.output:<44} {r.status:<14} {nums}" + (f"  {r.detail}" if r.detail else ""))
        counts = {s: sum(r.status == s for r in self.rows) for s in ("passed", "FAILED", "not supported")}
        unsupported = sorted({r.output.rsplit(".", 1)[0] for r in self.rows if r.status == "not supported"})
        worst = self.worst()
        lines.append("")
        if not every_row:
            lines.append(f"(each output's worst case of {len({r.case for r in self.rows})}; --every-row lists them all)")
        lines.append(f"{len(self.rows)} outputs: {counts['passed']} passed, {counts['FAILED']} failed, "
                     f"{counts['not supported']} not supported"
                     + (f"; worst passing {worst.ratio:.2f} of its tolerance ({worst.case}: {worst.output})"
                        if worst else ""))
        if unsupported:
            lines.append(f"not supported by this adapter: {', '.join(unsupported)}")
        for r in self.failed:
            lines.append(f"  FAILED: case {r.case!r}, output {r.output!r}: {r.detail}")
        lines += [f"  not passed: {reason}" for reason in self.unmet()]
        lines.append(f"verdict: {'PASSED' if self.passed else 'FAILED'}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        def clean(x):
            return x if not isinstance(x, float) or math.isfinite(x) else str(x)
        return {"format": "mmtp-vectors-report/1", "implementation": self.implementation, "adapter": self.adapter,
                "dtype": self.dtype, "folder": self.folder, "verdict": "PASSED" if self.passed else "FAILED",
                "exit_code": self.exit_code, "required": list(self.required), "unmet": self.unmet(),
                "rows": [{k: clean(v) for k, v in asdict(r).items()} for r in self.rows]}

    def write_json(self, path) -> None:
        write_json(path, self.to_dict(), indent=1, what="report")


def compare(case: str, output: str, actual, expected: np.ndarray, tol: dict, mask: np.ndarray | None = None) -> Row:
    """One output against its expected value: shape, then finiteness, then atol + rtol |expected|."""
    row = Row(case, output, "passed", atol=float(tol["atol"]), rtol=float(tol["rtol"]), reason=tol.get("reason", ""))
    a = np.asarray(actual)
    if a.shape != expected.shape:
        row.status, row.detail = "FAILED", f"shape {a.shape}, expected {expected.shape}"
        return row
    if expected.dtype.kind in "bi" or a.dtype.kind == "b":
        if a.dtype.kind not in "biuf":
            row.status, row.detail = "FAILED", f"dtype {a.dtype}, expected {expected.dtype}"
            return row
        a, e = a.astype(np.float64), expected.astype(np.float64)
    else:
        if a.dtype.kind not in "biuf":
            row.status, row.detail = "FAILED", f"dtype {a.dtype}, expected a float"
            return row
        a, e = a.astype(np.float64), expected
    if mask is not None:
        a, e = a[mask], e[mask]  # present slots only
    if a.size == 0:
        return row
    if not np.all(np.isfinite(a)):
        where = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        row.status, row.detail = "FAILED", f"non-finite value {a[where]} at {where}"
        row.max_abs = row.max_rel = row.ratio = math.inf
        return row
    err = np.abs(a - e)
    bound = row.atol + row.rtol * np.abs(e)
    row.max_abs = float(err.max())
    row.max_rel = float((err / np.maximum(np.abs(e), 1e-300)).max())
    ratios = np.where(bound > 0, err / np.where(bound > 0, bound, 1.0), np.where(err > 0, np.inf, 0.0))
    row.ratio = float(ratios.max())
    if row.ratio > 1.0:
        at = np.unravel_index(int(np.argmax(ratios)), ratios.shape)
        row.status = "FAILED"
        row.detail = (f"max abs {row.max_abs:.3e} > atol {row.atol:.1e} + rtol {row.rtol:.1e} |expected| "
                      f"({row.reason}); at {tuple(int(i) for i in at)}: actual {a[at]!r}, expected {e[at]!r}")
    return row


def _takes_convention(method) -> bool:
    try:
        return "convention" in inspect.signature(method).parameters
    except (TypeError, ValueError):
        return False


def check_vectors(root, impl, *, isolate: bool = False, timeout: float | None = None,
                  start_timeout: float | None = None, require: tuple[str, ...] = ()) -> VectorReport:
    """Run `impl` (a built-in name, "module:factory", "exec:COMMAND", a factory or an adapter) through
    the set at `root`. `isolate`, `timeout`, `start_timeout`: as `mmtp.conformance.load_adapter`'s. A call that
    raises (an implementation's error, a port that times out, exits or breaks the protocol) fails
    every output it was to give, with what it raised; the run goes on. `require`: capabilities it
    must support (for every output that needs one)."""
    unknown = [c for c in require if c not in CAPABILITIES]
    if unknown:
        raise ValueError(f"require: unknown capabilities {unknown}; expected some of {sorted(CAPABILITIES)}")
    root = Path(root)
    manifest = read_manifest(root)
    verify_files(root, manifest)
    rows: list[Row] = []
    label, dtype = str(impl), "?"
    declared: set[str] = set()
    for group_name, group in manifest["weights"].items():
        config = Config.from_dict(group["config"])
        weights, _ = load_weights(safe_path(root, group["npz"]), config)
        adapter = load_adapter(impl, config, isolate=isolate, timeout=timeout, start_timeout=start_timeout)
        try:
            label, dtype = adapter.name, np.dtype(adapter.dtype).name
            caps = set(adapter.capabilities)
            declared |= caps
            try:
                adapter.load_weights(weights)
                refused = None
            except Exception as exc:  # every case of the group fails, saying why
                refused = f"load_weights raised {type(exc).__name__}: {exc}"
            for case in manifest["cases"]:
                if case.get("weights") != group_name:
                    continue
                rows += _run_case(root, manifest, case, adapter, caps, dtype, refused)
        finally:
            if adapter is not impl and not (isinstance(adapter, BoundedAdapter) and adapter.wrapped is impl):  # built here
                close = getattr(adapter, "close", None)
                if callable(close):
                    close()
    lacking = tuple(c for c in require if c not in declared or any(
        r.status == "not supported" and _needs(r.output) == c for r in rows))
    return VectorReport(str(impl) if isinstance(impl, str) else label, label, dtype, str(root), rows,
                        tuple(require), lacking)


def _needs(output: str) -> str:
    """The capability an output needs (Argoverse 2's metrics: `metrics_argoverse2`, where the suite
    defines it)."""
    section = next(s for s in sorted(SECTIONS, key=len, reverse=True) if output.startswith(s + "."))
    if section == "metrics.argoverse2" and "metrics_argoverse2" in CAPABILITIES:
        return "metrics_argoverse2"
    return "attention" if output in _ATTENTION else SECTIONS[section]


def _calling(failed: dict[str, str], unsupported: dict[str, str], sections: tuple[str, ...], call):
    """`call()`, or None with each of `sections` failed by what it raised (not supported by NotSupported)."""
    try:
        return call()
    except NotSupported as exc:
        for section in sections:
            unsupported[section] = f"the adapter raised NotSupported({exc})"
        return None
    except Exception as exc:
        for section in sections:
            failed[section] = f"raised {type(exc).__name__}: {exc}"[:500]
        return None


def _run_case(root, manifest, case, adapter, caps, dtype, refused: str | None = None) -> list[Row]:
    arrays = read_case_arrays(root, case)
    name = case["name"]
    overrides = case.get("tolerances", {})
    outputs = [n for n in arrays if not n.startswith(("input.", "prediction."))]

    def tol(output):
        found = overrides.get(output, {}).get(dtype) or manifest["tolerances"][output].get(dtype)
        if found is None:
            raise ValueError(f"vector manifest: output {output!r} has no tolerance for {dtype}, the "
                             f"implementation's dtype (it has {sorted(manifest['tolerances'][output])})")
        return found

    got: dict[str, object] = {}
    unsupported: dict[str, str] = {}
    failed: dict[str, str] = dict.fromkeys(SECTIONS, refused) if refused else {}
    if "forward" in caps and not refused:
        out = _calling(failed, unsupported, ("forward", "intermediate"),
                       lambda: adapter.forward({k: arrays[f"input.{k}"] for k in INPUT_KEYS})) or {}
        got.update({f"forward.{k}": v for k, v in out.items()})
        got.update({f"intermediate.{k}": v for k, v in out.items()})
    p = case["parameters"]
    traj, scores, probs, future = (arrays["prediction.trajectories"], arrays["prediction.scores"],
                                   arrays["prediction.probabilities"], arrays["input.future"])
    if "loss" in caps:
        out = _calling(failed, unsupported, ("loss",), lambda: adapter.loss(traj, scores, future, alpha=p["alpha"],
                                                               beta=p["beta"])) or {}
        got.update({f"loss.{k}": v for k, v in out.items()})
    if "metrics" in caps:
        out = _calling(failed, unsupported, ("metrics.argoverse1",), lambda: adapter.metrics(
            traj, future, probs, k=p["k"], miss_threshold=p["miss_threshold"])) or {}
        got.update({f"metrics.argoverse1.{k}": v for k, v in out.items()})
        # Argoverse 2: the suite's capability where it defines one, else a `convention` argument
        av2 = ("metrics_argoverse2" in caps if "metrics_argoverse2" in CAPABILITIES
               else _takes_convention(adapter.metrics))
        if av2:
            out = _calling(failed, unsupported, ("metrics.argoverse2",), lambda: adapter.metrics(
                traj, future, probs, k=p["k"], miss_threshold=p["miss_threshold"], convention="argoverse2")) or {}
            got.update({f"metrics.argoverse2.{k}": v for k, v in out.items()})
        else:
            unsupported["metrics.argoverse2"] = "its metrics() has no Argoverse 2 convention"
    rows = []
    for output in outputs:
        section = next(s for s in sorted(SECTIONS, key=len, reverse=True) if output.startswith(s + "."))
        need = _needs(output)
        if need not in caps or section in unsupported:
            why = unsupported.get(section, f"the adapter lacks {need!r}")
            rows.append(Row(name, output, "not supported", detail=why))
            continue
        if section in failed:
            rows.append(Row(name, output, "FAILED", detail=failed[section]))
            continue
        if output not in got:
            if section == "intermediate":  # an adapter returns the intermediates it has
                rows.append(Row(name, output, "not supported", detail="not returned by forward"))
            else:
                rows.append(Row(name, output, "FAILED", detail="missing from the adapter's result"))
            continue
        entry = manifest["tolerances"][output]
        mask = arrays[entry["present_only"]] if "present_only" in entry else None
        rows.append(compare(name, output, got[output], arrays[output], tol(output), mask))
    return rows


__all__ = ["Row", "VectorReport", "check_vectors", "compare"]

"""What `mmtp bench` derives from its measured parts: ratios, achieved rates, the targets with
met/missed and by how much, each with the range its spread allows, and the printed table.

The targets, each evaluated on figures of the same run and the same CPU:

    onnx_batch        production eager at least as fast as ONNX Runtime on the same weights, batch B
    onnx_latency      the same at batch 1
    rate              production eager at >= 50% of the measured float32 matmul peak, counted on the
                      FLOPs it needs (`flops.flops_per_sample(config, "fast")`), batch B
    rate_compiled     the same under torch.compile, >= 70%
    latency           batch-1 latency of the production model, eager, < 5 ms
    latency_predictor batch-1 latency of the online `Predictor` for one target, < 5 ms (where it exists)
    training          the training step >= 2x the samples/s of the baseline's (`--baseline REV`), batch B
    encoding          >= 100 Argoverse 2 scenarios per second per core (one scenario loaded, encoded
                      and written, one process)
    suite             the conformance suite's CI profile < 10 s for every built-in adapter built here

The peak is the best median rate over a few sizes and both libraries (`parts.matmul`). Every
verdict is taken at the medians; `range` is what the figures' spreads allow (the slowest and
fastest calls of each side), and `steady` says whether the verdict holds across all of it.
With `--baseline REV` every target is also evaluated with REV's figures ("before").
"""

from __future__ import annotations

from typing import Any

from .flops import flops_per_sample

FORWARD_ROWS = (  # part, label, FLOPs formulation
    ("forward.reference64", "NumPy reference, float64", "reference"),
    ("forward.reference32", "NumPy reference, float32", "reference"),
    ("forward.torch_literal64", "torch literal, float64", "literal"),
    ("forward.torch_literal", "torch literal, float32", "literal"),
    ("forward.torch_fast", "torch production (fast), eager, float32", "fast"),
    ("forward.torch_compiled", "torch production, torch.compile, float32", "fast"),
    ("forward.onnx", "ONNX port, onnxruntime, float32", "fast"),
    ("forward.keras", "Keras port", "literal"),
    ("forward.c", "C port (ports/c), 1 thread, over pipes", "fast"),
)
LATENCY_ROWS = (("latency.torch_fast", "production, eager"), ("latency.torch_compiled", "production, torch.compile"),
                ("latency.onnx", "ONNX port"), ("latency.torch_predictor", "Predictor, one target"))
PORT_LATENCY_ROWS = (("latency.c", "C port, 1 thread, over pipes"),)  # shown; not part of the latency target
TARGET_NAMES = ("onnx_batch", "onnx_latency", "rate", "rate_compiled", "latency", "latency_predictor", "training",
                "encoding", "suite")


def _ok(parts: dict[str, Any], name: str) -> dict[str, Any] | None:
    part = parts.get(name)
    return part if part and part.get("status") == "ok" else None


def derived(parts: dict[str, Any], config, batch: int) -> dict[str, Any]:
    """Ratios to the production model and achieved GFLOP/s (median, and at the fastest and slowest
    call) with the fraction of the matmul peak, per forward row."""
    matmul = _ok(parts, "matmul")
    fast = _ok(parts, "forward.torch_fast")
    out: dict[str, Any] = {"matmul_gflops": matmul["gflops"] if matmul else None, "forward": {}}
    for name, _, formulation in FORWARD_ROWS:
        part = _ok(parts, name)
        if not part:
            continue
        flops = flops_per_sample(config, formulation)["total"] * batch
        gflops = flops / part["median_s"] / 1e9
        peak = matmul["gflops"] if matmul else None
        out["forward"][name] = {
            "flops_per_batch": flops, "gflops": gflops,
            "gflops_range": [flops / part["max_s"] / 1e9, flops / part["min_s"] / 1e9],
            "fraction_of_matmul": gflops / peak if peak else None,
            "time_vs_production": part["median_s"] / fast["median_s"] if fast else None,
        }
    return out


def _target(name: str, goal: str, value: float | None, limit: float, higher_is_better: bool, unit: str,
            note: str, span: tuple[float, float] | None = None) -> dict[str, Any]:
    if value is None:
        return {"name": name, "target": goal, "value": None, "met": None, "margin": None, "range": None,
                "steady": None, "note": note}
    met = value >= limit if higher_is_better else value < limit
    margin = value / limit if higher_is_better else limit / value  # > 1: met with room; < 1: missed by
    row = {"name": name, "target": goal, "value": value, "unit": unit, "met": met, "margin": margin,
           "by": (f"met with {margin:.2f}x room" if met else f"missed: at {margin:.2f}x of the target"),
           "range": list(span) if span else None, "steady": None, "note": note}
    if span:
        ends = [(v >= limit if higher_is_better else v < limit) for v in span]
        row["steady"] = ends[0] == ends[1] == met
    return row


def _ratio(slow: dict[str, Any] | None, fast: dict[str, Any] | None) -> tuple[float | None, tuple | None]:
    """slow / fast time at the medians, and the range the spreads allow."""
    if not (slow and fast):
        return None, None
    return slow["median_s"] / fast["median_s"], (slow["min_s"] / fast["max_s"], slow["max_s"] / fast["min_s"])


def targets(parts: dict[str, Any], config, batch: int, baseline: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every target on these parts; with a baseline's parts, each row also carries `before`,
    the same target on the baseline's figures where it measured them (this run's otherwise)."""
    rows = _targets(parts, config, batch, baseline or {})
    if baseline:
        before = {r["name"]: r for r in _targets({**parts, **baseline}, config, batch, {})}
        for row in rows:
            prior = before[row["name"]]
            row["before"] = {k: prior.get(k) for k in ("value", "met", "range")} if row["name"] != "training" else None
    return rows


def _targets(parts: dict[str, Any], config, batch: int, baseline: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    eager, onnx = _ok(parts, "forward.torch_fast"), _ok(parts, "forward.onnx")
    value, span = _ratio(onnx, eager)
    rows.append(_target("onnx_batch", f"production eager at least as fast as ONNX Runtime, batch {batch}",
                        value, 1.0, True, "x", "ONNX time / eager time, float32, same weights", span))
    value, span = _ratio(_ok(parts, "latency.onnx"), _ok(parts, "latency.torch_fast"))
    rows.append(_target("onnx_latency", "production eager at least as fast as ONNX Runtime, batch 1",
                        value, 1.0, True, "x", "ONNX time / eager time", span))
    matmul = _ok(parts, "matmul")
    flops = flops_per_sample(config, "fast")["total"] * batch
    for name, part_name, limit, label in (("rate", "forward.torch_fast", 0.50, "eager"),
                                          ("rate_compiled", "forward.torch_compiled", 0.70, "torch.compile")):
        part = _ok(parts, part_name)
        if part and matmul:
            peak = matmul["gflops"] * 1e9
            value, span = flops / part["median_s"] / peak, (flops / part["max_s"] / peak, flops / part["min_s"] / peak)
        else:
            value, span = None, None
        rows.append(_target(name, f"production {label} >= {limit:.0%} of the measured float32 matmul peak, "
                                  f"batch {batch}", value, limit, True, "of the peak",
                            "FLOPs counted from the layer shapes (benchmarks/flops.py); peak "
                            + (f"{matmul['gflops']:.0f} GFLOP/s ({matmul['library']} {matmul['size']}^3)"
                               if matmul else "not measured"), span))
    for name, part_name, label in (("latency", "latency.torch_fast", "the production model, eager"),
                                   ("latency_predictor", "latency.torch_predictor", "the Predictor, one target")):
        part = _ok(parts, part_name)
        rows.append(_target(name, f"batch-1 latency of {label} < 5 ms", part["median_s"] * 1e3 if part else None,
                            5.0, False, "ms", "float32" if part else f"{part_name} not measured",
                            (part["max_s"] * 1e3, part["min_s"] * 1e3) if part else None))
    mine, theirs = _ok(parts, "train_step"), _ok(baseline, "train_step")
    value, span = _ratio(theirs, mine)
    rows.append(_target("training", f"training step >= 2x the baseline's samples/s, batch {batch}", value, 2.0, True,
                        "x", "baseline time / this code's time, alternating in this run" if theirs else
                        "needs --baseline REV (the code to compare with)", span))
    scenario = _ok(parts, "encode.scenario")
    rows.append(_target("encoding", ">= 100 Argoverse 2 scenarios/s per core",
                        scenario["scenarios_per_s"] if scenario else None, 100.0, True, "scenarios/s",
                        "one scenario loaded, encoded (focal track) and written, 1 process",
                        (scenario["scenarios"] / scenario["max_s"], scenario["scenarios"] / scenario["min_s"])
                        if scenario else None))
    ci = {name.split(".")[1]: part for name, part in parts.items()
          if name.startswith("suite.") and name.endswith(".ci") and part.get("status") == "ok"}
    worst = max(ci, key=lambda k: ci[k]["median_s"]) if ci else None
    rows.append(_target("suite", "conformance CI profile < 10 s for every built-in adapter",
                        ci[worst]["median_s"] if worst else None, 10.0, False, "s",
                        f"slowest: {worst}; measured: {', '.join(sorted(ci))}" if worst else "no CI profile run",
                        (ci[worst]["max_s"], ci[worst]["min_s"]) if worst else None))
    return rows


def _seconds(part: dict[str, Any] | None, scale: float = 1e3, unit: str = "ms") -> str:
    if not part:
        return "not run (--quick, --part or --skip)"
    if part.get("status") != "ok":
        return f"{part['status']}: {part.get('reason', '')}"[:100]
    peak = part.get("peak_rss_bytes")
    return (f"{part['median_s'] * scale:9.1f} {unit}  [{part['min_s'] * scale:.1f} .. {part['max_s'] * scale:.1f}]"
            f"  n={part['repeats']}  threads={part['threads']}" + (f"  peak {peak / 2**20:.0f} MiB" if peak else ""))


def _value(t: dict[str, Any]) -> str:
    text = f"{t['value']:.3g} {t['unit']}"
    if t.get("range"):
        lo, hi = sorted(t["range"])
        text += f" [{lo:.3g} .. {hi:.3g}]"
    return text


def table(result: dict[str, Any]) -> str:
    parts, config, batch = result["parts"], result["config_object"], result["options"]["batch"]
    base = (result.get("baseline") or {}).get("parts", {})
    d = derived(parts, config, batch)
    m = result["machine"]
    lines = [f"mmtp bench on {m['cpu']} ({m['cpus']} CPUs), load average {m['load_before']} before, "
             f"{m['load_after']} after ({m['note']}); config {result['options']['config']}, "
             f"device {result['options']['device']}",
             "figures: median [min .. max] of n calls after warm-up"]
    if result.get("baseline"):
        b = result["baseline"]
        lines.append(f"baseline: {b['revision']} ({b['commit'][:12]}), timed alternately with this code, "
                     f"{b['rounds']} rounds per compared part")
    matmul = _ok(parts, "matmul")
    if matmul:
        lines.append(f"float32 matmul peak: {matmul['gflops']:.0f} GFLOP/s ({matmul['library']} {matmul['size']}^3, "
                     f"median; best single call {matmul['best_gflops']:.0f}); GFLOP/s median [slowest .. fastest]:")
        for r in matmul["rates"]:
            lines.append(f"  {r['library']:<6} {r['size']:>5}^3  {r['gflops']:6.0f}  [{r['worst_gflops']:.0f} .. "
                         f"{r['best_gflops']:.0f}]  n={r['repeats']}")
    else:
        lines.append("float32 matmul peak: " + _seconds(parts.get("matmul")))
    flops = result["flops_per_sample"]
    lines.append("FLOPs per sample (matrix products): "
                 + ", ".join(f"{k} {v['total'] / 1e6:.1f} M" for k, v in flops.items()))
    lines.append(f"\nforward, batch {batch}")
    for name, label, _ in FORWARD_ROWS:
        extra = d["forward"].get(name)
        tail = ""
        if extra:
            lo, hi = extra["gflops_range"]
            share = extra["fraction_of_matmul"]
            tail = (f"  {extra['gflops']:.1f} GFLOP/s [{lo:.1f} .. {hi:.1f}]"
                    + (f" = {share * 100:.0f}% of the peak" if share else "")
                    + f", {extra['time_vs_production'] or float('nan'):.2f}x production")
        compile_s = parts.get(name, {}).get("compile_s")
        tail += f"  (compile {compile_s:.0f} s)" if compile_s else ""
        lines.append(f"  {label:<44} {_seconds(parts.get(name))}{tail}")
        if name in base:
            lines.append(f"    {'baseline':<42} {_seconds(base[name])}")
    lines.append("\nlatency, batch 1")
    for name, label in LATENCY_ROWS + PORT_LATENCY_ROWS:
        lines.append(f"  {label:<44} {_seconds(parts.get(name))}")
        if name in base:
            lines.append(f"    {'baseline':<42} {_seconds(base[name])}")
    lines.append("\ntraining and data")
    for name, label, key, unit in (("train_step", f"train step (fwd+bwd+NAdam), batch {batch}", "samples_per_s", "samples/s"),
                                   ("loader", "loader on an encoded cache", "samples_per_s", "samples/s"),
                                   ("encode.logs_1", "encode AV2 sensor logs, 1 process", "samples_per_s", "samples/s"),
                                   ("encode.logs_workers", "encode AV2 sensor logs, workers", "samples_per_s", "samples/s"),
                                   ("encode.scenario", "encode one AV2 scenario, 1 process", "scenarios_per_s", "scenarios/s")):
        for tag, source in (("", parts), ("  baseline", base)):
            if tag and name not in source:
                continue
            part = _ok(source, name)
            rate = f"  -> {part[key]:.0f} {unit}" + (f" ({part['workers']} workers)" if part.get("workers", 1) > 1 else "") if part else ""
            lines.append(f"  {(tag + ' ' + label) if tag else label:<44} {_seconds(source.get(name), 1.0, 's')}{rate}")
    lines.append("\nconformance suite (wall time, 1 BLAS thread)")
    for name in sorted(n for n in parts if n.startswith("suite.")):
        lines.append(f"  {name[6:]:<44} {_seconds(parts[name], 1.0, 's')}")
        if name in base:
            lines.append(f"    {'baseline':<42} {_seconds(base[name], 1.0, 's')}")
    lines.append("\ntargets (verdict at the medians; [range the spreads allow]; 'unsteady': the range crosses the line)")
    for t in result["targets"]:
        if t["met"] is None:
            lines.append(f"  [ n/a ] {t['target']}: not measured ({t['note']})")
            continue
        steady = "" if t.get("steady") in (True, None) else ", unsteady"
        before = t.get("before")
        prior = (f"; before: {_value({**t, **before})}, {'met' if before['met'] else 'missed'}"
                 if before and before.get("value") is not None else "")
        lines.append(f"  [{'met' if t['met'] else 'MISSED':^6}] {t['target']}: {_value(t)}, {t['by']}{steady}"
                     f" ({t['note']}){prior}")
    return "\n".join(lines)

"""What `mmtp bench` derives from its measured parts: ratios, achieved rates, the issue's
targets with met/missed and by how much, and the printed table.

The targets (issue 12), each evaluated on figures of the same run:

    speedup      production torch forward (fast, eager) >= 6x faster than the literal one, batch B
    reference    NumPy reference within 1.5x of the literal torch model in the same precision
    rate         production torch forward at >= 40% of the measured float32 matmul rate,
                 counted on the FLOPs it needs (`flops.flops_per_sample(config, "fast")`)
    latency      batch-1 latency of the production model < 5 ms (the best of eager, compiled, ONNX; named)
    suite        the conformance suite's CI profile < 10 s for every built-in adapter built here
    encoding     >= 100 Argoverse 2 scenarios per second per core (one scenario loaded, encoded
                 and written, one process)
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
                ("latency.onnx", "ONNX port"))
PORT_LATENCY_ROWS = (("latency.c", "C port, 1 thread, over pipes"),)  # shown; not part of the latency target


def _ok(parts: dict[str, Any], name: str) -> dict[str, Any] | None:
    part = parts.get(name)
    return part if part and part.get("status") == "ok" else None


def derived(parts: dict[str, Any], config, batch: int) -> dict[str, Any]:
    """Ratios to the production model and achieved GFLOP/s (and the fraction of the matmul rate) per forward row."""
    matmul = _ok(parts, "matmul")
    fast = _ok(parts, "forward.torch_fast")
    out: dict[str, Any] = {"matmul_gflops": matmul["gflops"] if matmul else None, "forward": {}}
    for name, _, formulation in FORWARD_ROWS:
        part = _ok(parts, name)
        if not part:
            continue
        flops = flops_per_sample(config, formulation)["total"] * batch
        gflops = flops / part["median_s"] / 1e9
        out["forward"][name] = {
            "flops_per_batch": flops, "gflops": gflops,
            "fraction_of_matmul": gflops / matmul["gflops"] if matmul else None,
            "time_vs_production": part["median_s"] / fast["median_s"] if fast else None,
        }
    return out


def _target(name: str, goal: str, value: float | None, limit: float, higher_is_better: bool, unit: str,
            note: str) -> dict[str, Any]:
    if value is None:
        return {"name": name, "target": goal, "value": None, "met": None, "margin": None, "note": note}
    met = value >= limit if higher_is_better else value < limit
    margin = value / limit if higher_is_better else limit / value  # > 1: met with room; < 1: missed by
    return {"name": name, "target": goal, "value": value, "unit": unit, "met": met, "margin": margin,
            "by": (f"met with {margin:.2f}x room" if met else f"missed: at {margin:.2f}x of the target"),
            "note": note}


def targets(parts: dict[str, Any], config, batch: int) -> list[dict[str, Any]]:
    d = derived(parts, config, batch)
    median = {name: part["median_s"] for name in parts if (part := _ok(parts, name))}
    rows = []
    lit, fast = median.get("forward.torch_literal"), median.get("forward.torch_fast")
    rows.append(_target("speedup", f"production torch forward (B={batch}) >= 6x faster than literal",
                        lit / fast if lit and fast else None, 6.0, True, "x",
                        "float32, eager, same run; FLOPs alone allow "
                        f"{flops_per_sample(config, 'literal')['total'] / flops_per_sample(config, 'fast')['total']:.2f}x"))
    ref, lit64 = median.get("forward.reference64"), median.get("forward.torch_literal64")
    rows.append(_target("reference", "NumPy reference within 1.5x of literal torch, same precision (float64)",
                        ref / lit64 if ref and lit64 else None, 1.5, False, "x", "reference time / literal torch time"))
    ref32 = median.get("forward.reference32")
    rows.append(_target("reference32", "NumPy reference within 1.5x of literal torch, same precision (float32)",
                        ref32 / lit if ref32 and lit else None, 1.5, False, "x", "reference time / literal torch time"))
    rate = d["forward"].get("forward.torch_fast", {}).get("fraction_of_matmul")
    rows.append(_target("rate", ">= 40% of the measured float32 matmul rate (production, eager)",
                        rate, 0.40, True, "of matmul", "FLOPs counted from the layer shapes (benchmarks/flops.py)"))
    latencies = {label: median[name] for name, label in LATENCY_ROWS if name in median}
    best = min(latencies, key=latencies.get) if latencies else None
    rows.append(_target("latency", "batch-1 latency of the production model < 5 ms",
                        latencies[best] * 1e3 if best else None, 5.0, False, "ms", f"best: {best}" if best else
                        "no latency measured"))
    ci = {name.split(".")[1]: part["median_s"] for name, part in parts.items()
          if name.startswith("suite.") and name.endswith(".ci") and part.get("status") == "ok"}
    worst = max(ci, key=ci.get) if ci else None
    rows.append(_target("suite", "conformance CI profile < 10 s for every built-in adapter",
                        ci[worst] if worst else None, 10.0, False, "s",
                        f"slowest: {worst}; measured: {', '.join(sorted(ci))}" if worst else "no CI profile run"))
    scenario = _ok(parts, "encode.scenario")
    rows.append(_target("encoding", ">= 100 Argoverse 2 scenarios/s per core",
                        scenario["scenarios_per_s"] if scenario else None, 100.0, True, "scenarios/s",
                        "one scenario loaded, encoded (focal track) and written, 1 process"))
    return rows


def _seconds(part: dict[str, Any] | None, scale: float = 1e3, unit: str = "ms") -> str:
    if not part:
        return "not run (--quick, --part or --skip)"
    if part.get("status") != "ok":
        return f"{part['status']}: {part.get('reason', '')}"[:100]
    peak = part.get("peak_rss_bytes")
    return (f"{part['median_s'] * scale:9.1f} {unit}  [{part['min_s'] * scale:.1f} .. {part['max_s'] * scale:.1f}]"
            f"  n={part['repeats']}  threads={part['threads']}" + (f"  peak {peak / 2**20:.0f} MiB" if peak else ""))


def table(result: dict[str, Any]) -> str:
    parts, config, batch = result["parts"], result["config_object"], result["options"]["batch"]
    d = derived(parts, config, batch)
    m = result["machine"]
    lines = [f"mmtp bench on {m['cpu']} ({m['cpus']} CPUs), load average {m['load_before']} before, "
             f"{m['load_after']} after; config {result['options']['config']}, device {result['options']['device']}",
             "figures: median [min .. max] of n runs after warm-up"]
    matmul = _ok(parts, "matmul")
    lines.append(f"float32 matmul {result['options']['matmul_size']}^3: "
                 + (f"{matmul['gflops']:.0f} GFLOP/s (best {matmul['best_gflops']:.0f})" if matmul else
                    _seconds(parts.get("matmul"))))
    flops = result["flops_per_sample"]
    lines.append("FLOPs per sample (matrix products): "
                 + ", ".join(f"{k} {v['total'] / 1e6:.1f} M" for k, v in flops.items()))
    lines.append(f"\nforward, batch {batch}")
    for name, label, _ in FORWARD_ROWS:
        extra = d["forward"].get(name)
        tail = (f"  {extra['gflops']:.1f} GFLOP/s = {extra['fraction_of_matmul'] * 100 if extra['fraction_of_matmul'] else float('nan'):.0f}%"
                f" of matmul, {extra['time_vs_production'] or float('nan'):.2f}x production") if extra else ""
        compile_s = parts.get(name, {}).get("compile_s")
        tail += f"  (compile {compile_s:.0f} s)" if compile_s else ""
        lines.append(f"  {label:<44} {_seconds(parts.get(name))}{tail}")
    lines.append("\nlatency, batch 1")
    for name, label in LATENCY_ROWS + PORT_LATENCY_ROWS:
        lines.append(f"  {label:<44} {_seconds(parts.get(name))}")
    lines.append("\ntraining and data")
    for name, label, key, unit in (("train_step", f"train step (fwd+bwd+NAdam), batch {batch}", "samples_per_s", "samples/s"),
                                   ("loader", "loader on an encoded cache", "samples_per_s", "samples/s"),
                                   ("encode.logs_1", "encode AV2 sensor logs, 1 process", "samples_per_s", "samples/s"),
                                   ("encode.logs_workers", "encode AV2 sensor logs, workers", "samples_per_s", "samples/s"),
                                   ("encode.scenario", "encode one AV2 scenario, 1 process", "scenarios_per_s", "scenarios/s")):
        part = _ok(parts, name)
        rate = f"  -> {part[key]:.0f} {unit}" + (f" ({part['workers']} workers)" if part.get("workers", 1) > 1 else "") if part else ""
        lines.append(f"  {label:<44} {_seconds(parts.get(name), 1.0, 's')}{rate}")
    lines.append("\nconformance suite (wall time, 1 BLAS thread)")
    for name in sorted(n for n in parts if n.startswith("suite.")):
        lines.append(f"  {name[6:]:<44} {_seconds(parts[name], 1.0, 's')}")
    lines.append("\ntargets")
    for t in result["targets"]:
        if t["met"] is None:
            lines.append(f"  [ n/a ] {t['target']}: not measured ({t['note']})")
        else:
            lines.append(f"  [{'met' if t['met'] else 'MISSED':^5}] {t['target']}: {t['value']:.3g} {t['unit']}, "
                         f"{t['by']} ({t['note']})")
    return "\n".join(lines)

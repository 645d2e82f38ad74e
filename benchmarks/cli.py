"""`mmtp bench`: the reference, the production model, the ports, training, data and the suite,
measured side by side in one run against this machine's float32 matmul rate.

    mmtp bench                          every part (< 10 min on the 2-core dev machine)
    mmtp bench --quick                  fewer repeats; no torch.compile, no thorough suite (< 2 min)
    mmtp bench --json results.json      also write everything as JSON
    mmtp bench --device cuda            the torch parts on a GPU (where one exists)
    mmtp bench --part forward.torch     only the parts whose names start so (repeatable; --list)
    mmtp bench --baseline main          also time the parts the targets compare with REV's code,
                                        alternately with this code's (`benchmarks.baseline`)

The exit status is 1 when a part errored (or timed out), or when no part ran: leave a part out
on purpose with --skip. A part that cannot run here (no CUDA, no data, not built) is reported
as skipped and does not fail the run.

Each part runs in its own subprocess (`python -m mmtp.benchmarks.parts`), so its peak memory
is its own; `--in-process` runs them here instead (faster, no per-part peak memory). Threads
are set per part with `threadpoolctl` and torch.set_num_threads (default: the CPUs this process
may use), and reported; the conformance suite runs with its own default, 1 BLAS thread.
Nothing here imports torch until a part runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

from mmtp.spec import CONFIG_METAVAR, named_configs_help
from mmtp.spec.files import write_json
from mmtp.spec.flags import COUNT, PROCESSES, ConfigArg, InputFolder, Integer, IntegerList, OutputFile, Text
from pathlib import Path
from typing import Any

QUICK_SKIPS = ("forward.torch_compiled", "latency.torch_compiled", "suite.*.thorough")
QUICK_SUITE = ("reference", "torch")  # --quick times the CI profile on these adapters only


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def options_from(args: argparse.Namespace) -> dict[str, Any]:
    quick = args.quick
    return {
        "config": args.config, "batch": args.batch, "device": args.device, "threads": args.threads or _usable_cpus(),
        "repeats": args.repeats or (3 if quick else 7), "slow_repeats": args.slow_repeats or (1 if quick else 3),
        "warmup": 1, "latency_repeats": 10 if quick else 30, "matmul_sizes": list(args.matmul_sizes),
        "loader_scenes": 30 if quick else 100, "workers": args.workers, "data": args.data, "quick": quick,
    }


def plan(args: argparse.Namespace) -> list[str]:
    from fnmatch import fnmatch

    from .parts import PARTS

    names = list(PARTS)
    if args.quick:
        names = [n for n in names if not any(fnmatch(n, p) for p in QUICK_SKIPS)
                 and not (n.startswith("suite.") and n.split(".")[1] not in QUICK_SUITE)]
    if args.part:
        names = [n for n in names if any(n.startswith(p) for p in args.part)]
    return [n for n in names if not any(fnmatch(n, p) or n.startswith(p) for p in args.skip)]


def _run_isolated(name: str, options: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    command = [sys.executable, "-m", "mmtp.benchmarks.parts", name, json.dumps(options)]
    start = time.perf_counter()
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"status": "error", "reason": f"timed out after {timeout_s:.0f} s (--part-timeout)",
                "part_s": time.perf_counter() - start}
    lines = done.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        return {"status": "error", "reason": f"the part's process exited {done.returncode}: {done.stderr.strip()[-300:]}",
                "part_s": time.perf_counter() - start}


def pooled(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """One part's alternating rounds as one figure: the median of the rounds' medians, the
    fastest and slowest call of all, every call counted; rates recomputed from the median."""
    from .parts import RATES

    ok = [r for r in rounds if r.get("status") == "ok"]
    if not ok:
        return rounds[0]
    out = dict(ok[0])
    out.update(median_s=statistics.median(r["median_s"] for r in ok), min_s=min(r["min_s"] for r in ok),
               max_s=max(r["max_s"] for r in ok), repeats=sum(r["repeats"] for r in ok),
               part_s=sum(r.get("part_s", 0) for r in rounds), rounds=[
                   {k: r.get(k) for k in ("status", "median_s", "min_s", "max_s", "repeats")} for r in rounds])
    out.pop("times_s", None)
    for field, count in RATES.get(out.get("part"), ()):
        if count in out:
            out[field] = out[count] / out["median_s"]
    return out


def run_bench(args: argparse.Namespace, progress=None) -> dict[str, Any]:
    from .baseline import BASELINE_PARTS, import_root, run_part_at
    from .flops import FORMULATIONS, flops_per_sample
    from .parts import config_of, run_part
    from .report import derived, targets

    options = options_from(args)
    config = config_of(options)
    machine = {"cpu": _cpu_model(), "cpus": os.cpu_count(), "usable_cpus": _usable_cpus(),
               "platform": platform.platform(), "python": platform.python_version(), "load_before": _load()}
    parts: dict[str, Any] = {}
    base: dict[str, Any] = {}
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mmtp-bench-") as scratch:
        options["onnx_model"] = str(Path(scratch) / "model.onnx")  # exported once, by the first ONNX part
        root = commit = None
        if args.baseline:
            root, commit = import_root(args.baseline, Path(scratch) / "baseline")
        for name in plan(args):
            if root is not None and name in BASELINE_PARTS:  # alternately: this code, REV's, this code, ...
                mine, theirs = [], []
                for _ in range(args.baseline_rounds):
                    mine.append({"part": name, **_run_isolated(name, options, args.part_timeout)})
                    theirs.append({"part": name, **run_part_at(root, name, options, args.part_timeout)})
                parts[name], base[name] = pooled(mine), pooled(theirs)
                for result in (parts[name], base[name]):
                    result.pop("part", None)
            elif args.in_process:
                parts[name] = run_part(name, options)
                parts[name]["peak_rss_bytes"] = None  # the process's peak, shared by every part: not this part's
            else:
                parts[name] = _run_isolated(name, options, args.part_timeout)
            if progress:
                progress(name, parts[name])
                if name in base:
                    progress(f"  baseline {name}", base[name])
    del options["onnx_model"]
    machine["load_after"] = _load()
    busy = (machine["load_before"] or [0])[0] > 0.5 * machine["usable_cpus"]
    machine["note"] = ("other processes were running (1-min load average above half the CPUs before the run)"
                       if busy else "no other significant load before the run")
    machine["versions"] = {m: _version(m) for m in ("numpy", "scipy", "threadpoolctl", "torch", "onnxruntime", "keras")}
    result = {
        "command": " ".join(["mmtp", *sys.argv[1:]]) if Path(sys.argv[0]).name == "mmtp" else None,
        "machine": machine, "options": options, "config": config.to_dict(), "wall_s": time.perf_counter() - start,
        "flops_per_sample": {f: flops_per_sample(config, f) for f in FORMULATIONS},
        "parts": parts,
        "baseline": ({"revision": args.baseline, "commit": commit, "rounds": args.baseline_rounds, "parts": base}
                     if args.baseline else None),
        "derived": derived(parts, config, options["batch"]),
        "targets": targets(parts, config, options["batch"], base),
    }
    return result


def _version(module: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(module)
    except PackageNotFoundError:
        return None


def _bench(args: argparse.Namespace) -> int:
    from .parts import PARTS
    from .report import table

    if args.list:
        for name, fn in PARTS.items():
            print(f"{name:<28} {(fn.__doc__ or '').strip().splitlines()[0]}")
        return 0
    unknown = [p for p in args.part if not any(n.startswith(p) for n in PARTS)]
    if unknown:
        raise ValueError(f"--part {unknown}: no part starts so; see mmtp bench --list")
    if args.device == "cuda":
        print("mmtp bench: --device cuda runs the torch parts on the GPU; the NumPy, data and suite parts are "
              "skipped", file=sys.stderr)

    def progress(name, part):
        if not args.quiet:
            state = part["status"] if part["status"] != "ok" else f"{part['median_s']:.3f} s"
            print(f"  {name:<28} {state:<12} ({part.get('part_s', 0):.0f} s)", file=sys.stderr, flush=True)

    result = run_bench(args, progress)
    from .parts import config_of

    result["config_object"] = config_of(result["options"])
    print(table(result))
    del result["config_object"]
    if args.json:
        write_json(args.json, result, indent=1)
        print(f"written to {args.json}")
    errored = sorted(name for name, part in result["parts"].items() if part.get("status") == "error")
    if errored:  # a part that errored is not a measurement: the run fails (skip it on purpose with --skip)
        print(f"mmtp bench: {len(errored)} part(s) errored: {', '.join(errored)} (leave a part out on purpose "
              f"with --skip)", file=sys.stderr)
        return 1
    if not result["parts"]:
        print("mmtp bench: no part ran (every part was left out); nothing was measured", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time the implementations, training, data and the suite on this machine",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer repeats; skip torch.compile and the thorough suite")
    p.add_argument("--json", type=OutputFile((".json",)), metavar="PATH", help="also write every figure as JSON")
    p.add_argument("--config", type=ConfigArg(), default="paper", metavar=CONFIG_METAVAR, help=named_configs_help())
    p.add_argument("--batch", type=Integer(1, 65536), default=64, help="batch size of the forward and training parts (64)")
    p.add_argument("--repeats", type=Integer(1, 10_000), help="timed runs per fast part (7; --quick 3)")
    p.add_argument("--slow-repeats", type=Integer(1, 10_000), help="timed runs per slow part: reference, literal, data (3; --quick 1)")
    p.add_argument("--threads", type=PROCESSES, help="threads for every part but the suite (default: usable CPUs)")
    p.add_argument("--matmul-sizes", type=IntegerList(1, 32768, "512,1024"), default=(512, 1024, 1536, 2048),
                   metavar="N,N,...", help="n of the n x n float32 matmuls whose best rate is the peak (512,1024,1536,2048)")
    p.add_argument("--workers", type=PROCESSES, default=2, help="worker processes of the parallel encoding (2)")
    p.add_argument("--data", type=InputFolder(("argoverse2",)), metavar="DIR", help="Argoverse 2 data (default $MMTP_ARGOVERSE2_DIR)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the torch parts run (cpu)")
    p.add_argument("--part", action="append", default=[], type=Text("a part name or its prefix", example="matmul"), metavar="PREFIX", help="only parts starting so (repeatable)")
    p.add_argument("--skip", action="append", default=[], type=Text("a part name, prefix or glob", example="suite.*"), metavar="PREFIX|GLOB", help="skip these parts (repeatable)")
    p.add_argument("--part-timeout", type=COUNT, default=600, metavar="S",
                   help="stop a part after S seconds and report it as timed out (600)")
    p.add_argument("--baseline", type=Text("a git revision", r"[^\s-][^\s]*", "HEAD"), metavar="REV", help="also time the compared parts with git revision REV's code, "
                   "in the same run (needs a git checkout)")
    p.add_argument("--baseline-rounds", type=Integer(1, 100), default=2, metavar="N",
                   help="alternations of this code and REV's per compared part (2)")
    p.add_argument("--in-process", action="store_true", help="run the parts in this process (no per-part peak memory)")
    p.add_argument("--list", action="store_true", help="list the parts and exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=_bench)

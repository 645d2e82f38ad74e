"""Encoding throughput on the shared Argoverse 2 sensor logs (and the scenario), in samples/s.

    python benchmarks/encode_throughput.py [--data DIR] [--repeats 3] [--workers 2] [--json OUT]

DIR defaults to $MMTP_ARGOVERSE2_DIR, else ../shared/data/argoverse2 next to the repository.
What it measures, each the best of `repeats` runs (the machine's noise is one-sided):

  load          reading the three logs into Scenes (annotations, poses, map, centrelines)
  encode        load + encode every sample in memory, one process
  cache, 1      `encode_dataset` into a fresh folder, one process (load, encode, write .npz)
  cache, N      the same with N worker processes

Samples: every eligible target (any dynamic agent observed over its 2 s history and 3 s
future) at every step, the paper's windows. The parallel unit is one log: with three logs
and two workers one worker encodes two of them, so two workers can at best reach 1.5x here.
A second part encodes `--synthetic` small synthetic scenes with 1 and N workers, the shape
of a real split (thousands of small scenarios), where the unit is small.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from mmtp.spec import Config
from mmtp.spec.files import write_json
from mmtp.scenes.pipeline import encode_dataset
from mmtp.scenes.encoding import EncodingOptions, SceneEncoder
from mmtp.scenes.sensor_logs import load_sensor_log
from mmtp.scenes.sources import synthetic_items


def find_data(arg: str | None) -> Path:
    candidates = [arg, os.environ.get("MMTP_ARGOVERSE2_DIR"),
                  str(Path(__file__).resolve().parents[2] / "shared" / "data" / "argoverse2")]
    for c in candidates:
        if c and (Path(c) / "sensor_logs").is_dir():
            return Path(c)
    raise SystemExit("no Argoverse 2 data: pass --data DIR or set MMTP_ARGOVERSE2_DIR")


def best_of(repeats: int, fn):
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--synthetic", type=int, default=300, metavar="N",
                        help="also encode N synthetic scenes (many small items) with 1 and with N workers")
    parser.add_argument("--json", metavar="OUT", help="also write the numbers as JSON")
    args = parser.parse_args()
    data = find_data(args.data)
    logs = sorted(p for p in (data / "sensor_logs").iterdir() if p.is_dir())
    config, options = Config(), EncodingOptions()

    load_s, scenes = best_of(args.repeats, lambda: [load_sensor_log(p) for p in logs])
    samples = sum(len(SceneEncoder(s, config, options).selection()) for s in scenes)

    def encode_in_memory():
        return sum(len(SceneEncoder(load_sensor_log(p), config, options).samples()) for p in logs)

    encode_s, n = best_of(args.repeats, encode_in_memory)
    assert n == samples

    def cache_run(workers):
        def run():
            out = Path(tempfile.mkdtemp(prefix="mmtp-bench-"))
            try:
                report = encode_dataset(data / "sensor_logs", out, config, options, workers=workers, progress=False)
                size = sum(f.stat().st_size for f in out.glob("*.npz"))
            finally:
                shutil.rmtree(out)
            assert report.samples == samples and report.failed == 0
            return size
        return best_of(args.repeats, run)

    cache1_s, size = cache_run(1)
    cacheN_s, _ = cache_run(args.workers)

    synthetic = {}
    if args.synthetic:
        items = synthetic_items(args.synthetic, seed=0)
        all_targets = EncodingOptions(targets="all")
        for workers in (1, args.workers):
            def run():
                out = Path(tempfile.mkdtemp(prefix="mmtp-bench-"))
                try:
                    return encode_dataset(items, out, config, all_targets, workers=workers, progress=False).samples
                finally:
                    shutil.rmtree(out)
            synthetic[workers] = best_of(args.repeats, run)

    rows = [("load (3 logs)", load_s, None), ("encode in memory, 1 process", encode_s, samples / encode_s),
            ("encode_dataset, 1 worker", cache1_s, samples / cache1_s),
            (f"encode_dataset, {args.workers} workers", cacheN_s, samples / cacheN_s)]
    print(f"Argoverse 2 sensor logs: {len(logs)} logs, {samples} samples (paper windows 20/30, every eligible "
          f"target at every step), cache {size / 1e6:.0f} MB float32")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python "
          f"{platform.python_version()}; best of {args.repeats}")
    print(f"{'stage':<34} {'seconds':>8} {'samples/s':>10}")
    for name, seconds, rate in rows:
        print(f"{name:<34} {seconds:>8.2f} {'' if rate is None else f'{rate:>10.0f}'}")
    print(f"speedup with {args.workers} workers: {cache1_s / cacheN_s:.2f}x (bounded by {len(logs)} logs over "
          f"{args.workers} workers: at most {len(logs) / -(-len(logs) // args.workers):.2f}x)")
    if synthetic:
        n_syn = synthetic[1][1]
        print(f"synthetic: {args.synthetic} scenes, {n_syn} samples (every eligible target at the current step)")
        for workers, (seconds, _) in synthetic.items():
            print(f"{f'encode_dataset, {workers} worker' + ('s' if workers > 1 else ''):<34} {seconds:>8.2f} "
                  f"{n_syn / seconds:>10.0f}")
        print(f"speedup with {args.workers} workers: {synthetic[1][0] / synthetic[args.workers][0]:.2f}x")
    if args.json:
        write_json(args.json, {
            "logs": len(logs), "samples": samples, "cache_bytes": size, "repeats": args.repeats,
            "cpus": os.cpu_count(), "load_s": load_s, "encode_in_memory_s": encode_s,
            "encode_dataset_1_s": cache1_s, f"encode_dataset_{args.workers}_s": cacheN_s,
            "samples_per_s": {"encode_in_memory": samples / encode_s, "encode_dataset_1": samples / cache1_s,
                              f"encode_dataset_{args.workers}": samples / cacheN_s},
            "synthetic": {str(w): {"seconds": t, "samples": n} for w, (t, n) in synthetic.items()}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

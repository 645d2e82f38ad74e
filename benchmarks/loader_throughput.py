"""Is the loader the bottleneck? Loader samples/s alone against a training step's samples/s.

    python benchmarks/loader_throughput.py [--files 400] [--log-cache DIR] [--batch-size 64]
                                           [--workers 0 2] [--steps 4] [--threads N] [--json OUT]

Parts, all at the paper's sizes (Config(): 11 agents x 20 steps, 40 lanes x 10 waypoints):

  scenario files   `--files` single-sample cache files (`mmtp scenes encode synthetic`, one focal
                   sample per scene: the shape of an Argoverse 2 / Argoverse 1 split, one file per
                   scenario), read in a random file order: every sample is one np.load of its own
                   file, i.e. the random access of a 200k-file split (the per-sample cost does not
                   depend on how many files there are).
  consolidated     the same files after `mmtp consolidate` (one memory-mapped .npy per array,
                   `mmtp.scenes.consolidated`), read in a uniform random order.
  log file         `--log-cache`: a sensor-log cache (thousands of samples in one file), read in the
                   file-grouped order training uses (FileGroupedSampler's).
  training step    forward + backward + NAdam step of the paper's model (6.3M parameters) on one
                   batch, on this CPU.

Each loader figure is the DataLoader of the trainer (`mmtp.torch_impl.training.data.batch_loader`,
collate included) with 0 and N worker processes, samples/s over the whole pass; the step figure
is the median of `--steps` steps after one warm-up step.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

from mmtp.spec.files import write_json
from mmtp.spec.schema import LOSS


def loader_rate(data, order, batch_size, workers) -> float:
    from mmtp.torch_impl.training.data import batch_loader, step_batches

    batches = step_batches(order, batch_size)
    start = time.perf_counter()
    n = 0
    for batch in batch_loader(data, batches, workers):
        n += len(batch["future"])
    return n / (time.perf_counter() - start)


def step_rate(config, batch_size, steps) -> float:
    from mmtp.scenes import synthetic_batch
    from mmtp.spec import init_weights
    from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, loss

    x = batch_to_tensors(synthetic_batch(config, batch_size, 0))
    model = MultiModalTransformer(config).load_canonical(init_weights(config, 0)).train()
    opt = torch.optim.NAdam(model.parameters(), lr=1e-4)
    times = []
    for k in range(steps + 1):
        start = time.perf_counter()
        out = model.forward_batch(x)
        terms = loss(out["trajectories"], out["scores"], x["future"])
        opt.zero_grad()
        terms[LOSS].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        if k:
            times.append(time.perf_counter() - start)
    return batch_size / statistics.median(times)


def main() -> None:
    from mmtp.cli import main as mmtp
    from mmtp.spec import Config
    from mmtp.torch_impl.training.data import as_dataset, epoch_order

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--files", type=int, default=400)
    ap.add_argument("--log-cache", help="a sensor-log cache folder at the paper's sizes (mmtp scenes encode LOG DIR)")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads for the step (0: torch's default)")
    ap.add_argument("--json")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    config = Config()
    results = {"machine": f"{platform.machine()} {torch.get_num_threads()} torch threads, {platform.platform()}",
               "batch_size": args.batch_size, "loader_samples_per_s": {}}
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "scenarios"
        mmtp(["scenes", "encode", "synthetic", str(cache), "--synthetic", str(args.files), "--no-progress"])
        mmtp(["consolidate", str(cache), str(Path(tmp) / "consolidated")])
        parts = [("scenario files, random file order", cache, "uniform"),
                 ("consolidated, uniform random order", Path(tmp) / "consolidated", "uniform")]
        if args.log_cache:
            parts.append(("log file, file-grouped order", Path(args.log_cache), "files"))
            mmtp(["consolidate", args.log_cache, str(Path(tmp) / "log_consolidated")])
            parts.append(("log consolidated, uniform random order", Path(tmp) / "log_consolidated", "uniform"))
        for name, folder, shuffle in parts:
            data = as_dataset(str(folder), config)
            order = epoch_order(data.group_sizes, 0, 0, shuffle)
            for w in args.workers:
                rate = loader_rate(data, order, args.batch_size, w)
                results["loader_samples_per_s"][f"{name}, {w} workers"] = rate
                print(f"loader  {name:<36} {w} workers  {rate:9.0f} samples/s  ({len(data)} samples)", flush=True)
    rate = step_rate(config, args.batch_size, args.steps)
    results["training_step_samples_per_s"] = rate
    print(f"training step, paper model (6.3M parameters), batch {args.batch_size}: {rate:9.1f} samples/s")
    if args.json:
        write_json(args.json, results)


if __name__ == "__main__":
    main()

"""Time the torch model's forward pass: literal vs fast attention (float32, eval, no_grad).

    /tmp/venv/bin/python benchmarks/torch_forward.py [--batch 64] [--repeats 10] [--config small]
                                                     [--dtype float64] [--profile] [--compile]

Prints the median and best wall time of each formulation, the speed-up, the largest
difference between their outputs, with --profile the time per top-level part, and with
--compile the time of `torch.compile` of the fast model (compilation itself excluded).
No assertions: numbers only. On a shared machine, trust "best" over "median".
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from mmtp.conformance.batches import random_batch
from mmtp.spec import Config, init_weights, small_config
from mmtp.spec import INPUT_KEYS as INPUTS  # the model's positional inputs, in order
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors


def time_forward(model: torch.nn.Module, args: tuple, repeats: int, warmup: int = 2) -> list[float]:
    with torch.no_grad():
        for _ in range(warmup):
            model(*args)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            model(*args)
            times.append(time.perf_counter() - start)
    return times


def profile_parts(model: MultiModalTransformer, args: tuple, repeats: int) -> dict[str, float]:
    """Median seconds spent in each top-level submodule (forward hooks around each call)."""
    spent: dict[str, list[float]] = {}
    starts: dict[str, float] = {}
    hooks = []
    for name, module in model.named_children():
        hooks.append(module.register_forward_pre_hook(lambda m, a, n=name: starts.__setitem__(n, time.perf_counter())))
        hooks.append(module.register_forward_hook(
            lambda m, a, o, n=name: spent.setdefault(n, []).append(time.perf_counter() - starts[n])))
    time_forward(model, args, repeats)
    for h in hooks:
        h.remove()
    return {name: statistics.median(ts) for name, ts in spent.items()}


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=positive_int, default=64)
    parser.add_argument("--repeats", type=positive_int, default=10)
    parser.add_argument("--config", choices=("paper", "small"), default="paper")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--profile", action="store_true", help="also time each top-level part")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile of the fast model")
    args = parser.parse_args()
    config = Config() if args.config == "paper" else small_config()
    dtype = getattr(torch, args.dtype)
    weights = init_weights(config, seed=0)
    batch = batch_to_tensors(random_batch(config, args.batch, seed=0), dtype=dtype)
    inputs = tuple(batch[k] for k in INPUTS)
    print(f"config {args.config}, B = {args.batch}, {args.dtype}, eval, no_grad, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    results, outputs = {}, {}
    for formulation in ("literal", "fast"):
        model = MultiModalTransformer(config, attention=formulation).to(dtype).load_canonical(weights).eval()
        times = time_forward(model, inputs, args.repeats)
        results[formulation] = times
        with torch.no_grad():
            outputs[formulation] = model(*inputs)
        print(f"  {formulation:<8} median {statistics.median(times) * 1e3:8.1f} ms   best {min(times) * 1e3:8.1f} ms")
        if args.profile:
            for name, seconds in profile_parts(model, inputs, args.repeats).items():
                print(f"      {name:<20} {seconds * 1e3:8.1f} ms")
    if args.compile:
        model = MultiModalTransformer(config).to(dtype).load_canonical(weights).eval()
        compiled = torch.compile(model, fullgraph=True)
        start = time.perf_counter()
        with torch.no_grad():
            compiled(*inputs)
        print(f"  compile  {time.perf_counter() - start:8.1f} s (first call)")
        times = time_forward(compiled, inputs, args.repeats)
        print(f"  compiled median {statistics.median(times) * 1e3:8.1f} ms   best {min(times) * 1e3:8.1f} ms")
    speedup = statistics.median(results["literal"]) / statistics.median(results["fast"])
    worst = max(float((outputs["fast"][k] - outputs["literal"][k]).abs().max()) for k in outputs["fast"])
    print(f"  speed-up (median) {speedup:.2f}x; largest |fast - literal| over all outputs {worst:.2e}")


if __name__ == "__main__":
    main()

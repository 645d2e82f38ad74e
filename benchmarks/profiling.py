"""The top of each profile behind `mmtp bench`'s figures, written as text files.

    python -m mmtp.benchmarks.profiling [--out benchmarks/profiles] [--threads 2] [--only forward_b64 ...]

Profiles (paper configuration, float32, the batch of `conformance.batches.random_batch`):

    forward_b64       torch.profiler, 3 inference forwards at batch 64 (eval, inference mode)
    forward_b1        torch.profiler, 20 inference forwards at batch 1
    train_step_b64    torch.profiler, 3 training steps at batch 64 (train mode: forward with
                      dropout, loss, backward, gradient clipping, NAdam), one table by operator
                      and one by operator and input shapes
    encode_scenario   cProfile, the shared Argoverse 2 scenario loaded, encoded and written 20
                      times ($MMTP_ARGOVERSE2_DIR or --data; skipped without it)

Each file starts with the machine, its load before and after, the threads and the command;
then the top rows sorted by self time. The script imports only the package's public modules
(`mmtp.spec`, `mmtp.torch_impl`, `mmtp.conformance.batches`, `mmtp.scenes`), so it also
profiles an older checkout of the package when run as a file with that checkout first on the
import path (`mmtp bench --baseline` builds such an import root).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import os
import platform
import pstats
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROWS = 25
PROFILES = ("forward_b64", "forward_b1", "train_step_b64", "encode_scenario")


def _header(name: str, threads: int, note: str, label: str) -> list[str]:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return [f"profile {name}: {note}; code: {label}",
            f"machine: {cpu}, {os.cpu_count()} CPUs; threads {threads}",
            f"command: python -m mmtp.benchmarks.profiling --only {name} --threads {threads}"]


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def _model_inputs(batch_size: int):
    import torch

    from mmtp.conformance.batches import random_batch
    from mmtp.spec import INPUT_KEYS, Config, init_weights
    from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

    config = Config()
    model = MultiModalTransformer(config).load_canonical(init_weights(config, seed=0))
    batch = random_batch(config, batch_size, seed=0)
    tensors = batch_to_tensors(batch)
    future = torch.as_tensor(batch["future"], dtype=torch.float32)
    return config, model, tuple(tensors[k] for k in INPUT_KEYS), future


def _torch_profile(fn: Callable[[], None], calls: int, shapes: bool = False) -> str:
    from torch.profiler import ProfilerActivity, profile

    for _ in range(2):
        fn()
    start = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=shapes) as prof:
        for _ in range(calls):
            fn()
    wall = (time.perf_counter() - start) / calls
    tables = [f"wall time per call under the profiler: {wall * 1e3:.1f} ms (the profiler adds its own overhead)",
              f"top {ROWS} operators by self CPU time, {calls} calls",
              prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=ROWS)]
    if shapes:
        tables += [f"top {ROWS} operators and input shapes by self CPU time",
                   prof.key_averages(group_by_input_shape=True).table(
                       sort_by="self_cpu_time_total", row_limit=ROWS, max_name_column_width=32,
                       max_shapes_column_width=72)]
    return "\n".join(tables)


def forward(batch_size: int, calls: int) -> str:
    import torch

    _, model, args, _ = _model_inputs(batch_size)
    model.eval()

    def run():
        with torch.inference_mode():
            model(*args)

    return _torch_profile(run, calls, shapes=True)


def train_step() -> str:
    import torch

    from mmtp.spec.schema import LOSS
    from mmtp.torch_impl import loss

    config, model, args, future = _model_inputs(64)
    model.train()
    optimizer = torch.optim.NAdam(model.parameters(), lr=config.learning_rate)

    def step():
        optimizer.zero_grad(set_to_none=True)
        out = model(*args)
        loss(out["trajectories"], out["scores"], future, config.loss_alpha, config.smooth_l1_beta,
             validate=False)[LOSS].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.gradient_clip_norm)
        optimizer.step()

    return _torch_profile(step, 3, shapes=True)


def encode_scenario(data: Path | None) -> str:
    from mmtp.scenes import EncodingOptions, SceneEncoder
    from mmtp.scenes.cache import save_samples
    from mmtp.scenes.sources import discover, load_item
    from mmtp.spec import Config

    folder = (data or Path(os.environ.get("MMTP_ARGOVERSE2_DIR", "."))) / "scenarios"
    items = list(discover(folder)) if folder.is_dir() else []
    if not items:
        return f"skipped: no Argoverse 2 scenario under {folder} (pass --data or set MMTP_ARGOVERSE2_DIR)"
    config, out = Config(), Path(tempfile.mkdtemp(prefix="mmtp-profile-"))
    calls = 20

    def run():
        for i, item in enumerate(items):
            save_samples(out / f"{i}.npz", SceneEncoder(load_item(item, config), config, EncodingOptions()).samples(),
                         config)

    try:
        run()
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        for _ in range(calls):
            run()
        profiler.disable()
        wall = (time.perf_counter() - start) / calls
    finally:
        shutil.rmtree(out, ignore_errors=True)
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text).strip_dirs()
    stats.sort_stats("tottime").print_stats(ROWS)
    stats.sort_stats("cumulative").print_stats(ROWS)
    return (f"wall time per scenario under cProfile: {wall * 1e3:.1f} ms, {calls} calls (cProfile adds its own overhead)\n"
            + text.getvalue())


def run_profile(name: str, threads: int, data: Path | None, label: str) -> str:
    from threadpoolctl import threadpool_limits

    notes = {"forward_b64": "3 inference forwards, batch 64", "forward_b1": "20 inference forwards, batch 1",
             "train_step_b64": "3 training steps, batch 64", "encode_scenario": "one AV2 scenario, 20 times"}
    import torch

    before = _load()
    with threadpool_limits(limits=threads):
        torch.set_num_threads(threads)
        if name == "forward_b64":
            body = forward(64, 3)
        elif name == "forward_b1":
            body = forward(1, 20)
        elif name == "train_step_b64":
            body = train_step()
        else:
            body = encode_scenario(data)
    lines = _header(name, threads, notes[name], label) + [f"load average before: {before}; after: {_load()}", "", body]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="benchmarks/profiles", help="folder of the .txt files (benchmarks/profiles)")
    parser.add_argument("--threads", type=int, default=2, help="torch and BLAS threads (2)")
    parser.add_argument("--only", nargs="+", choices=PROFILES, default=list(PROFILES), help="these profiles only")
    parser.add_argument("--data", type=Path, help="Argoverse 2 data (default $MMTP_ARGOVERSE2_DIR)")
    parser.add_argument("--label", default="this checkout", help="what code is profiled, for the header")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.only:
        text = run_profile(name, args.threads, args.data, args.label)
        (out / f"{name}.txt").write_text(text)
        print(f"written {out / (name + '.txt')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        raise SystemExit(main())

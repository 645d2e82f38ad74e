"""The measured parts of `mmtp bench`, one function each: options in, a dict of figures out.

    python -m mmtp.benchmarks.parts NAME OPTIONS_JSON     run one part, print its JSON on the last line

`mmtp bench` runs every part in a fresh subprocess this way, so that each part's peak memory
(`peak_rss_bytes`, the process's resident peak) is its own and no part warms another's caches
or allocator. A part that cannot run here (an optional port not installed, no data, no GPU)
raises `Unavailable` with the reason; the table says "not built" or "skipped" with it.

Every timed figure is `timing.repeat`'s median after warm-up with its spread, at
`options["threads"]` threads set by `timing.thread_limits` (torch and every BLAS pool).
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.conformance.adapters import ADAPTERS
from mmtp.spec import INPUT_KEYS, Config, init_weights, small_config
from mmtp.spec.files import write_bytes
from mmtp.spec.schema import LOSS

from .timing import peak_rss_bytes, repeat, thread_limits


class Unavailable(Exception):
    """The part cannot run on this machine; the message says why."""


def config_of(options: dict[str, Any]) -> Config:
    return Config.resolve(options["config"])


def _batch(options: dict[str, Any], batch_size: int | None = None) -> dict[str, np.ndarray]:
    from mmtp.conformance.batches import random_batch

    return random_batch(config_of(options), batch_size or options["batch"], seed=0)


# Rates a part derives from its median: {part: ((field, the count it divides by the median), ...)}.
RATES = {"train_step": (("samples_per_s", "batch"),), "loader": (("samples_per_s", "samples"),),
         "encode.scenario": (("scenarios_per_s", "scenarios"),)}


def _timed(options: dict[str, Any], fn: Callable[[], Any], slow: bool = False) -> dict[str, Any]:
    repeats = options["slow_repeats"] if slow else options["repeats"]
    return repeat(fn, repeats, options["warmup"])


# ---- the machine's limit --------------------------------------------------------------------

MATMUL_LIBRARIES = ("numpy", "torch")


def matmul(options: dict[str, Any]) -> dict[str, Any]:
    """The CPU's practical float32 peak: square matmuls (2 n^3 FLOPs) of a few sizes in NumPy and torch,
    each repeated; the peak is the best median rate over sizes and libraries."""
    rates = []
    for library in MATMUL_LIBRARIES if options["device"] == "cpu" else ("torch",):
        for n in options["matmul_sizes"]:
            run = _matmul_call(library, n, options["device"])
            timed = _timed(options, run)
            flops = 2 * n**3
            rates.append({"library": library, "size": n, **timed,
                          "gflops": flops / timed["median_s"] / 1e9, "best_gflops": flops / timed["min_s"] / 1e9,
                          "worst_gflops": flops / timed["max_s"] / 1e9})
    peak = max(rates, key=lambda r: r["gflops"])
    return {**{k: peak[k] for k in ("median_s", "min_s", "max_s", "repeats", "warmup", "times_s")},
            "library": peak["library"], "size": peak["size"], "gflops": peak["gflops"],
            "best_gflops": max(r["best_gflops"] for r in rates), "rates": rates}


def _matmul_call(library: str, n: int, device: str) -> Callable[[], Any]:
    """One n x n @ n x n float32 product into a preallocated output (no allocation timed)."""
    if library == "numpy":
        rng = np.random.default_rng(0)
        a, b = (rng.standard_normal((n, n), dtype=np.float32) for _ in range(2))
        out = np.empty((n, n), dtype=np.float32)
        return lambda: np.matmul(a, b, out=out)
    import torch

    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    out = torch.empty(n, n, device=device)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    return lambda: (torch.mm(a, b, out=out), sync())


def _sync(options: dict[str, Any]) -> Callable[[], None]:
    import torch

    return torch.cuda.synchronize if options["device"] == "cuda" else (lambda: None)


# ---- forward passes --------------------------------------------------------------------------

def _reference(options: dict[str, Any], dtype) -> dict[str, Any]:
    from mmtp.reference import forward

    config = config_of(options)
    weights = {k: v.astype(dtype) for k, v in init_weights(config, seed=0).items()}
    batch = {k: (v.astype(dtype) if v.dtype.kind == "f" else v) for k, v in _batch(options).items() if k in INPUT_KEYS}
    one = {k: v[:1] for k, v in batch.items()}  # a batch of one says which dtype it runs in
    ran_in = str(forward(weights, one, config)["trajectories"].dtype)
    if ran_in != np.dtype(dtype).name:
        raise Unavailable(f"the reference runs in {ran_in} only (given {np.dtype(dtype).name} inputs and weights)")
    result = _timed(options, lambda: forward(weights, batch, config), slow=True)
    result["dtype"] = ran_in
    return result


def reference64(options):
    """The NumPy reference in float64, as it runs."""
    return _reference(options, np.float64)


def reference32(options):
    """The NumPy reference given float32 weights and inputs (it keeps the dtype it is given)."""
    return _reference(options, np.float32)


def _torch_model(options: dict[str, Any], attention: str = "fast", dtype: str = "float32"):
    import torch

    from mmtp.torch_impl import MultiModalTransformer

    config = config_of(options)
    model = MultiModalTransformer(config, attention=attention).to(getattr(torch, dtype))
    return model.load_canonical(init_weights(config, seed=0)).to(options["device"]).eval()


def _torch_inputs(options: dict[str, Any], batch_size: int | None = None, dtype: str = "float32") -> tuple:
    import torch

    from mmtp.torch_impl import batch_to_tensors

    tensors = batch_to_tensors(_batch(options, batch_size), dtype=getattr(torch, dtype))
    return tuple(tensors[k].to(options["device"]) for k in INPUT_KEYS)


def _torch_forward(options, attention="fast", dtype="float32", compiled=False, batch_size=None):
    import torch

    model = _torch_model(options, attention, dtype)
    args = _torch_inputs(options, batch_size, dtype)
    sync = _sync(options)
    extra = {}
    with torch.inference_mode():
        if compiled:
            model = torch.compile(model, fullgraph=True)
            start = time.perf_counter()
            model(*args)
            sync()
            extra["compile_s"] = time.perf_counter() - start  # the first call: tracing and Inductor
        result = _timed(options, lambda: (model(*args), sync()), slow=attention == "literal")
    result.update(extra, dtype=dtype, attention=attention, compiled=compiled)
    return result


def torch_literal(options):
    """The literal formulation (keys and values projected), float32, eval, no_grad."""
    return _torch_forward(options, "literal")


def torch_literal64(options):
    """The literal formulation in float64: the reference's precision, for the reference-vs-torch ratio."""
    return _torch_forward(options, "literal", "float64")


def torch_fast(options):
    """The production model (folded attention), float32, eager."""
    return _torch_forward(options, "fast")


def torch_compiled(options):
    """The production model under torch.compile(fullgraph=True), float32; compile time reported apart."""
    return _torch_forward(options, "fast", compiled=True)


def _port(options: dict[str, Any], name: str, batch_size: int | None = None) -> dict[str, Any]:
    config = config_of(options)
    try:
        adapter = _onnx_adapter(options, config) if name == "onnx" else _load_adapter(name, config)
    except Unavailable:
        raise
    except Exception as exc:  # the optional port, or what it needs (onnxruntime, keras), is not installed
        raise Unavailable(f"not built: {type(exc).__name__}: {exc}") from None
    adapter.load_weights(init_weights(config, seed=0))
    batch = {k: v for k, v in _batch(options, batch_size).items() if k in INPUT_KEYS}
    result = _timed(options, lambda: adapter.forward(batch))
    result["implementation"] = getattr(adapter, "name", name)
    if name == "onnx":
        result["onnxruntime_intra_op_threads"] = adapter.num_threads
    else:
        result["threads_note"] = "the Keras backend's own thread pools (not set by --threads)"
    return result


def _load_adapter(name: str, config: Config):
    from mmtp.conformance.adapter import load_adapter

    return load_adapter(name, config, timeout=0, start_timeout=0)  # timed, not judged: a built-in, unbounded


def _onnx_adapter(options: dict[str, Any], config: Config):
    """The ONNX adapter with --threads intra-op threads, on the graph exported once per run
    (`options["onnx_model"]`, written by the first ONNX part, read by the next)."""
    from mmtp.conformance.adapters.onnx import OnnxAdapter, exported_model

    path = options.get("onnx_model")
    if path and not Path(path).is_file():
        write_bytes(path, exported_model(config))
    return OnnxAdapter(config, model_path=path or None, num_threads=options["threads"])


def onnx(options):
    """The ONNX port under onnxruntime (its conformance adapter: NumPy in and out)."""
    return _port(options, "onnx")


def keras(options):
    """The Keras port (its conformance adapter: NumPy in and out)."""
    return _port(options, "keras")


def _c_port(options: dict[str, Any], batch_size: int | None = None) -> dict[str, Any]:
    """The C port (ports/c), built here with cc, driven through the process protocol as `mmtp conform
    --impl c` drives it: NumPy in and out over its pipes, the five outputs asked for (`outputs`),
    one thread (plain C99). `port_cpu_s` is the port's own CPU time per forward (its replies'
    `cpu_seconds`), the part of the wall time that is not the pipes."""
    import statistics

    from mmtp.conformance.process import ProcessAdapter
    from mmtp.ports.c.build import BuildError, build
    from mmtp.spec import OUTPUT_KEYS

    try:
        binary = build()
    except BuildError as exc:
        raise Unavailable(f"not built: {exc}") from None
    config = config_of(options)
    batch = {k: v for k, v in _batch(options, batch_size).items() if k in INPUT_KEYS}
    cpu: list[float] = []
    with ProcessAdapter([str(binary)], config, outputs=OUTPUT_KEYS) as port:
        port.load_weights(init_weights(config, seed=0))

        def run():
            port.forward(batch)
            cpu.append(float(port.last_reply.get("cpu_seconds", "nan")))

        result = _timed(options, run)
    timed = cpu[-result["repeats"]:]
    result.update(implementation=port.name, port_cpu_s=statistics.median(timed), port_cpu_min_s=min(timed),
                  threads_note="one thread: plain C99 (--threads does not apply)")
    return result


def c_port(options):
    """The C port (ports/c, C99, one thread) through the process protocol."""
    return _c_port(options)


def latency_c(options):
    """Batch 1, the C port through the process protocol."""
    return _c_port({**options, "repeats": options["latency_repeats"]}, batch_size=1)


# ---- one sample ------------------------------------------------------------------------------

def latency_fast(options):
    """Batch 1, production model, eager, float32."""
    return _torch_forward({**options, "repeats": options["latency_repeats"]}, "fast", batch_size=1)


def latency_compiled(options):
    """Batch 1, production model under torch.compile, float32."""
    return _torch_forward({**options, "repeats": options["latency_repeats"]}, "fast", compiled=True, batch_size=1)


def latency_onnx(options):
    """Batch 1, the ONNX port."""
    return _port({**options, "repeats": options["latency_repeats"]}, "onnx", batch_size=1)


def latency_predictor(options):
    """One target through `mmtp.torch_impl.Predictor`, as an online caller asks: a synthetic
    junction scene's focal track encoded at its present (no future), the contract's checks,
    the forward pass (inference mode, reused input buffers), back to the city frame; float32."""
    from mmtp.scenes import generate_scene
    from mmtp.torch_impl import Predictor

    config = config_of(options)
    predictor = Predictor.from_weights(init_weights(config, seed=0), config, device=options["device"])
    scene = generate_scene(0, config.history_steps, config.history_steps)  # ends at its present
    sync = _sync(options)
    result = _timed({**options, "repeats": options["latency_repeats"]}, lambda: (predictor(scene), sync()))
    result.update(target=scene.focal_id, lanes=len(scene.lane_map), tracks=scene.tracks.num_tracks)
    return result


# ---- training and data -----------------------------------------------------------------------

def train_step(options):
    """One optimizer step per batch as the trainer takes it: forward (train mode, dropout on),
    L = L_score + alpha L_traj (`loss(..., validate=False)`), backward, gradient clipping at the
    recipe's norm, NAdam at the recipe's rate."""
    import torch

    from mmtp.torch_impl import loss

    config = config_of(options)
    model = _torch_model(options).train()
    args = _torch_inputs(options)
    future = torch.as_tensor(_batch(options)["future"], dtype=torch.float32, device=options["device"])
    optimizer = torch.optim.NAdam(model.parameters(), lr=config.learning_rate)
    sync = _sync(options)

    def step():
        optimizer.zero_grad(set_to_none=True)
        out = model(*args)
        loss(out["trajectories"], out["scores"], future, config.loss_alpha, config.smooth_l1_beta,
             validate=False)[LOSS].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.gradient_clip_norm)
        optimizer.step()
        sync()

    result = _timed(options, step)
    result.update(batch=options["batch"], samples_per_s=options["batch"] / result["median_s"])
    return result


def loader(options):
    """The data loader alone: EncodedDataset + FileGroupedSampler + collate over an encoded cache of
    synthetic scenes (encoded once into a temporary folder, untimed), one process."""
    from torch.utils.data import DataLoader

    from mmtp.scenes import EncodingOptions, encode_dataset
    from mmtp.scenes.dataset import EncodedDataset, FileGroupedSampler, collate
    from mmtp.scenes.sources import synthetic_items

    config = config_of(options)
    folder = Path(tempfile.mkdtemp(prefix="mmtp-bench-cache-"))
    try:
        encode_dataset(synthetic_items(options["loader_scenes"], seed=0), folder, config,
                       EncodingOptions(targets="all"), workers=1, progress=False)
        dataset = EncodedDataset(folder, config=config)
        data = DataLoader(dataset, batch_size=options["batch"], sampler=FileGroupedSampler(dataset, seed=0),
                          collate_fn=collate, num_workers=0)
        result = _timed(options, lambda: sum(len(b["agents"]) for b in data), slow=True)
        result.update(samples=len(dataset), scenes=options["loader_scenes"],
                      samples_per_s=len(dataset) / result["median_s"])
        return result
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _data_dir(options: dict[str, Any]) -> Path:
    import os

    candidates = [options.get("data"), os.environ.get("MMTP_ARGOVERSE2_DIR")]
    for c in candidates:
        if c and (Path(c) / "sensor_logs").is_dir():
            return Path(c)
    raise Unavailable("no Argoverse 2 data: pass --data DIR or set MMTP_ARGOVERSE2_DIR")


def _encode_logs(options: dict[str, Any], workers: int) -> dict[str, Any]:
    from mmtp.scenes import EncodingOptions, encode_dataset

    logs = _data_dir(options) / "sensor_logs"
    config, counts = config_of(options), []

    def run():
        out = Path(tempfile.mkdtemp(prefix="mmtp-bench-encode-"))
        try:
            report = encode_dataset(logs, out, config, EncodingOptions(), workers=workers, progress=False)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        if report.failed:
            raise RuntimeError(f"encoding {logs}: {report.failed} failures")
        counts.append(report.samples)

    result = _timed({**options, "warmup": 0}, run, slow=True)
    samples = counts[-1]
    result.update(workers=workers, logs=sum(1 for p in logs.iterdir() if p.is_dir()), samples=samples,
                  samples_per_s=samples / result["median_s"],
                  samples_per_s_per_worker=samples / result["median_s"] / workers)
    return result


def encode_logs_1(options):
    """`encode_dataset` on the shared Argoverse 2 sensor logs (load, encode every eligible target at
    every step, write the cache), one process."""
    return _encode_logs(options, 1)


def encode_logs_workers(options):
    """The same with `options["workers"]` worker processes (the unit of work is one log)."""
    return _encode_logs(options, options["workers"])


def encode_scenario(options):
    """One Argoverse 2 motion-forecasting scenario loaded, encoded (its focal track, the default
    options) and written to a cache file, one process: scenarios per second."""
    from mmtp.scenes import EncodingOptions, SceneEncoder
    from mmtp.scenes.cache import save_samples
    from mmtp.scenes.sources import discover, load_item

    folder = _data_dir(options) / "scenarios"
    items = list(discover(folder)) if folder.is_dir() else []
    if not items:
        raise Unavailable(f"no Argoverse 2 scenario under {folder}")
    config, out = config_of(options), Path(tempfile.mkdtemp(prefix="mmtp-bench-scenario-"))
    try:
        def run():
            for i, item in enumerate(items):
                save_samples(out / f"{i}.npz", SceneEncoder(load_item(item, config), config, EncodingOptions()).samples(),
                             config)

        result = _timed({**options, "repeats": options["latency_repeats"]}, run)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    result.update(scenarios=len(items), scenarios_per_s=len(items) / result["median_s"])
    return result


# ---- the conformance suite -------------------------------------------------------------------

def _suite(options: dict[str, Any], impl: str, profile: str) -> dict[str, Any]:
    from mmtp.conformance import load_adapter
    from mmtp.conformance.report import FAILING
    from mmtp.conformance.runner import run_suite

    try:
        load_adapter(impl, small_config())  # is this adapter built here?
    except Exception as exc:
        raise Unavailable(f"not built: {type(exc).__name__}: {exc}") from None
    start = time.perf_counter()
    report = run_suite(impl, profile=profile, seed=0)
    seconds = time.perf_counter() - start
    failed = [r.name for r in report.results if r.status in FAILING]
    return {"median_s": seconds, "min_s": seconds, "max_s": seconds, "repeats": 1, "warmup": 0,
            "impl": impl, "profile": profile, "exit_code": report.exit_code, "checks": len(report.results),
            "not_passing": failed}


SUITE_IMPLS = tuple(name for name, entry in ADAPTERS.items() if entry.fast)  # CI profile: every built-in adapter
THOROUGH_IMPLS = ("reference", "torch")


def _suite_part(impl: str, profile: str):
    def part(options):
        return _suite(options, impl, profile)

    part.__doc__ = f"`mmtp conform --impl {impl} --profile {profile}` wall time (in process, 1 BLAS thread)."
    return part


PARTS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "matmul": matmul,
    "forward.reference64": reference64, "forward.reference32": reference32,
    "forward.torch_literal64": torch_literal64, "forward.torch_literal": torch_literal,
    "forward.torch_fast": torch_fast, "forward.torch_compiled": torch_compiled,
    "forward.onnx": onnx, "forward.keras": keras, "forward.c": c_port,
    "latency.torch_fast": latency_fast, "latency.torch_compiled": latency_compiled, "latency.onnx": latency_onnx,
    "latency.c": latency_c, "latency.torch_predictor": latency_predictor,
    "train_step": train_step, "loader": loader,
    "encode.logs_1": encode_logs_1, "encode.logs_workers": encode_logs_workers, "encode.scenario": encode_scenario,
    **{f"suite.{impl}.ci": _suite_part(impl, "ci") for impl in SUITE_IMPLS},
    **{f"suite.{impl}.thorough": _suite_part(impl, "thorough") for impl in THOROUGH_IMPLS},
}
TORCH_PARTS = ("forward.torch_", "latency.torch_", "train_step", "matmul")


def run_part(name: str, options: dict[str, Any]) -> dict[str, Any]:
    """One part at `options["threads"]` threads; never raises: errors and unavailability are results."""
    if name not in PARTS:
        raise ValueError(f"part: expected one of {sorted(PARTS)}, got {name!r}")
    start = time.perf_counter()
    try:
        if options["device"] == "cuda" and not name.startswith(TORCH_PARTS):
            raise Unavailable("CPU only (--device cuda runs the torch parts on the GPU)")
        if name.startswith(TORCH_PARTS) or name.startswith("suite.torch"):
            import torch  # imported before the limits, so that torch's own thread setting is made too

            if options["device"] == "cuda" and not torch.cuda.is_available():
                raise Unavailable("--device cuda: no CUDA device here")
        threads = 1 if name.startswith("suite.") else options["threads"]  # the suite sets its own (1)
        with thread_limits(threads) as pools:
            result = {"status": "ok", **PARTS[name](options)}
        result["threads"], result["pools"] = threads, pools
    except Unavailable as exc:
        result = {"status": "not built" if str(exc).startswith("not built") else "skipped", "reason": str(exc)}
    except Exception as exc:  # reported in the table, the run goes on
        result = {"status": "error", "reason": f"{type(exc).__name__}: {exc}",
                  "traceback": traceback.format_exc(limit=-3)}
    result["part_s"] = time.perf_counter() - start
    result["peak_rss_bytes"] = peak_rss_bytes()
    return result


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m mmtp.benchmarks.parts NAME OPTIONS_JSON", file=sys.stderr)
        return 2
    result = run_part(argv[0], json.loads(argv[1]))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""`mmtp export onnx OUT.onnx`: the torch model as one ONNX file (float32, dynamic B, N, L, W).

    mmtp export onnx model.onnx --weights trained.npz      canonical weights (their configuration inside)
    mmtp export onnx model.onnx --config small --seed 0    deterministic random weights (`init_weights`)

The graph's inputs, outputs and metadata are described in `mmtp.ports.onnx_export` and
docs/ports.md. Run it with `mmtp conform --impl onnx` (MMTP_ONNX_MODEL=model.onnx) or any
ONNX runtime. Nothing is imported (torch, onnx) until the command runs.
"""

from __future__ import annotations

import argparse
import os

from mmtp.spec import CONFIG_METAVAR, named_configs_help
from mmtp.spec.flags import SEED, ConfigArg, InputFile, OutputFile
from pathlib import Path


def _config(value: str):
    from mmtp.spec import Config

    return Config.resolve(value)


def _export(args: argparse.Namespace) -> int:
    from mmtp.spec import init_weights, load_weights

    from .onnx_export import export_onnx

    out = Path(args.output)
    if args.weights is not None:
        if args.config is not None or args.seed is not None:
            raise ValueError("--weights carries its configuration: give it without --config and --seed")
        weights, config = load_weights(args.weights)
        source = f"weights {os.fspath(args.weights)!r}"
    else:
        config = _config(args.config or "paper")
        seed = 0 if args.seed is None else args.seed
        weights = init_weights(config, seed)
        source = f"init_weights(seed={seed}), config {args.config or 'paper'}"
    export_onnx(weights, config, out)
    print(f"wrote {out} ({out.stat().st_size} bytes, float32, opset 18, dynamic B/N/L/W) from {source}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="export the model to another format (onnx)")
    formats = p.add_subparsers(dest="format", metavar="FORMAT")
    onnx = formats.add_parser("onnx", help="the torch model as an ONNX graph (float32, dynamic B, N, L, W)",
                              description=__doc__.split("\n")[0])
    onnx.add_argument("output", type=OutputFile((".onnx",)), metavar="OUT.onnx", help="the file to write")
    onnx.add_argument("--weights", type=InputFile(("weights",)), metavar="FILE.npz", help="canonical weights (mmtp.spec.save_weights)")
    onnx.add_argument("--config", type=ConfigArg(), metavar=CONFIG_METAVAR, help="with random weights: " + named_configs_help())
    onnx.add_argument("--seed", type=SEED, help="with random weights: init_weights' seed (default 0)")
    onnx.set_defaults(func=_export)

    def no_format(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=no_format)


__all__ = ["register"]

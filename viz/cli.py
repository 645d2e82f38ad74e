"""`mmtp plot SCENE`: the paper's Fig. 3 and Fig. 4 for one sample of a scene.

    mmtp plot synthetic:3                                       random weights (seed 0), paper config
    mmtp plot ../shared/data/argoverse2/scenarios/0a1e6f0a-... --weights trained.npz
    mmtp plot ../shared/data/argoverse2/sensor_logs/3b35... --checkpoint run/best.pt --sample 5 --svg

SCENE: `synthetic[:SEED]`, an Argoverse 2 scenario folder (or parquet), a sensor-log folder, or
a cache file from `mmtp scenes encode` (see mmtp.viz.inputs). Weights: `--weights W.npz`
(canonical), `--checkpoint CKPT` (a training checkpoint), or neither: random weights from
`--seed` for `--config` (the paper's by default). Writes fig3_<scene>_<i>.png and
fig4_<scene>_<i>.png (or .svg) into --out (default: the current folder) and prints their paths.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from mmtp.spec import CONFIG_METAVAR, Config, named_configs_help
from mmtp.scenes.sources import is_text_item
from mmtp.spec.flags import OPTIONAL_COUNT, SEED, ConfigArg, InputFile, InputPath, OutputFolder


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "scene"


def plot_scene(scene: str, out: str | Path, *, weights=None, checkpoint=None, config: Config | None = None,
               seed: int = 0, sample: int = 0, fmt: str = "png", impl: str = "torch", predictor=None) -> list[Path]:
    """Fig. 3 and Fig. 4 of sample `sample` of `scene`, written into `out`. -> the two paths"""
    from .figures import FORMATS, fig3, fig4, save
    from .inputs import scene_sample
    from .model import load_predictor

    if fmt not in FORMATS:
        raise ValueError(f"fmt: expected one of {FORMATS}, got {fmt!r}")
    if predictor is None:
        predictor = load_predictor(weights=weights, checkpoint=checkpoint, config=config, seed=seed, impl=impl)
    chosen = scene_sample(scene, predictor.config, sample)
    outputs = predictor.predict(chosen)
    stem = f"{_safe(chosen.scene_id)}_{sample}"
    out = Path(out)
    return [save(fig3(chosen, outputs, predictor.label), out / f"fig3_{stem}.{fmt}"),
            save(fig4(chosen, outputs, predictor.label), out / f"fig4_{stem}.{fmt}")]


def _plot(args: argparse.Namespace) -> int:
    config = Config.resolve(args.config) if args.config else None
    for path in plot_scene(args.scene, args.out, weights=args.weights, checkpoint=args.checkpoint, config=config,
                           seed=args.seed, sample=args.sample, fmt="svg" if args.svg else "png", impl=args.impl):
        print(path)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("plot", help="the paper's Fig. 3 (predictions) and Fig. 4 (per-mode attention)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", type=InputPath(("scene", "cache file"), text_items=is_text_item, example="synthetic"),
                   metavar="SCENE", help="synthetic[:SEED], an Argoverse 2 scenario or sensor log, "
                                                  "or a cache .npz")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--weights", type=InputFile(("weights",)), metavar="W.npz", help="canonical weights (mmtp export-weights, save_weights)")
    which.add_argument("--checkpoint", type=InputFile(("checkpoint",)), metavar="CKPT", help="a training checkpoint (mmtp train)")
    p.add_argument("--config", type=ConfigArg(), metavar=CONFIG_METAVAR, help="configuration for random weights: " + named_configs_help())
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random weights (default 0)")
    p.add_argument("--sample", type=OPTIONAL_COUNT, default=0, help="which sample of the scene (default 0)")
    p.add_argument("--impl", choices=("torch", "reference"), default="torch",
                   help="run the torch model (default) or the NumPy reference")
    p.add_argument("--svg", action="store_true", help="write SVG instead of PNG")
    p.add_argument("--out", type=OutputFolder(locked=False), default=".", metavar="DIR", help="output folder (default: the current one)")
    p.set_defaults(func=_plot)

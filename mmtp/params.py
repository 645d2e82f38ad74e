"""`mmtp params`: the parameter count, layer by layer, of the canonical weights or the torch model.

Glue above the implementations: the canonical count comes from `mmtp.spec`; the torch
model is imported only when asked for."""

from __future__ import annotations

import argparse

from mmtp.spec.flags import ConfigArg
from mmtp.spec import CONFIG_METAVAR, PAPER_PARAMETER_COUNT, Config, count_by_layer, named_configs_help, parameter_shapes


def load_config(name_or_path: str | None) -> Config:
    """The paper's configuration, a named one, or one read from a JSON file (`Config.resolve`)."""
    return Config.resolve(name_or_path)


def _weight_table(config: Config, markdown: bool) -> int:
    """Every canonical weight: name, shape (symbols and numbers), layout."""
    from mmtp.contract_tables import weight_rows, weights_markdown

    if markdown:
        print(weights_markdown(config), end="")
        return 0
    rows = weight_rows(config)
    width = max(len(name) for name, *_ in rows)
    shapes = [str(shape) for _, _, shape, _ in rows]
    shape_width = max(map(len, shapes))
    for (name, _, _, layout), shape in zip(rows, shapes):
        print(f"{name:<{width}}  {shape:<{shape_width}}  {layout.replace('`', '')}")
    return 0


def _params(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.weights or args.markdown:
        if args.impl != "reference":
            raise ValueError("--weights: lists the canonical weights; it takes no --impl")
        return _weight_table(config, args.markdown)
    if args.impl == "reference":
        counts = count_by_layer(parameter_shapes(config))
    else:
        from mmtp.torch_impl.model import MultiModalTransformer  # torch only when asked

        counts = MultiModalTransformer(config).parameter_counts()
    width = max(len(name) for name in counts)
    print(f"{'layer':<{width}}  {'parameters':>12}")
    for name, n in counts.items():
        print(f"{name:<{width}}  {n:>12,}")
    total = sum(counts.values())
    print(f"{'total':<{width}}  {total:>12,}")
    if config == Config():
        verdict = "matches" if total == PAPER_PARAMETER_COUNT else "DIFFERS FROM"
        print(f"({args.impl}: {verdict} the paper's {PAPER_PARAMETER_COUNT:,})")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("params", help="print the parameter count, layer by layer")
    p.add_argument("--impl", choices=("reference", "torch"), default="reference",
                   help="count the canonical weights (reference) or the torch model's parameters")
    p.add_argument("--config", type=ConfigArg(), metavar=CONFIG_METAVAR, help=named_configs_help())
    p.add_argument("--weights", action="store_true",
                   help="list every canonical weight instead: name, shape and layout (input-major, gate order, heads)")
    p.add_argument("--markdown", action="store_true",
                   help="with --weights: the table as Markdown, with its symbols (docs/porting.md's table)")
    p.set_defaults(func=_params)

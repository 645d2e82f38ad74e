"""`mmtp scenes inspect PATH` and `mmtp scenes encode PATH OUT`.

PATH is an item of a kind in the table of readers (`sources.READERS`: an Argoverse 2 scenario
folder or its parquet, a sensor-log folder, an Argoverse 1 CSV, `synthetic` / `synthetic:SEED`,
and any reader registered since), or a folder holding any number of items. The help lists them.

    mmtp scenes inspect ../shared/data/argoverse2/scenarios/0a1e6f0a-...
    mmtp scenes inspect synthetic:3 --windows av2
    mmtp scenes encode ../shared/data/argoverse2/sensor_logs out/logs --workers 2
    mmtp scenes encode synthetic out/synthetic --synthetic 1000 --workers 2
    mmtp scenes encode /data/av2/test out/av2-test --windows av2 --split test   samples without a future
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

import numpy as np

from mmtp.spec import CONFIG_METAVAR, WINDOWS, Config, named_configs_help, validate_batch, windows_help
from mmtp.spec.bounds import TimeLimitExceeded, deadline
from mmtp.spec.flags import (COUNT, FACTORY, OPTIONAL_COUNT, OPTIONAL_SECONDS, PROCESSES, SEED, ConfigArg, InputPath,
                             Integer, OutputFolder, Text)

from .encoding import STEP_MODES, TARGET_MODES, EncodingOptions, SceneEncoder, stack_samples
from .pipeline import DEFAULT_ITEM_TIMEOUT, ITEM_WORK, check_load_options_within
from . import sources, synthetic
from .sources import describe_kinds, detect, discover, load_item, parse_shard, synthetic_items


MAX_SYNTHETIC = 10_000_000  # their keys are listed up front: 10^7 is a few hundred MB, 10^20 would never end
SCENES = InputPath(("scene",), text_items=sources.is_text_item, example="synthetic")


def _config(args: argparse.Namespace) -> Config:
    base = Config.resolve(args.config)
    return base.with_windows(args.windows) if args.windows else base


OPTION_FLAGS = {"targets": "--targets", "steps": "--steps", "step_stride": "--stride",
                "target_history": "--target-history", "max_samples_per_scene": "--max-samples-per-scene",
                "future": "--split"}
SPLITS = ("train", "val", "test")


def _options(args: argparse.Namespace) -> EncodingOptions:
    """The flags as EncodingOptions. `--split test`: samples without a future at each scene's
    present (its own current step, else its last step); `--split train|val`: the future required;
    no --split: each scene's own (a test-split scene has none)."""
    split = getattr(args, "split", None)
    future = {None: "auto", "test": "none"}.get(split, "required")
    steps = "present" if split == "test" and args.steps == "default" else args.steps
    try:
        return EncodingOptions(targets=args.targets, steps=steps, step_stride=args.stride,
                               target_history=args.target_history, max_samples_per_scene=args.max_samples_per_scene,
                               future=future)
    except ValueError as exc:  # name the flag, not the field
        message = str(exc)
        for field, flag in OPTION_FLAGS.items():
            message = message.replace(f"EncodingOptions.{field}:", f"{flag} (EncodingOptions.{field}):")
        raise ValueError(message) from None


def _item_summary(item, args, config, options) -> dict:
    scene = load_item(item, config, av1_map=args.av1_map, allow_empty_map=args.allow_empty_map,
                      on_bad_lane="skip" if args.skip_bad_lanes else "error")
    tr, lanes = scene.tracks, scene.lane_map
    encoder = SceneEncoder(scene, config, options)
    pairs = encoder.selection()
    summary = {
        "path": scene.path, "source": scene.source, "scene_id": scene.scene_id, "city": scene.city,
        "steps": tr.num_steps, "tracks": tr.num_tracks,
        "tracks_by_type": dict(collections.Counter(tr.types).most_common()),
        "raw_types": dict(collections.Counter(tr.raw_types).most_common()),
        "observed_steps_per_track": {"min": int(tr.present.sum(1).min()), "median": float(np.median(tr.present.sum(1))),
                                     "max": int(tr.present.sum(1).max())},
        "tracks_with_gaps": int(sum(1 for p in tr.present if p.any() and
                                    np.flatnonzero(p)[-1] - np.flatnonzero(p)[0] + 1 != p.sum())),
        "focal_id": scene.focal_id, "default_current_step": scene.default_current_step,
        "heading_source": scene.heading_source, "velocity_source": scene.velocity_source,
        "lanes": len(lanes), "lanes_skipped": len(lanes.skipped),
        "lane_turn_direction": {k: int((lanes.attributes[:, 0] == v).sum()) for k, v in
                                (("unknown", -1), ("none", 0), ("left", 1), ("right", 2))},
        "lanes_in_intersection": int((lanes.attributes[:, 1] == 1).sum()),
        "lane_traffic_control": {k: int((lanes.attributes[:, 2] == v).sum()) for k, v in
                                 (("unknown", -1), ("no", 0), ("yes", 1))},
        "windows": {"history_steps": config.history_steps, "future_steps": config.future_steps},
        "samples": len(pairs), "eligible_targets": len({a for a, _ in pairs}), "notes": scene.notes,
        "scored_ids": list(scene.scored_ids), "has_future": scene.has_future, "samples_have_future": encoder.with_future,
    }
    if pairs:
        a, c = pairs[0]
        sample = encoder.sample(a, c)
        validate_batch(stack_samples([sample]), config, require_future=sample.has_future)
        summary["first_sample"] = {"target_id": sample.target_id, "current_step": sample.current_step,
                                   "neighbours": int(sample.agents_mask.sum()) - 1, "lanes": int(sample.lanes_mask.sum()),
                                   "future_end_m": None if sample.future is None else
                                   [round(float(v), 2) for v in sample.future[-1]]}
    return summary


def _print_summary(s: dict) -> None:
    print(f"{s['source']} {s['scene_id']} ({s['city'] or 'no city'})  {s['path']}")
    print(f"  steps {s['steps']} at 10 Hz, tracks {s['tracks']}: "
          + ", ".join(f"{k} {v}" for k, v in s["tracks_by_type"].items()))
    obs = s["observed_steps_per_track"]
    print(f"  observed steps per track: min {obs['min']}, median {obs['median']:g}, max {obs['max']}; "
          f"tracks with gaps {s['tracks_with_gaps']}")
    print(f"  focal track {s['focal_id']}, scored tracks {len(s['scored_ids'])}, default current step "
          f"{s['default_current_step']}" + ("" if s["has_future"] else "; no future (the scene ends at its present)"))
    print(f"  headings: {s['heading_source']}; velocities: {s['velocity_source']}")
    print(f"  lanes {s['lanes']} (skipped {s['lanes_skipped']}); turn " +
          ", ".join(f"{k} {v}" for k, v in s["lane_turn_direction"].items()) +
          f"; in intersection {s['lanes_in_intersection']}; traffic control " +
          ", ".join(f"{k} {v}" for k, v in s["lane_traffic_control"].items()))
    w = s["windows"]
    future = f"{w['future_steps']} future steps" if s["samples_have_future"] else "no future"
    print(f"  samples ({w['history_steps']} history / {future}): {s['samples']} "
          f"from {s['eligible_targets']} target tracks")
    if "first_sample" in s:
        f = s["first_sample"]
        end = "no future" if f["future_end_m"] is None else f"future ends at {f['future_end_m']} m"
        print(f"  first sample: target {f['target_id']} at step {f['current_step']}, {f['neighbours']} neighbours, "
              f"{f['lanes']} lanes, {end}")
    for note in s["notes"]:
        print(f"  note: {note}")


def _inspect(args: argparse.Namespace) -> int:
    config, options = _config(args), _options(args)
    if detect(args.path) is not None:
        items = list(discover(args.path))
    else:
        if args.limit is not None and args.limit < 0:
            raise ValueError(f"--limit: expected an int >= 0, got {args.limit}")
        items, kinds = [], collections.Counter()
        for item in discover(args.path):  # one walk: the first --limit items, and a count of all
            kinds[item.kind] += 1
            if args.limit is None or len(items) < args.limit:
                items.append(item)
        if not kinds:
            raise ValueError(f"{args.path}: no item of a known kind found in this folder (known kinds: "
                             f"{describe_kinds(on_disk=True)})")
        print(f"{args.path}: " + ", ".join(f"{v} {k}" for k, v in kinds.items()) +
              f"; inspecting the first {len(items)}")
    check_load_options_within(args.item_timeout, av1_map=args.av1_map, allow_empty_map=args.allow_empty_map,
                              on_bad_lane="skip" if args.skip_bad_lanes else "error")
    summaries = []
    for item in items:  # user code (a reader, an --av1-map factory) bounded as in an encode
        try:
            with deadline(args.item_timeout or None, ITEM_WORK, "--item-timeout"):
                summaries.append(_item_summary(item, args, config, options))
        except TimeLimitExceeded as exc:  # as any bad item: an error naming it
            raise ValueError(f"item {item.key} ({item.path}): {exc}") from None
    if args.json:
        print(json.dumps(summaries if len(summaries) != 1 else summaries[0], indent=2))
    else:
        for s in summaries:
            _print_summary(s)
    return 0


def _encode(args: argparse.Namespace) -> int:
    from .pipeline import encode_dataset

    config, options = _config(args), _options(args)
    if synthetic.READER.detect(args.path):  # --synthetic N scenes from --seed
        seed = synthetic.parse_seed(args.path, args.seed)
        if seed < 0:
            raise ValueError(f"{args.path} (--seed): expected a seed >= 0, got {seed}")
        source = synthetic_items(args.synthetic, seed)
    else:
        source = args.path
    report = encode_dataset(source, args.out, config, options, workers=args.workers, limit=args.limit,
                            shard=parse_shard(args.shard), dtype=args.dtype, compress=args.compress,
                            progress=not args.no_progress, strict=args.strict, av1_map=args.av1_map,
                            allow_empty_map=args.allow_empty_map,
                            on_bad_lane="skip" if args.skip_bad_lanes else "error", item_timeout=args.item_timeout)
    print(report.summary())
    for name in report.damaged:
        print(f"  {args.out}/{name}: was damaged (unreadable); encoded again", file=sys.stderr)
    for key, error in report.failures[:10]:
        print(f"  failed {key}: {error}", file=sys.stderr)
    if report.failed:
        print(f"  {report.failed} failures listed in {args.out}/failures.jsonl; rerun to retry them", file=sys.stderr)
    return 1 if report.failed else 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--windows", choices=tuple(WINDOWS), help=windows_help() + " (default: the configuration's)")
    p.add_argument("--config", type=ConfigArg(), metavar=CONFIG_METAVAR, help=named_configs_help())
    p.add_argument("--targets", choices=TARGET_MODES, default="default",
                   help="default: the focal track if the source has one, else every eligible track; scored: the "
                        "focal track and the scored ones (the Argoverse 2 multi-agent challenge's targets)")
    p.add_argument("--steps", choices=STEP_MODES, default="default",
                   help="default: the source's current step if it has one (AV2 49, AV1 19), else every eligible step "
                        "(the last step of a scene without a future); present: the source's current step, else the "
                        "scene's last step")
    p.add_argument("--split", choices=SPLITS,
                   help="test: samples without a future, at each scene's present (--steps present), as a test split "
                        "is predicted; train/val: every sample must have its future; default: each scene's own (a "
                        "test-split scenario, which ends at its present, gets samples without a future)")
    p.add_argument("--stride", type=COUNT, default=1, help="with every step: keep every N-th current step")
    p.add_argument("--target-history", choices=("full", "current"), default="full",
                   help="full: the target is observed over its whole history window (default)")
    p.add_argument("--max-samples-per-scene", type=COUNT, default=None, metavar="N",
                   help="keep at most N samples of each scene (default: all)")
    p.add_argument("--av1-map", type=FACTORY, metavar="MODULE:FACTORY",
                   help="Argoverse 1 map: a zero-argument factory returning a LaneMap or a city -> LaneMap callable")
    p.add_argument("--allow-empty-map", action="store_true", help="encode without lanes where a map has none")
    p.add_argument("--skip-bad-lanes", action="store_true",
                   help="skip (with a warning) lanes with fewer than two points instead of failing")
    p.add_argument("--limit", type=OPTIONAL_COUNT, default=None, help="at most N items")
    p.add_argument("--item-timeout", type=OPTIONAL_SECONDS, default=DEFAULT_ITEM_TIMEOUT, metavar="S",
                   help=f"seconds each item may take, its reader and --av1-map factory included (default "
                        f"{DEFAULT_ITEM_TIMEOUT:g}; 0: no limit); one past it fails as any bad item does")


def _path_help() -> tuple[str, str]:
    """PATH's help and the epilog listing the kinds, both from the table of readers."""
    readers = sources.READERS  # the table as it is now, with any reader registered since import
    width = max(len(r.kind) for r in readers)
    lines = [f"  {r.kind:<{width}}  {r.description}{'' if r.has_future else ' (no future)'}" for r in readers]
    return ("an item of one of the kinds listed below, or a folder of them",
            "PATH kinds, in detection order:\n" + "\n".join(lines))


def register(subparsers) -> None:
    p = subparsers.add_parser("scenes", help="Argoverse and synthetic scenes: inspect and encode")
    sub = p.add_subparsers(dest="scenes_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    path_help, kinds_epilog = _path_help()
    ins = sub.add_parser("inspect", help="summarise a scenario or log: agents, lanes, samples it yields",
                         epilog=kinds_epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    ins.add_argument("path", type=SCENES, help=path_help)
    _common(ins)
    ins.add_argument("--json", action="store_true", help="print the summary as JSON")
    ins.set_defaults(func=_inspect, limit=1)

    enc = sub.add_parser("encode", help="encode samples, one cache file per scenario (resumable, parallel)",
                         epilog=kinds_epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    enc.add_argument("path", type=SCENES, help=path_help)
    enc.add_argument("out", type=OutputFolder(), help="output folder (resumes if it already holds some of the files)")
    _common(enc)
    enc.add_argument("--synthetic", type=Integer(1, MAX_SYNTHETIC), default=100, metavar="N",
                     help="with PATH synthetic: N scenes")
    enc.add_argument("--seed", type=SEED, default=0, help="with PATH synthetic: the seed")
    enc.add_argument("--workers", type=PROCESSES, default=1, help="worker processes (default 1)")
    enc.add_argument("--shard", type=Text("I/N", r"[0-9]+/[0-9]+", "0/1"), metavar="I/N",
                     help="only every N-th item, from the I-th (0-based)")
    enc.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                     help="float dtype of the written arrays (default float32)")
    enc.add_argument("--compress", action="store_true", help="zip-compress the cache files")
    enc.add_argument("--strict", action="store_true", help="stop at the first bad item")
    enc.add_argument("--no-progress", action="store_true", help="no progress bar")
    enc.set_defaults(func=_encode)


__all__ = ["register"]

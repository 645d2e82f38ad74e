"""What the invariant tests apply to, enumerated, not listed: a new command, argument or file
format is covered without a new test.

    commands()                 every `mmtp` command, walked from `mmtp.cli.build_parser()`, with its
                               arguments and their declared kinds (`mmtp.spec.flags`)
    FORMATS                    every file format the commands' arguments read (the formats their
                               kinds name): how to make a valid one, how to read it, and whether the
                               project wrote it (then what is read must be what was written)
    Samples                    one valid file or folder of each format, made once per session
    invocation(command, ...)   a valid, cheap command line for a command, built from its arguments'
                               kinds; RECIPES adds what only the command knows (small sizes), and
                               says which commands are too slow for the default run
    same(a, b)                 equality of what two reads returned (arrays, tensors, dicts, lists)
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mmtp.cli import build_parser
from mmtp.spec import Config, init_weights, save_weights, small_config
from mmtp.spec.flags import (ConfigArg, InputFile, InputFolder, InputPath, Integer, NameList, NewFolder,
                             OutputFile, OutputFolder, Real, Text, kind_of)

CONFIG = small_config()


# ---- commands and their arguments, from the parser ---------------------------------------------------------

@dataclass(frozen=True)
class Argument:
    action: argparse.Action
    kind: Any  # a mmtp.spec.flags.Kind, a tuple of choices, or None (a switch)

    @property
    def flag(self) -> str | None:
        """The option string (the longest), None for a positional."""
        return max(self.action.option_strings, key=len) if self.action.option_strings else None

    @property
    def name(self) -> str:
        return self.flag or self.action.dest

    @property
    def required(self) -> bool:
        return self.flag is None or bool(self.action.required)

    def __repr__(self) -> str:
        return f"Argument({self.name}: {self.kind!r})"

    def _repr_pretty_(self, printer, cycle) -> None:  # how hypothesis prints a drawn one
        printer.text(repr(self))


@dataclass(frozen=True)
class Command:
    words: tuple[str, ...]  # ("scenes", "encode")
    parser: argparse.ArgumentParser
    arguments: tuple[Argument, ...]

    @property
    def name(self) -> str:
        return " ".join(self.words)

    def of_kind(self, *types) -> list[Argument]:
        return [a for a in self.arguments if isinstance(a.kind, types)]

    @property
    def outputs(self) -> list[Argument]:
        return self.of_kind(OutputFile, OutputFolder)

    def __repr__(self) -> str:
        return f"Command(mmtp {self.name})"

    def _repr_pretty_(self, printer, cycle) -> None:
        printer.text(repr(self))


def _walk(parser: argparse.ArgumentParser, words: tuple[str, ...]):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if subs and words:
        for name, sub in subs[0].choices.items():
            yield from _walk(sub, words + (name,))
        return
    if subs:
        for name, sub in subs[0].choices.items():
            yield from _walk(sub, (name,))
        return
    arguments = tuple(Argument(a, kind_of(a)) for a in parser._actions
                      if not isinstance(a, argparse._HelpAction))
    yield Command(words, parser, arguments)


@functools.lru_cache(maxsize=None)
def commands() -> tuple[Command, ...]:
    """Every leaf command of `mmtp` (those with subcommands are walked into)."""
    return tuple(_walk(build_parser(), ()))


def command(name: str) -> Command:
    return next(c for c in commands() if c.name == name)


# ---- file formats ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Format:
    """A format an argument reads. `make(folder) -> path` writes a valid one; `read(path)` reads it
    as the project does; `written` says the project writes it (so what is read back must be exactly
    what was written: damage is refused or reads back unchanged); `folder` whether it is a folder."""

    name: str
    make: Callable[["Samples", Path], Path]
    read: Callable[[Path], Any]
    written: bool
    folder: bool = False
    doc: str = ""


def _read_weights(path):
    from mmtp.spec import load_weights

    weights, config = load_weights(path)
    return weights, config.to_dict()


def _read_checkpoint(path):
    from mmtp.torch_impl.training.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path)
    return ({k: v.numpy() for k, v in ckpt.model.items()}, ckpt.config.to_dict(), ckpt.settings, ckpt.epoch,
            ckpt.step, ckpt.optimizer, ckpt.sampler, ckpt.running, ckpt.best_min_fde, ckpt.encoding)


def _read_cache_file(path):
    from mmtp.scenes.cache import load_cache_file

    return load_cache_file(path)


def _read_cache_folder(path):
    from mmtp.scenes.dataset import EncodedDataset

    data = EncodedDataset(path)
    return [data[i] for i in range(len(data))]


def _read_consolidated(path):
    from mmtp.scenes.consolidated import ConsolidatedDataset

    data = ConsolidatedDataset(path)
    return [data[i] for i in range(len(data))], data.layout


def _read_vector_set(path):
    from mmtp.conformance.vectors.format import read_case_arrays, read_manifest, safe_path, verify_files
    from mmtp.spec import load_weights

    manifest = read_manifest(path)
    verify_files(path, manifest)
    weights = {g: load_weights(safe_path(path, e["npz"]))[0] for g, e in manifest["weights"].items()}
    return manifest, weights, {c["name"]: read_case_arrays(path, c) for c in manifest["cases"]}


def _read_config(path):
    return Config.from_file(path).to_dict()


def _read_settings(path):
    from mmtp.torch_impl.training.settings import TrainSettings

    return TrainSettings.from_file(path).to_dict()


def _read_metrics(path):
    from mmtp.torch_impl.training.metrics_log import read_metrics

    return read_metrics(path)


def _read_id_list(path):
    from mmtp.conformance.runner import read_id_list

    return read_id_list(path)


def _read_scene(path):
    from mmtp.scenes.sources import discover, load_item

    scenes = [load_item(item, CONFIG) for item in discover(path)]
    return [(s.tracks.ids, s.tracks.types, s.tracks.states, s.tracks.present, len(s.lane_map)) for s in scenes]


def _make_weights(samples, folder):
    path = folder / "weights.npz"
    save_weights(path, init_weights(CONFIG, seed=0), CONFIG)
    return path


def _make_checkpoint(samples, folder):
    import torch

    from mmtp.torch_impl.training.settings import TrainSettings
    from mmtp.torch_impl.training.state import TrainState

    settings = TrainSettings(epochs=1, batch_size=4).resolve(CONFIG)
    state = TrainState.fresh(CONFIG, settings, [], torch.device("cpu"), torch.float32)
    return state.save(folder / "checkpoint.pt")


def _make_cache_folder(samples, folder):
    from mmtp.scenes.encoding import EncodingOptions
    from mmtp.scenes.pipeline import encode_dataset
    from mmtp.scenes.sources import synthetic_items

    out = folder / "caches"
    encode_dataset(synthetic_items(3, seed=1), out, CONFIG, EncodingOptions(targets="all", max_samples_per_scene=3),
                   progress=False)
    return out


def _make_cache_file(samples, folder):
    return sorted(samples.path("cache folder").glob("*.npz"))[0]


def _make_consolidated(samples, folder):
    from mmtp.scenes.consolidated import consolidate

    return consolidate([samples.path("cache folder")], folder / "consolidated")


def _make_vector_set(samples, folder):
    from mmtp.conformance.vectors.export import export_vectors

    export_vectors(folder / "vectors", CONFIG, seed=0)
    return folder / "vectors"


def _make_config(samples, folder):
    path = folder / "config.json"
    path.write_text(CONFIG.to_json())
    return path


def _make_settings(samples, folder):
    path = folder / "settings.json"
    path.write_text('{"epochs": 1, "batch_size": 4}')
    return path


def _make_metrics(samples, folder):
    from mmtp.torch_impl.training.metrics_log import append_line

    path = folder / "metrics.jsonl"
    for epoch in range(2):
        append_line(path, {"epoch": epoch, "step": epoch + 1, "lr": 1e-3, "loss": 2.0 - epoch, "score_loss": 1.0,
                           "trajectory_loss": 1.0 - epoch / 2, "train_minFDE_all_modes": 3.0, "best_epoch": epoch})
    return path


def _make_id_list(samples, folder):
    path = folder / "ids.txt"
    path.write_text("# a skip list\ndeterminism.forward\n")
    return path


def _make_scene(samples, folder):
    from mmtp.scenes.synthetic import generate_scene
    from mmtp.scenes.writers import write_av2_scenario

    scene = generate_scene(3, CONFIG.history_steps + CONFIG.future_steps, CONFIG.history_steps)
    return write_av2_scenario(scene, folder / "scene", scenario_id="s3")


def _make_argoverse2(samples, folder):
    return samples.path("scene").parent


FORMATS: dict[str, Format] = {f.name: f for f in [
    Format("weights", _make_weights, _read_weights, True, doc="canonical weights (.npz)"),
    Format("checkpoint", _make_checkpoint, _read_checkpoint, True, doc="a training checkpoint (torch zip)"),
    Format("cache file", _make_cache_file, _read_cache_file, True, doc="one scene's samples (.npz)"),
    Format("cache folder", _make_cache_folder, _read_cache_folder, True, folder=True,
           doc="cache files, manifest.json, index.json"),
    Format("consolidated folder", _make_consolidated, _read_consolidated, True, folder=True,
           doc="one .npy per array, layout.json with their digests"),
    Format("vector set", _make_vector_set, _read_vector_set, True, folder=True,
           doc="manifest.json (with its own digest), weights, cases"),
    Format("metrics log", _make_metrics, _read_metrics, False,
           doc="metrics.jsonl, a log for people: lines are checked, values are not digested"),
    Format("config", _make_config, _read_config, False, doc="a Config JSON a user writes"),
    Format("settings", _make_settings, _read_settings, False, doc="a TrainSettings JSON a user writes"),
    Format("id list", _make_id_list, _read_id_list, False, doc="check names, one a line"),
    Format("scene", _make_scene, _read_scene, False, folder=True, doc="an Argoverse 2 scenario folder"),
    Format("argoverse2", _make_argoverse2, _read_scene, False, folder=True, doc="a folder of Argoverse 2 data"),
]}


def formats_named_by_arguments() -> set[str]:
    """Every format some argument's kind says it reads."""
    return {f for c in commands() for a in c.arguments if isinstance(a.kind, (InputFile, InputFolder, InputPath))
            for f in a.kind.formats}


class Samples:
    """One valid sample of each format, made on first use into `root` (once per session)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._paths: dict[str, Path] = {}

    def path(self, name: str) -> Path:
        if name not in self._paths:
            folder = self.root / name.replace(" ", "_")
            folder.mkdir(parents=True, exist_ok=True)
            self._paths[name] = Path(FORMATS[name].make(self, folder))
        return self._paths[name]

    def copy(self, name: str, into: Path) -> Path:
        """A private copy of the sample of `name` in `into` (the shared one is never written)."""
        src = self.path(name)
        dst = into / src.name
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True)
        else:
            shutil.copy2(src, dst)
        return dst


# ---- dataset readers -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Reader:
    """A dataset reader (a kind of `mmtp.scenes.sources.KINDS`), as the tests rewrite its files:
    `write(scene, folder) -> item path`; the table file holding the rows (`table(item)`), its time
    column (`time`, advancing by `step` per 10 Hz step, the other times of the file that must move
    with it in `also`), and its type column (`type`, the values it admits in `types`)."""

    kind: str
    write: Callable[[Any, Path], Path]
    table: Callable[[Path], list[Path]]
    time: str
    step: float
    type: str
    types: tuple[str, ...]
    integer_time: bool


def _write_av2(scene, folder):
    from mmtp.scenes.writers import write_av2_scenario

    return write_av2_scenario(scene, folder / "scenario", scenario_id="s")


def _write_log(scene, folder):
    from mmtp.scenes.writers import write_sensor_log

    return write_sensor_log(scene, folder / "log")


def _write_av1(scene, folder):
    from mmtp.scenes.writers import write_argoverse1_csv

    return write_argoverse1_csv(scene, folder / "seq.csv")


READERS: dict[str, Reader] = {r.kind: r for r in [
    Reader("argoverse2", _write_av2, lambda item: [next(item.glob("scenario_*.parquet"))], "timestep", 1, "object_type",
           ("vehicle", "pedestrian", "cyclist", "bus", "motorcyclist"), True),
    Reader("sensor_log", _write_log, lambda item: [item / "annotations.feather", item / "city_SE3_egovehicle.feather"],
           "timestamp_ns", 100_000_000, "category", ("REGULAR_VEHICLE", "PEDESTRIAN", "BICYCLIST", "BUS"), True),
    Reader("argoverse1", _write_av1, lambda item: [item], "TIMESTAMP", 0.1, "OBJECT_TYPE", ("OTHERS", "AV"), False),
]}
"""Every reader of a dataset's files (synthetic scenes are generated, not read)."""


# ---- command lines -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recipe:
    """What a cheap, valid run of a command adds to the arguments its kinds give (`extra`), and
    whether it is too slow for the default test run (`slow`, seconds of CPU or more)."""

    extra: tuple[str, ...] = ()
    slow: bool = False
    inputs: dict[str, str] = field(default_factory=dict)  # argument name -> format, where the kind names several


SMALL = ("--config", "small")
RECIPES: dict[str, Recipe] = {
    "params": Recipe(SMALL),
    "conform": Recipe(("--impl", "reference", "--check", "determinism.forward", "--quiet")),
    "scenes inspect": Recipe(SMALL),
    "scenes encode": Recipe(("--synthetic", "2", "--max-samples-per-scene", "1", "--no-progress") + SMALL),
    "export onnx": Recipe(SMALL, slow=True),
    "vectors export": Recipe(("--real", "0") + SMALL),
    "vectors check": Recipe(("--impl", "reference")),
    "plot": Recipe(("--impl", "reference") + SMALL),
    "demo": Recipe((), slow=True),
    "train": Recipe(("--synthetic", "4", "--epochs", "1", "--batch-size", "4", "--threads", "1", "--no-progress")
                    + SMALL, slow=True),
    "evaluate": Recipe(("--no-progress",), inputs={"model": "checkpoint"}),
    "predict": Recipe(("--any-horizon", "--layout", "multi-agent"), inputs={"model": "checkpoint"}),
    "export-weights": Recipe(()),
    "consolidate": Recipe(()),
    "curves": Recipe(()),
    "bench": Recipe(("--part", "matmul", "--matmul-size", "32", "--repeats", "1", "--slow-repeats", "1",
                     "--in-process", "--quiet") + SMALL),
}


def example_value(argument: Argument, samples: Samples, out: Path, recipe: Recipe) -> str:
    """A valid value of an argument, from its kind: a sample of the format it reads, a path in
    `out` for what it writes, the low end of a number's range, a choice, a kind's example."""
    kind = argument.kind
    if isinstance(kind, ConfigArg):
        return "small"
    if isinstance(kind, (InputFile, InputFolder, InputPath)):
        if kind.example is not None:
            return kind.example
        return str(samples.path(recipe.inputs.get(argument.name, kind.formats[0])))
    if isinstance(kind, OutputFile):
        return str(out / f"out-{argument.action.dest}{kind.suffixes[0]}")
    if isinstance(kind, NewFolder):
        return str(out / f"new-{argument.action.dest}")
    if isinstance(kind, OutputFolder):
        return str(out / f"dir-{argument.action.dest}")
    if isinstance(kind, Integer):
        return str(kind.low if kind.low is not None else 0)
    if isinstance(kind, Real):
        return str(kind.low if kind.low is not None and not kind.open_low else (kind.low or 0) + 0.5)
    if isinstance(kind, NameList):
        return kind.choices[0]
    if isinstance(kind, Text):
        return kind.example
    if isinstance(kind, tuple):
        return str(argument.action.default if argument.action.default in kind else kind[0])
    raise AssertionError(f"{argument.name}: no example for kind {kind!r}")


def invocation(cmd: Command, samples: Samples, out: Path, *, overrides: dict[str, str] | None = None) -> list[str]:
    """A valid command line for `cmd`: its positionals, its required options and every output it
    can write (so that everything lands in `out`), values from `example_value` unless `overrides`
    ({argument name: value}) or the command's recipe gives them."""
    recipe = RECIPES[cmd.name]
    overrides = dict(overrides or {})
    given = set(recipe.extra)
    argv = list(cmd.words)
    options: list[str] = []
    for argument in cmd.arguments:
        if argument.kind is None or argument.flag in given:
            continue
        wanted = argument.required or isinstance(argument.kind, (OutputFile, OutputFolder)) or \
            argument.name in overrides
        if not wanted:
            continue
        value = overrides.pop(argument.name) if argument.name in overrides else \
            example_value(argument, samples, out, recipe)
        if argument.flag is None:
            argv.append(value)
        else:
            options += [argument.flag, value]
    for flag, value in overrides.items():
        options += [flag, value]
    return argv + options + list(recipe.extra)


def fast_commands() -> list[Command]:
    return [c for c in commands() if not RECIPES[c.name].slow]


# ---- comparing what was read ---------------------------------------------------------------------------------

def same(a: Any, b: Any) -> bool:
    """Whether two reads returned the same thing (NaN equal to NaN, arrays by value and dtype)."""
    try:
        import torch

        if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
            return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.dtype == b.dtype and \
                a.shape == b.shape and bool(torch.equal(a, b) or torch.allclose(a, b, equal_nan=True, rtol=0, atol=0))
    except ImportError:  # pragma: no cover
        pass
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype != b.dtype or a.shape != b.shape:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return type(a) is type(b) and a == b


def names_one_of(message: str, things) -> bool:
    """Whether an error message names one of `things` (paths, flags, values)."""
    return any(str(t) and str(t) in message for t in things)


def argv_paths(argv: list[str]) -> list[str]:
    """The values of a command line that are paths (for "the message names the file")."""
    return [a for a in argv if os.sep in a or os.path.exists(a)]


__all__ = ["Argument", "CONFIG", "Command", "FORMATS", "Format", "READERS", "RECIPES", "Reader", "Recipe", "Samples",
           "argv_paths",
           "command", "commands", "example_value", "fast_commands", "formats_named_by_arguments", "invocation",
           "names_one_of", "same"]

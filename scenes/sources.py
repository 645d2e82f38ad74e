"""What a path holds, and how to load each item: one scenario, log, CSV, or synthetic scene.

    detect(path)    "argoverse2" for a scenario folder (scenario_*.parquet inside) or its parquet,
                    "sensor_log" for a folder with annotations.feather, "argoverse1" for a .csv,
                    "synthetic" for "synthetic" / "synthetic:SEED"; None otherwise
    discover(path)  the items under a folder, streamed in sorted order (a folder that is an item
                    is not searched further), so a 200,000-scenario split is never listed whole
    load_item(item) the item as a Scene

Each item has a `key`, `<kind>-<name>`, that names its cache file (`<key>.npz`).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmtp.spec import Config

from .scene import Scene

KINDS = ("argoverse2", "sensor_log", "argoverse1", "synthetic")


@dataclass(frozen=True)
class SourceItem:
    kind: str
    path: str

    @property
    def name(self) -> str:
        if self.kind == "synthetic":
            return self.path.split(":", 1)[1]
        p = Path(self.path)
        if self.kind == "argoverse2" and p.is_file():
            return p.stem.removeprefix("scenario_")
        return p.stem if p.is_file() else p.name

    @property
    def key(self) -> str:
        return f"{self.kind}-{self.name}"


def detect(path: str | Path) -> str | None:
    text = str(path)
    if text == "synthetic" or text.startswith("synthetic:"):
        return "synthetic"
    p = Path(path)
    if p.is_file():
        if p.suffix == ".parquet" and p.name.startswith("scenario_"):
            return "argoverse2"
        if p.suffix.lower() == ".csv":
            return "argoverse1"
        return None
    if p.is_dir():
        if (p / "annotations.feather").is_file():
            return "sensor_log"
        if any(p.glob("scenario_*.parquet")):
            return "argoverse2"
    return None


def _is_dir(entry: os.DirEntry) -> bool:
    """False for a broken link or a link loop (ELOOP), which DirEntry.is_dir raises."""
    try:
        return entry.is_dir()
    except OSError:
        return False


def _identity(folder: Path) -> tuple[int, int] | None:
    try:
        st = folder.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def discover(path: str | Path) -> Iterator[SourceItem]:
    """Every item at or under `path`, depth first in sorted order, streamed. Each folder is
    walked once, however many symbolic links lead to it (a link to a parent ends no loop)."""
    kind = detect(path)
    if kind == "synthetic":
        yield SourceItem(kind, "synthetic:0" if str(path) == "synthetic" else str(path))
        return
    if kind is not None:
        yield SourceItem(kind, str(path))
        return
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder")
    if not p.is_dir():
        raise ValueError(f"{p}: not a scenario, sensor log, Argoverse 1 CSV, or folder of them")
    stack = [p]
    seen = {_identity(p)}  # folders already walked: a symlink back up the tree is walked once
    while stack:
        folder = stack.pop()
        try:
            with os.scandir(folder) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as exc:  # no permission, removed meanwhile, ...
            raise ValueError(f"{folder}: cannot list this folder ({exc.strerror or exc})") from None
        subfolders = []
        for entry in entries:
            if _is_dir(entry):
                kind = detect(entry.path)
                if kind is not None:
                    yield SourceItem(kind, entry.path)
                elif entry.name != "map":
                    identity = _identity(Path(entry.path))
                    if identity is not None and identity not in seen:
                        seen.add(identity)
                        subfolders.append(Path(entry.path))
            elif entry.name.lower().endswith(".csv"):
                yield SourceItem("argoverse1", entry.path)
        stack.extend(reversed(subfolders))


def synthetic_items(num_scenes: int, seed: int = 0) -> list[SourceItem]:
    """The scenes `synthetic_samples(config, n, seed)` draws from, as items."""
    from .synthetic import scene_seed

    if num_scenes < 0:
        raise ValueError(f"synthetic_items: expected num_scenes >= 0, got {num_scenes}")
    return [SourceItem("synthetic", f"synthetic:{scene_seed(seed, k)}") for k in range(num_scenes)]


def select(items, *, limit: int | None = None, shard: tuple[int, int] | None = None) -> Iterator[SourceItem]:
    """Items of shard (i, n) (every n-th, from the i-th), then at most `limit` of them."""
    if limit is not None and (not isinstance(limit, int) or limit < 0):
        raise ValueError(f"limit (--limit): expected None or an int >= 0, got {limit!r}")
    if shard is not None:
        i, n = shard
        if not (isinstance(n, int) and n >= 1 and 0 <= i < n):
            raise ValueError(f"shard: expected i/n with 0 <= i < n, got {i}/{n}")
    count = 0
    for k, item in enumerate(items):
        if shard is not None and k % shard[1] != shard[0]:
            continue
        if limit is not None and count >= limit:
            return
        count += 1
        yield item


def parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard: expected I/N (for example 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard: expected 0 <= I < N, got {text!r}")
    return i, n


_MAP_FACTORIES: dict[str, Any] = {}


def _map_factory(spec: str):
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"--av1-map: expected module:factory, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module), attr, None)
    except Exception as exc:  # noqa: BLE001 -- whatever importing the user's module raises
        raise ValueError(f"--av1-map {spec}: cannot import {module!r} ({type(exc).__name__}: {exc})") from None
    if not callable(factory):
        raise ValueError(f"--av1-map: {spec} is not a callable")
    return factory


def check_map_factory(spec: str | None) -> None:
    """A run-level check, made once before any item: `module:factory` names an importable
    callable (it is called in each worker, and what it raises there is that item's failure)."""
    if spec is not None:
        _map_factory(spec)


def resolve_map_factory(spec: str | None):
    """`module:factory` -> factory(): a zero-argument callable that returns the Argoverse 1 map
    (a LaneMap, or a city -> LaneMap callable such as `Argoverse1Map(ArgoverseMap())`).
    Called once per process and cached, so each worker loads the map once."""
    if spec is None:
        return None
    if spec not in _MAP_FACTORIES:
        factory = _map_factory(spec)
        try:
            _MAP_FACTORIES[spec] = factory()
        except Exception as exc:  # noqa: BLE001 -- whatever the user's factory raises
            raise ValueError(f"--av1-map {spec}: the factory raised {type(exc).__name__}: {exc}") from None
    return _MAP_FACTORIES[spec]


def load_item(item: SourceItem, config: Config | None = None, *, av1_map: Any = None, allow_empty_map: bool = False,
              on_bad_lane: str = "error") -> Scene:
    """Load one item as a Scene. Synthetic scenes are sized for `config` (T_h + T_f steps)."""
    if item.kind == "argoverse2":
        from .argoverse2 import load_scenario

        return load_scenario(item.path, on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)
    if item.kind == "sensor_log":
        from .sensor_logs import load_sensor_log

        return load_sensor_log(item.path, on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)
    if item.kind == "argoverse1":
        from .argoverse1 import load_argoverse1

        lane_map = resolve_map_factory(av1_map) if isinstance(av1_map, str) else av1_map
        return load_argoverse1(item.path, lane_map, allow_empty_map=allow_empty_map, on_bad_lane=on_bad_lane)
    if item.kind == "synthetic":
        from .synthetic import generate_scene

        config = config or Config()
        try:
            seed = int(item.name)
        except ValueError:
            raise ValueError(f"{item.path}: expected synthetic:SEED with an integer seed") from None
        try:
            return generate_scene(seed, config.history_steps + config.future_steps, config.history_steps)
        except ValueError as exc:
            raise ValueError(f"{item.path}: {exc}") from None
    raise ValueError(f"unknown source kind {item.kind!r}; expected one of {KINDS}")


__all__ = ["KINDS", "SourceItem", "check_map_factory", "detect", "discover", "load_item", "parse_shard",
           "resolve_map_factory", "select", "synthetic_items"]

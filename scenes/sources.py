"""What a path holds, and how to load each item: the one table of dataset readers.

    READERS         the readers (`reader.Reader`), in detection order: the first whose items
                    include a path names its kind. Built in: synthetic (`synthetic[:SEED]`),
                    sensor_log (a folder with annotations.feather), argoverse2 (a folder with
                    scenario_*.parquet, or that parquet), argoverse1 (a .csv)
    register_reader(reader) adds one at run time (a user's own format, a test)
    detect(path)    the kind of the item `path` is, or None
    discover(path)  the items under a folder, streamed in sorted order (a folder that is an item
                    is not searched further), so a 200,000-scenario split is never listed whole
    load_item(item) the item as a Scene, by its kind's reader

Each item has a `key`, `<kind>-<name>`, that names its cache file (`<key>.npz`). Adding a
reader is its module (defining `READER`) and one line in `READERS` (docs/scenes.md).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmtp.spec import Config

from . import argoverse1, argoverse2, sensor_logs, synthetic
from .reader import Reader, path_name
from .scene import Scene

# Detection order matters where two readers could claim a path: a folder holding both
# annotations.feather and a scenario parquet is a sensor log.
READERS: list[Reader] = [
    synthetic.READER,
    sensor_logs.READER,
    argoverse2.READER,
    argoverse1.READER,
]


def register_reader(reader: Reader, *, before: str | None = None) -> Reader:
    """Add `reader` to the table: last in detection order, or just before the kind `before`
    (a reader that claims some of that kind's paths). Returns it."""
    if not isinstance(reader, Reader):
        raise TypeError(f"register_reader: expected a mmtp.scenes.reader.Reader, got {type(reader).__name__}")
    if _find(reader.kind) is not None:
        raise ValueError(f"register_reader: the kind {reader.kind!r} is already registered; known kinds: {kinds()}")
    at = len(READERS) if before is None else READERS.index(reader_of(before))
    READERS.insert(at, reader)
    return reader


def kinds() -> tuple[str, ...]:
    """The registered kinds, in detection order."""
    return tuple(r.kind for r in READERS)


def __getattr__(name: str) -> Any:
    if name == "KINDS":  # read the table each time: a reader registered later is in it
        return kinds()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _find(kind: str) -> Reader | None:
    return next((r for r in READERS if r.kind == kind), None)


def reader_of(kind: str) -> Reader:
    reader = _find(kind)
    if reader is None:
        raise ValueError(f"unknown source kind {kind!r}; expected one of {kinds()}")
    return reader


def describe_kinds(on_disk: bool = False) -> str:
    """One line naming every kind and what its items look like (`on_disk`: only kinds a
    folder can hold), for errors about paths that are none of them."""
    return "; ".join(r.summary() for r in READERS
                     if not on_disk or r.file_item is not None or r.folder_item is not None)


@dataclass(frozen=True)
class SourceItem:
    kind: str
    path: str

    @property
    def name(self) -> str:
        reader = _find(self.kind)  # an unknown kind still has a key, so that a run records its failure
        return path_name(self.path) if reader is None else reader.name(self.path)

    @property
    def key(self) -> str:
        return f"{self.kind}-{self.name}"


def is_text_item(text: str) -> bool:
    """Whether a text that is no path names an item of some reader (`synthetic:3`)."""
    return any(r.text_item is not None and r.text_item(text) for r in READERS)


def detect(path: str | Path) -> str | None:
    for reader in READERS:
        if reader.detect(path):
            return reader.kind
    return None


def _folder_kind(folder: Path) -> str | None:
    for reader in READERS:
        if reader.folder_item is not None and reader.folder_item(folder):
            return reader.kind
    return None


def _file_kind(name: str) -> str | None:
    for reader in READERS:
        if reader.file_item is not None and reader.file_item(name):
            return reader.kind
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
    if kind is not None:
        yield SourceItem(kind, reader_of(kind).item_path(str(path)))
        return
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder (known kinds: {describe_kinds()})")
    if not p.is_dir():
        raise ValueError(f"{p}: not an item of a known kind, nor a folder of them (known kinds: {describe_kinds()})")
    skip = {name for r in READERS for name in r.skip_folders}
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
                kind = _folder_kind(Path(entry.path))
                if kind is not None:
                    yield SourceItem(kind, entry.path)
                elif entry.name not in skip:
                    identity = _identity(Path(entry.path))
                    if identity is not None and identity not in seen:
                        seen.add(identity)
                        subfolders.append(Path(entry.path))
            else:
                kind = _file_kind(entry.name)
                if kind is not None:
                    yield SourceItem(kind, entry.path)
        stack.extend(reversed(subfolders))


def synthetic_items(num_scenes: int, seed: int = 0) -> list[SourceItem]:
    """The scenes `synthetic_samples(config, n, seed)` draws from, as items."""
    if num_scenes < 0:
        raise ValueError(f"synthetic_items: expected num_scenes >= 0, got {num_scenes}")
    kind = synthetic.READER.kind
    return [SourceItem(kind, f"synthetic:{synthetic.scene_seed(seed, k)}") for k in range(num_scenes)]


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


def check_load_options(*, av1_map: Any = None, allow_empty_map: bool = False, on_bad_lane: str = "error") -> None:
    """The run-level checks of `load_item`'s options, each reader's, made once before any item."""
    for reader in READERS:
        if reader.check_options is not None:
            reader.check_options(av1_map=av1_map, allow_empty_map=allow_empty_map, on_bad_lane=on_bad_lane)


def load_item(item: SourceItem, config: Config | None = None, *, av1_map: Any = None, allow_empty_map: bool = False,
              on_bad_lane: str = "error") -> Scene:
    """Load one item as a Scene, by its kind's reader. `config` sizes generated scenes (T_h + T_f
    steps); `av1_map` is the Argoverse 1 map (a LaneMap, a city -> LaneMap callable, or a
    `module:factory` text, see `argoverse1.resolve_map_factory`). A reader whose `has_future`
    is False gives scenes without a future (`Scene.has_future`)."""
    reader = reader_of(item.kind)
    scene = reader.load(item, config if config is not None else Config(), av1_map=av1_map,
                        allow_empty_map=allow_empty_map, on_bad_lane=on_bad_lane)
    if not reader.has_future:  # the source ends at the present: no sample of it has a future
        scene.has_future = False
    return scene


__all__ = ["KINDS", "READERS", "SourceItem", "check_load_options", "describe_kinds", "detect", "discover",
           "is_text_item", "kinds", "load_item", "parse_shard", "reader_of", "register_reader", "select", "synthetic_items"]

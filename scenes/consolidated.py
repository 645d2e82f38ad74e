"""A split as one memory-mapped array per key: random access at memory speed, at any scale.

    consolidate(cache_dirs, out)        cache folder(s) from `mmtp scenes encode` -> one folder
    ConsolidatedDataset(out)            the same items as `dataset.EncodedDataset`, in the same order

Why: a cache file holds one scenario's samples in an `.npz`, whose members cannot be memory-
mapped, so reading one sample means opening, parsing and inflating its whole file (one np.load
per sample on an Argoverse split of 200k single-sample files; a whole log per sample under
random access over sensor logs). Here every array of the split is one `.npy` file, opened with
`np.load(mmap_mode="r")` (never `allow_pickle`): a sample is a slice of each, read from the
page cache, whatever the order (benchmarks/loader_throughput.py measures both layouts).

Layout of `out/` (built beside it and renamed into place when complete, `mmtp.spec.files.atomic_folder`):

    layout.json          {"format": "mmtp-consolidated", "version": 2, "count": S, "config": {...},
                          "files": [cache file names, in order], "file_sizes": [samples per file],
                          "sources": [cache folders], "manifests": [their manifest.json], "scene_ids": [...],
                          "without_future": number of samples without a future,
                          "digests": {"<name>.npy": {"sha256": ..., "bytes": ...}},
                          "layout_sha256": the sha256 of the rest (`mmtp.spec.files.with_digest`)}
    agents.npy (S, N, T_h, 5), lanes.npy (S, L, W, 3), future.npy (S, T_f, 2)   as stored (float32 or float64)
    agents_mask.npy (S, N), lanes_mask.npy (S, L)                               bool
    lane_attributes.npy (S, L, 3)                                               int8
    origin.npy (S, 2), heading.npy (S,)                                         float64
    current_step.npy (S,)                                                       int64
    has_future.npy (S,)                                                         bool: False where a sample
                                                                                has no future (zeros in future.npy)
    scene_index.npy (S,)                                                        int32 row of scene_ids
    target_ids.npy (S,)                                                         fixed-width unicode

Samples are in the order of `EncodedDataset` over the folders given (file-name order within a
folder, folders in the order given), so file-grouped orders stay valid on it.

Versions: 2 added `has_future.npy` and the digests; a version 1 folder is refused with a
message to consolidate it again (its cache folders are read as they are).

Reading (`ConsolidatedDataset`) holds the folder to what was written before any sample is
served: layout.json against its own digest, every `.npy` against its sha256 in layout.json (a
`.npy` has no checksum of its own), layout.json against the arrays (counts, shapes, dtypes, file sizes, scene indices), and every
value against its domain (`cache.check_values`: finite present coordinates, attributes in
range), a ValueError naming the folder and the array otherwise.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import Config
from mmtp.spec.files import (atomic_folder, check_digest, check_document_digest, read_json, sha256_of, with_digest,
                             write_json)

from .cache import check_values, count_samples, load_cache_file

FORMAT = "mmtp-consolidated"
VERSION = 2
ARRAYS = ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask", "future", "origin", "heading",
          "current_step", "has_future")
EXTRA_ARRAYS = ("scene_index", "target_ids")
LAYOUT_DIGEST = "layout_sha256"


def _cache_files(root: Path) -> list[Path]:
    if not (root / "manifest.json").exists():
        raise ValueError(f"{root}: no manifest.json; expected a cache folder written by `mmtp scenes encode`")
    return sorted(p for p in root.glob("*.npz") if not p.name.startswith("."))


CHECK_ROWS = 4096  # samples checked at a time when a folder is opened


def consolidate(cache_dirs: Sequence[str | os.PathLike], out: str | os.PathLike) -> Path:
    """Write the samples of `cache_dirs` into the consolidated folder `out` (module docstring),
    one cache file in memory at a time. Refuses an existing `out`, caches of different model
    sizes, and empty inputs (ValueError naming them)."""
    roots = [Path(d) for d in cache_dirs]
    out = Path(out)
    if not roots:
        raise ValueError("cache_dirs: expected at least one cache folder")
    if out.exists():
        raise ValueError(f"{out}: already exists; consolidate into a new folder")
    for root in roots:
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: no such cache folder")
    manifests = [read_json(r / "manifest.json", "cache manifest") if (r / "manifest.json").exists() else {}
                 for r in roots]
    files = [(root, path) for root in roots for path in _cache_files(root)]
    sizes = [count_samples(path) for _, path in files]
    keep = [(f, n) for f, n in zip(files, sizes) if n > 0]
    total = sum(n for _, n in keep)
    if total == 0:
        raise ValueError(f"{[str(r) for r in roots]}: hold no samples")
    first, _ = load_cache_file(keep[0][0][1])
    sizes_of = {"history_steps": first["agents"].shape[2], "num_agents": first["agents"].shape[1],
                "num_lanes": first["lanes"].shape[1], "waypoints_per_lane": first["lanes"].shape[2],
                "future_steps": first["future"].shape[1]}
    with atomic_folder(out, what="consolidated folder") as tmp:
        arrays = {k: np.lib.format.open_memmap(tmp / f"{k}.npy", mode="w+", dtype=first[k].dtype,
                                               shape=(total,) + first[k].shape[1:]) for k in ARRAYS}
        scene_ids: list[str] = []
        scene_index = np.zeros(total, dtype=np.int32)
        targets: list[str] = []
        row = 0
        for (root, path), n in keep:
            data, meta = load_cache_file(path)
            if data["current_step"].shape[0] != n:
                raise ValueError(f"{path}: holds {data['current_step'].shape[0]} samples, {n} when counted; it "
                                 f"changed while being consolidated")
            for k in ARRAYS:
                if data[k].shape[1:] != arrays[k].shape[1:] or data[k].dtype != arrays[k].dtype:
                    raise ValueError(f"{path}: array {k!r} of shape {data[k].shape[1:]} {data[k].dtype}, the "
                                     f"others' {arrays[k].shape[1:]} {arrays[k].dtype}; consolidate caches "
                                     f"encoded with the same sizes and dtype")
                arrays[k][row:row + n] = data[k]
            scene_index[row:row + n] = len(scene_ids)
            scene_ids.append(str(meta.get("scene_id", "")))
            targets.extend(str(data["track_ids"][j]) for j in data["agent_index"][:, 0])
            row += n
        for a in arrays.values():
            a.flush()
        del arrays
        np.save(tmp / "scene_index.npy", scene_index)
        np.save(tmp / "target_ids.npy", np.array(targets, dtype=np.str_))
        without = int(total - np.count_nonzero(np.load(tmp / "has_future.npy", mmap_mode="r")))
        digests = {f"{k}.npy": {"sha256": sha256_of(tmp / f"{k}.npy"), "bytes": (tmp / f"{k}.npy").stat().st_size}
                   for k in ARRAYS + EXTRA_ARRAYS}
        layout = {"format": FORMAT, "version": VERSION, "count": total, "sizes": sizes_of, "without_future": without,
                  "config": manifests[0].get("config", {}),
                  "files": [f"{root.name}/{path.name}" for (root, path), _ in keep], "file_sizes": [n for _, n in keep],
                  "sources": [str(r) for r in roots], "manifests": manifests, "scene_ids": scene_ids,
                  "digests": digests}
        write_json(tmp / "layout.json", with_digest(layout, LAYOUT_DIGEST), indent=None, sort_keys=True, clean=False)
    return out


def is_consolidated(path: str | os.PathLike) -> bool:
    return (Path(path) / "layout.json").is_file()


class ConsolidatedDataset:
    """The samples of a consolidated folder, memory-mapped (a map-style dataset: `len`, `[i]`).
    Items are `EncodedDataset`'s: the model's arrays, origin, heading, current_step, has_future,
    scene_id, target_id; lane_attributes as int64."""

    def __init__(self, root: str | os.PathLike, *, config: Config | None = None, verify: bool = True) -> None:
        """`verify`: hold the folder to what was written (the module docstring) before serving a
        sample; it reads the whole folder once (about a second per GB). Without it only the
        layout's cross-checks are made (for a folder verified already, in another process)."""
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such consolidated folder")
        where = f"consolidated folder {str(self.root)!r}"
        layout = read_json(self.root / "layout.json", "consolidated layout")
        if layout.get("format") != FORMAT:
            raise ValueError(f"{where}: layout.json is not {FORMAT} (format {layout.get('format')!r})")
        if layout.get("version") != VERSION:
            raise ValueError(f"{where}: layout.json is version {layout.get('version')!r}, expected {VERSION}"
                             + (" (written by an older mmtp, before has_future.npy and the digests: consolidate its "
                                "cache folders again)" if layout.get("version") == 1 else ""))
        if verify:
            check_document_digest(layout, LAYOUT_DIGEST, f"{where}: layout.json")
        self.layout = layout
        self.count = _layout_count(layout, where)
        if config is not None:
            want = {"history_steps": config.history_steps, "num_agents": config.num_agents,
                    "num_lanes": config.num_lanes, "waypoints_per_lane": config.waypoints_per_lane,
                    "future_steps": config.future_steps}
            diff = {k: (layout["sizes"].get(k), v) for k, v in want.items() if layout["sizes"].get(k) != v}
            if diff:
                raise ValueError(f"{self.root}: consolidated with sizes that differ from the config (data, config): "
                                 f"{diff}")
        digests = layout.get("digests")
        if verify and not isinstance(digests, dict):
            raise ValueError(f"{where}: layout.json records no digests of its arrays (written by an older mmtp: "
                             f"consolidate again)")
        self.arrays = {}
        for k in ARRAYS + EXTRA_ARRAYS:
            path = self.root / f"{k}.npy"
            if verify:
                entry = digests.get(f"{k}.npy")
                if not isinstance(entry, dict):
                    raise ValueError(f"{where}: layout.json records no digest of {k}.npy")
                check_digest(path, entry.get("sha256"), f"{where}: array", entry.get("bytes"))
            try:
                a = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{where}: {k}.npy is missing or damaged ({exc})") from None
            if a.shape[:1] != (self.count,):
                raise ValueError(f"{where}: {k}.npy holds {a.shape[:1]} rows, layout.json says {self.count}")
            self.arrays[k] = a
        self.scene_ids = list(layout["scene_ids"])
        self.file_sizes = np.asarray(layout["file_sizes"], dtype=np.int64)
        index = self.arrays["scene_index"]
        if self.count and (int(index.min()) < 0 or int(index.max()) >= len(self.scene_ids)):
            raise ValueError(f"{where}: scene_index.npy points outside the {len(self.scene_ids)} scene ids of "
                             f"layout.json")
        if self.arrays["target_ids"].dtype.kind != "U":
            raise ValueError(f"{where}: target_ids.npy is not an array of strings")
        if verify:
            meta = {"config": layout["config"]} if layout.get("config") else {}
            for start in range(0, self.count, CHECK_ROWS):  # the values, a slice at a time
                rows = {k: np.asarray(self.arrays[k][start:start + CHECK_ROWS]) for k in ARRAYS}
                check_values(rows, meta, f"{where}: samples {start} .. {start + len(rows['current_step']) - 1}")

    def __len__(self) -> int:
        return self.count

    def without_future(self) -> int:
        """The number of samples without a future (a test split's)."""
        return int(self.count - np.count_nonzero(self.arrays["has_future"]))

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not -self.count <= index < self.count:
            raise IndexError(f"ConsolidatedDataset: index {index} out of range for {self.count} samples")
        index %= self.count
        item = {k: np.array(self.arrays[k][index]) for k in ARRAYS}
        item["lane_attributes"] = item["lane_attributes"].astype(np.int64)
        item["scene_id"] = self.scene_ids[int(self.arrays["scene_index"][index])]
        item["target_id"] = str(self.arrays["target_ids"][index])
        return item


def _layout_count(layout: dict, where: str) -> int:
    """layout.json's sample count, held to its own lists (files, their sizes, scene ids)."""
    count, files, sizes = layout.get("count"), layout.get("files"), layout.get("file_sizes")
    scene_ids, shape = layout.get("scene_ids"), layout.get("sizes")
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise ValueError(f"{where}: layout.json's count is {count!r}; expected an int >= 0")
    if not (isinstance(files, list) and isinstance(sizes, list) and isinstance(scene_ids, list)
            and isinstance(shape, dict)):
        raise ValueError(f"{where}: layout.json lacks its files, file_sizes, scene_ids or sizes")
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes):
        raise ValueError(f"{where}: layout.json's file_sizes are not all ints >= 1")
    if len(files) != len(sizes) or sum(sizes) != count:
        raise ValueError(f"{where}: layout.json lists {len(files)} files of {sum(sizes)} samples in all "
                         f"({len(sizes)} sizes), and a count of {count}")
    if len(scene_ids) != len(files):
        raise ValueError(f"{where}: layout.json lists {len(scene_ids)} scene ids for {len(files)} files")
    return count


__all__ = ["ARRAYS", "ConsolidatedDataset", "EXTRA_ARRAYS", "FORMAT", "LAYOUT_DIGEST", "VERSION", "consolidate", "is_consolidated"]

"""A split as one memory-mapped array per key: random access at memory speed, at any scale.

    consolidate(cache_dirs, out)        cache folder(s) from `mmtp scenes encode` -> one folder
    ConsolidatedDataset(out)            the same items as `dataset.EncodedDataset`, in the same order

Why: a cache file holds one scenario's samples in an `.npz`, whose members cannot be memory-
mapped, so reading one sample means opening, parsing and inflating its whole file (one np.load
per sample on an Argoverse split of 200k single-sample files; a whole log per sample under
random access over sensor logs). Here every array of the split is one `.npy` file, opened with
`np.load(mmap_mode="r")` (never `allow_pickle`): a sample is a slice of each, read from the
page cache, whatever the order (benchmarks/loader_throughput.py measures both layouts).

Layout of `out/` (written into `.out.tmp-<pid>` beside it, then renamed into place):

    layout.json          {"format": "mmtp-consolidated", "version": 2, "count": S, "config": {...},
                          "files": [cache file names, in order], "file_sizes": [samples per file],
                          "sources": [cache folders], "manifests": [their manifest.json], "scene_ids": [...],
                          "without_future": number of samples without a future}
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

Versions: 2 added `has_future.npy`; a version 1 folder (every sample with a future) is still read.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import Config

from .cache import count_samples, load_cache_file

FORMAT = "mmtp-consolidated"
VERSION = 2
READABLE_VERSIONS = (1, 2)  # 1: before has_future.npy (every sample had a future)
ARRAYS = ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask", "future", "origin", "heading",
          "current_step", "has_future")


def _cache_files(root: Path) -> list[Path]:
    if not (root / "manifest.json").exists():
        raise ValueError(f"{root}: no manifest.json; expected a cache folder written by `mmtp scenes encode`")
    return sorted(p for p in root.glob("*.npz") if not p.name.startswith("."))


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
    manifests = [json.loads((r / "manifest.json").read_text()) if (r / "manifest.json").exists() else {} for r in roots]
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
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        arrays = {k: np.lib.format.open_memmap(tmp / f"{k}.npy", mode="w+", dtype=first[k].dtype,
                                               shape=(total,) + first[k].shape[1:]) for k in ARRAYS}
        scene_ids: list[str] = []
        scene_index = np.zeros(total, dtype=np.int32)
        targets: list[str] = []
        row = 0
        for (root, path), n in keep:
            data, meta = load_cache_file(path)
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
        layout = {"format": FORMAT, "version": VERSION, "count": total, "sizes": sizes_of, "without_future": without,
                  "config": manifests[0].get("config", {}),
                  "files": [f"{root.name}/{path.name}" for (root, path), _ in keep], "file_sizes": [n for _, n in keep],
                  "sources": [str(r) for r in roots], "manifests": manifests, "scene_ids": scene_ids}
        (tmp / "layout.json").write_text(json.dumps(layout, sort_keys=True))
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def is_consolidated(path: str | os.PathLike) -> bool:
    return (Path(path) / "layout.json").is_file()


class ConsolidatedDataset:
    """The samples of a consolidated folder, memory-mapped (a map-style dataset: `len`, `[i]`).
    Items are `EncodedDataset`'s: the model's arrays, origin, heading, current_step, has_future,
    scene_id, target_id; lane_attributes as int64."""

    def __init__(self, root: str | os.PathLike, *, config: Config | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such consolidated folder")
        try:
            layout = json.loads((self.root / "layout.json").read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{self.root}: no readable layout.json ({exc})") from None
        version = layout.get("version") if isinstance(layout, dict) else None
        if (not isinstance(layout, dict) or layout.get("format") != FORMAT or version not in READABLE_VERSIONS
                or isinstance(version, bool)):
            raise ValueError(f"{self.root}: layout.json is not {FORMAT} of a version in {READABLE_VERSIONS}")
        self.layout = layout
        self.count = int(layout["count"])
        if config is not None:
            want = {"history_steps": config.history_steps, "num_agents": config.num_agents,
                    "num_lanes": config.num_lanes, "waypoints_per_lane": config.waypoints_per_lane,
                    "future_steps": config.future_steps}
            diff = {k: (layout["sizes"].get(k), v) for k, v in want.items() if layout["sizes"].get(k) != v}
            if diff:
                raise ValueError(f"{self.root}: consolidated with sizes that differ from the config (data, config): "
                                 f"{diff}")
        self.arrays = {}
        for k in ARRAYS + ("scene_index", "target_ids"):
            if k == "has_future" and version == 1:
                self.arrays[k] = np.ones(self.count, dtype=bool)  # version 1: every sample had a future
                continue
            try:
                a = np.load(self.root / f"{k}.npy", mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{self.root}: {k}.npy is missing or damaged ({exc})") from None
            if a.shape[:1] != (self.count,):
                raise ValueError(f"{self.root}: {k}.npy holds {a.shape[:1]} rows, layout.json says {self.count}")
            self.arrays[k] = a
        self.scene_ids = list(layout["scene_ids"])
        self.file_sizes = np.asarray(layout["file_sizes"], dtype=np.int64)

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


__all__ = ["ARRAYS", "ConsolidatedDataset", "FORMAT", "READABLE_VERSIONS", "VERSION", "consolidate",
           "is_consolidated"]

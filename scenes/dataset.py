"""torch Datasets and the collate function over encoded samples. (The one module importing torch.)

    EncodedDataset(out_dir)        the samples of a cache folder (`cache.encode_dataset`)
    SampleDataset(samples)         an in-memory list of `Sample`s (the synthetic default)
    collate(items)                 a list of __getitem__ dicts -> a batch of tensors
    FileGroupedSampler(dataset)    shuffles files, then samples within each file

Each item is a dict of numpy arrays in the model's format (mmtp.spec.batch) plus provenance:
agents (N, T_h, 5), agents_mask (N,), lanes (L, W, 3), lane_attributes (L, 3) int64,
lanes_mask (L,), future (T_f, 2), origin (2,), heading (), current_step (), has_future (), and
the strings scene_id, target_id. `collate` stacks them with a leading B: floats become float32
tensors (or `dtype`), masks and has_future bool, attributes and steps int64; strings stay lists.

A sample without a future (a test split's) has `has_future` False and a future of zeros, which
is no ground truth: `without_future()` counts them, and evaluation refuses them
(`mmtp.torch_impl.training.evaluate.require_futures`).

A cache file holds all of one scenario's samples (for a sensor log, thousands), and npz members
cannot be memory-mapped, so `EncodedDataset` keeps the last `cache_files` files it read in
memory. Random access over the whole dataset would reread a file per sample: shuffle with
`FileGroupedSampler` (files in random order, samples in random order within each file), or
pass `in_memory=True` for datasets that fit in RAM.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from mmtp.spec import SAMPLE_KEYS, Config
from mmtp.spec.arguments import exact_integers

from mmtp.spec.files import read_json

from .cache import INDEX, count_samples, count_without_future, index_entries, load_cache_file
from .encoding import Sample

ITEM_ARRAYS = SAMPLE_KEYS + ("origin", "heading", "current_step", "has_future")


def _read_json(path: Path, what: str) -> dict:
    """A JSON object file of the cache folder ({} when absent); damage is a ValueError naming it."""
    return read_json(path, what) if path.exists() else {}


class EncodedDataset(Dataset):
    """The samples of a cache folder, in file-name order then sample order.

    `index.json` (written by `mmtp scenes encode`) saves opening every file to count its
    samples; what it claims is held to the files: a file it lists that is missing is refused
    here, a file it does not list is counted, and each file's count is compared with the file
    when the file is read, so a disagreement is a ValueError naming both, never a sample more
    or less."""

    def __init__(self, root: str | Path, *, config: Config | None = None, in_memory: bool = False,
                 cache_files: int = 2) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such cache folder")
        self.manifest = _read_json(self.root / "manifest.json", "cache manifest")
        if config is not None and self.manifest:
            have = self.manifest.get("config")
            if not isinstance(have, dict):
                raise ValueError(f"{self.root / 'manifest.json'}: has no 'config' object")
            keys = ("history_steps", "future_steps", "max_neighbours", "num_lanes", "waypoints_per_lane")
            diff = {k: (have.get(k), getattr(config, k)) for k in keys if have.get(k) != getattr(config, k)}
            if diff:
                raise ValueError(f"{self.root}: encoded with sizes that differ from the config (cache, config): {diff}")
        self.index_path = self.root / INDEX
        files = sorted(p.name for p in self.root.glob("*.npz") if not p.name.startswith("."))
        where = f"cache index {str(self.index_path)!r}"
        index = index_entries(_read_json(self.index_path, "cache index"), where)
        gone = sorted(set(index) - set(files))
        if gone:
            raise ValueError(f"{where}: lists {len(gone)} cache file(s) the folder does not hold, {gone[:3]}; their "
                             f"samples are lost (encode them again: `mmtp scenes encode` resumes)")
        counts = {name: index[name] if index.get(name) else count_samples(self.root / name) for name in files}
        self.files = [name for name in files if counts[name] > 0]
        self.counts = np.array([counts[name] for name in self.files], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.counts)])
        self.cache_files = max(1, cache_files)
        self._cache: OrderedDict[int, tuple[dict[str, np.ndarray], dict[str, Any]]] = OrderedDict()
        self._without_future: int | None = None
        if in_memory:
            self.cache_files = max(len(self.files), 1)
            for f in range(len(self.files)):
                self._file(f)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def without_future(self) -> int:
        """The number of samples without a future (a test split's), from each file's has_future."""
        if self._without_future is None:
            self._without_future = sum(count_without_future(self.root / name) for name in self.files)
        return self._without_future

    def _file(self, f: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if f in self._cache:
            self._cache.move_to_end(f)
            return self._cache[f]
        loaded = load_cache_file(self.root / self.files[f])
        held = loaded[0]["current_step"].shape[0]
        if held != self.counts[f]:
            raise ValueError(f"cache index {str(self.index_path)!r}: says {self.files[f]} holds {int(self.counts[f])} "
                             f"samples, the file holds {held}; the folder changed after it was indexed (encode it "
                             f"again, or delete index.json to count the files)")
        self._cache[f] = loaded
        while len(self._cache) > self.cache_files:
            self._cache.popitem(last=False)
        return loaded

    def locate(self, index: int) -> tuple[int, int]:
        """(file number, row) of a sample index."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"EncodedDataset: index {index} out of range for {len(self)} samples")
        index %= len(self)
        f = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return f, int(index - self.offsets[f])

    def __getitem__(self, index: int) -> dict[str, Any]:
        f, row = self.locate(int(index))
        arrays, meta = self._file(f)
        item = {k: arrays[k][row] for k in ITEM_ARRAYS}
        item["lane_attributes"] = item["lane_attributes"].astype(np.int64)
        item["scene_id"] = meta.get("scene_id", "")
        item["target_id"] = str(arrays["track_ids"][arrays["agent_index"][row, 0]])
        return item


class SampleDataset(Dataset):
    """An in-memory list of `Sample`s, e.g. `synthetic_samples(config, n, seed)`. A sample
    without a future gets a future of zeros of the others' length (of none when no sample has
    one), and has_future False."""

    def __init__(self, samples: Sequence[Sample]) -> None:
        self.samples = list(samples)
        steps = {len(s.future) for s in self.samples if s.has_future}
        self._no_future = np.zeros((max(steps, default=0), 2))

    def __len__(self) -> int:
        return len(self.samples)

    def without_future(self) -> int:
        return sum(1 for s in self.samples if not s.has_future)

    def __getitem__(self, index: int) -> dict[str, Any]:
        s = self.samples[index]
        item = {k: getattr(s, k) for k in SAMPLE_KEYS}
        if not s.has_future:
            item["future"] = self._no_future
        item.update(origin=np.asarray(s.origin), heading=np.float64(s.heading), current_step=np.int64(s.current_step),
                    has_future=np.bool_(s.has_future), scene_id=s.scene_id, target_id=s.target_id)
        return item


def collate(items: Sequence[dict[str, Any]], dtype: torch.dtype = torch.float32) -> dict[str, Any]:
    """Stack dataset items into a batch of tensors with a leading B."""
    if len(items) == 0:
        raise ValueError("collate: no items")
    batch: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        if isinstance(values[0], str):
            batch[key] = values
            continue
        arrays = [np.asarray(v) for v in values]
        integer = [np.issubdtype(a.dtype, np.integer) for a in arrays]
        if any(integer):  # each cast on its own: stacking int64 with uint64 would give float64
            if not all(integer):
                raise ValueError(f"collate: {key!r} is an integer array in some items and not in others")
            batch[key] = torch.from_numpy(np.stack([exact_integers(f"collate: item {i}: {key!r}", a)
                                                    for i, a in enumerate(arrays)]))
            continue
        array = np.stack(arrays)
        if array.dtype == np.bool_:
            batch[key] = torch.from_numpy(array)
        elif key in ("origin", "heading"):
            batch[key] = torch.from_numpy(array.astype(np.float64))  # city coordinates need float64
        else:
            batch[key] = torch.from_numpy(array).to(dtype)
    return batch


class FileGroupedSampler(Sampler[int]):
    """Visits files in a random order and each file's samples in a random order (seeded per epoch),
    so an epoch reads every cache file once. Call `set_epoch` to reshuffle."""

    def __init__(self, dataset: EncodedDataset, *, shuffle: bool = True, seed: int = 0) -> None:
        self.dataset, self.shuffle, self.seed, self.epoch = dataset, shuffle, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.dataset)

    def __iter__(self):
        rng = np.random.default_rng((self.seed, self.epoch))
        files = rng.permutation(len(self.dataset.files)) if self.shuffle else np.arange(len(self.dataset.files))
        for f in files:
            start, count = int(self.dataset.offsets[f]), int(self.dataset.counts[f])
            rows = rng.permutation(count) if self.shuffle else np.arange(count)
            yield from (start + int(r) for r in rows)


__all__ = ["EncodedDataset", "FileGroupedSampler", "SampleDataset", "collate"]

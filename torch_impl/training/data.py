"""Training data: what `train`, `evaluate_model` and `predict` accept, its sample order, and its batches.

    as_dataset(data, config)        synthetic `Sample`s, a Dataset, a cache folder or several -> TrainingData
    epoch_order(sizes, seed, epoch, shuffle)   the sample order of one epoch (all processes agree on it)
    step_batches(order, batch_size, rank, world)  the indices each process reads at each step
    batch_loader(data, batches, workers, ...)  a DataLoader over those batches (collate: mmtp.scenes.dataset)

Random access: a cache file is one `.npz` whose members cannot be memory-mapped, so the uniform
order (the default) over cache folders whose files hold many samples each (sensor logs) would
read a whole file per sample. `as_dataset(..., random_access=True)` therefore reads such folders
into memory when they take at most `IN_MEMORY_BYTES` on disk, and refuses larger ones, naming
`mmtp consolidate` (one memory-mapped array per key: any order at memory speed) and
`--shuffle files`. Folders of one sample per file (Argoverse scenarios) and consolidated folders
are read in place.

The sampler's state is (seed, epoch, steps done in the epoch): the order is a pure function of
(seed, epoch), so a checkpoint stores those numbers and a resumed run skips the batches already
taken. With `shuffle="files"` the order visits cache files in a random order and each file's
samples in a random order, exactly `mmtp.scenes.dataset.FileGroupedSampler`'s order for one folder
(a test checks this), so an epoch reads each file once.

Distributed: each step takes the next `batch_size` (the global batch) samples of the order; process
`rank` of `world` reads every `world`-th of them from position `rank` (the interleaving of
`torch.utils.data.DistributedSampler`), so the union over processes of a step's batches is the
batch a single process would read, and a DDP run averages the same gradient. A last global batch
that does not split evenly is padded from the start of the order, as DistributedSampler pads, so
every process takes the same number of equal-sized steps (one process never pads). It is written
here rather than wrapping DistributedSampler because it composes the file-grouped order with the
rank split and with mid-epoch resumption, which DistributedSampler does not.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mmtp.scenes.consolidated import ConsolidatedDataset, is_consolidated
from mmtp.scenes.dataset import EncodedDataset, SampleDataset, collate
from mmtp.spec import INPUT_KEYS, Config

from .settings import SHUFFLES

IN_MEMORY_BYTES = 2 * 2**30  # cache folders up to this size on disk are read into memory for a random order


@dataclass
class TrainingData:
    """A dataset with its grouping into files (one group per sample for in-memory data) and the
    encoding settings it was made with (the cache manifests; recorded in checkpoints)."""

    dataset: Dataset
    group_sizes: np.ndarray  # (G,) samples per file, in dataset order
    sources: list[str] = field(default_factory=list)
    encoding: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.dataset)


class _Concat(Dataset):
    """Several EncodedDatasets / ConsolidatedDatasets end to end."""

    def __init__(self, parts: Sequence) -> None:
        self.parts = list(parts)
        self.offsets = np.concatenate([[0], np.cumsum([len(p) for p in self.parts])]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        p = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return self.parts[p][index - int(self.offsets[p])]


def _check_cache_config(root: Path, config: Config) -> dict[str, Any]:
    manifest_path = root / "manifest.json"
    if not manifest_path.exists():
        raise ValueError(f"{root}: no manifest.json; expected a folder written by `mmtp scenes encode`")
    manifest = json.loads(manifest_path.read_text())
    have = manifest.get("config", {})
    keys = ("history_steps", "future_steps", "max_neighbours", "num_lanes", "waypoints_per_lane", "agent_state_dim",
            "waypoint_dim")
    diff = {k: (have.get(k), getattr(config, k)) for k in keys if k in have and have.get(k) != getattr(config, k)}
    if diff:
        raise ValueError(f"{root}: encoded with sizes that differ from the model's config (cache, config): {diff}; "
                         f"encode with --config, or train with a config of these sizes")
    return manifest


def _random_access_in_memory(root: Path, counts: np.ndarray) -> bool:
    """Whether a cache folder must be read into memory for random access (module docstring);
    ValueError when it holds many samples per file and is too large for that."""
    if len(counts) == 0 or counts.sum() <= len(counts):  # one sample per file: a random order reads one file each
        return False
    size = sum(p.stat().st_size for p in root.glob("*.npz"))
    if size > IN_MEMORY_BYTES:
        raise ValueError(f"{root}: {int(counts.sum())} samples in {len(counts)} files ({size / 2**30:.1f} GiB) are "
                         f"too many to hold in memory for a uniform random order; consolidate them first "
                         f"(mmtp consolidate {root} OUT, then train on OUT) or read them file by file "
                         f"(--shuffle files)")
    return True


def as_dataset(data: Any, config: Config, *, in_memory: bool = False, random_access: bool = False) -> TrainingData:
    """`data` as TrainingData: a list of `mmtp.scenes.Sample` (e.g. `synthetic_samples`), a
    `SampleDataset` / `EncodedDataset`, a cache folder (str or Path), or a list of cache folders;
    a folder may also be a consolidated one (`mmtp consolidate`, `mmtp.scenes.consolidated`).
    `random_access`: the data will be read in a random order (module docstring).

    Raises ValueError for an empty dataset, a folder that is not a cache, or a cache encoded
    with other sizes than `config`'s (naming them); FileNotFoundError for a missing folder.
    """
    if isinstance(data, TrainingData):
        return data
    if isinstance(data, (str, os.PathLike)):
        data = [data]
    if isinstance(data, SampleDataset):
        out = TrainingData(data, np.ones(len(data), dtype=np.int64), ["samples"])
    elif isinstance(data, EncodedDataset):
        out = TrainingData(data, data.counts.copy(), [str(data.root)], [data.manifest])
    elif isinstance(data, Sequence) and len(data) > 0 and all(isinstance(d, (str, os.PathLike)) for d in data):
        parts, manifests, sizes = [], [], []
        for d in data:
            root = Path(d)
            if not root.is_dir():
                raise FileNotFoundError(f"{root}: no such cache folder")
            if is_consolidated(root):  # scenes.consolidated: one memory-mapped array per key
                part = ConsolidatedDataset(root, config=config)
                manifests.extend(part.layout.get("manifests", []))
                sizes.append(part.file_sizes)
            else:
                manifests.append(_check_cache_config(root, config))
                part = EncodedDataset(root, config=config)
                if in_memory or (random_access and _random_access_in_memory(root, part.counts)):
                    part = EncodedDataset(root, config=config, in_memory=True)
                sizes.append(part.counts)
            parts.append(part)
        sizes = np.concatenate(sizes).astype(np.int64)
        out = TrainingData(parts[0] if len(parts) == 1 else _Concat(parts), sizes, [str(d) for d in data], manifests)
    elif isinstance(data, Sequence) and len(data) > 0 and hasattr(data[0], "agents"):
        out = TrainingData(SampleDataset(data), np.ones(len(data), dtype=np.int64), ["samples"])
    else:
        raise ValueError(f"data: expected Samples, a SampleDataset/EncodedDataset or cache folder(s), got "
                         f"{type(data).__name__}{' (empty)' if isinstance(data, Sequence) and not data else ''}")
    if len(out) == 0:
        raise ValueError(f"data {out.sources}: holds no samples")
    return out


def epoch_order(group_sizes: np.ndarray, seed: int, epoch: int, shuffle: str = "files") -> np.ndarray:
    """The sample indices of one epoch, in order: (S,) int64, a permutation of range(S).

    "files": groups in the order rng.permutation(G), each group's rows in rng.permutation(n_g),
    rng = default_rng((seed, epoch)) (FileGroupedSampler's order); "uniform": rng.permutation(S);
    "none": 0 .. S-1.
    """
    if shuffle not in SHUFFLES:
        raise ValueError(f"shuffle: expected one of {SHUFFLES}, got {shuffle!r}")
    sizes = np.asarray(group_sizes, dtype=np.int64)
    total = int(sizes.sum())
    if shuffle == "none":
        return np.arange(total, dtype=np.int64)
    rng = np.random.default_rng((seed, epoch))
    if shuffle == "uniform":
        return rng.permutation(total).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)])[:-1]
    parts = []
    for g in rng.permutation(len(sizes)):
        parts.append(starts[g] + rng.permutation(int(sizes[g])))
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


def step_batches(order: np.ndarray, batch_size: int, rank: int = 0, world: int = 1) -> list[np.ndarray]:
    """Per step, the indices process `rank` reads: global batch k = order[k B : (k + 1) B]
    (the last may be shorter), padded from order's start to a multiple of `world`, then
    batch[rank::world]. -> ceil(S / B) arrays, of B / world indices (the last possibly fewer)."""
    if batch_size % world:
        raise ValueError(f"batch_size: the global batch {batch_size} does not split evenly over {world} processes")
    out = []
    n = len(order)
    for start in range(0, n, batch_size):
        batch = order[start:start + batch_size]
        short = (-len(batch)) % world
        if short:
            batch = np.concatenate([batch, np.resize(order, short)])  # DistributedSampler's padding
        out.append(batch[rank::world])
    return out


def collate_inputs(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """`mmtp.scenes.dataset.collate`, float32 tensors, with the provenance kept."""
    return collate(items)


def batch_loader(data: TrainingData, batches: Sequence[np.ndarray], workers: int = 0, seed: int = 0,
                 pin_memory: bool = False) -> DataLoader:
    """A DataLoader reading `batches` (lists of indices) in order. Its own generator is used for
    worker seeds, so iterating it never draws from torch's global RNG (which dropout uses)."""
    generator = torch.Generator()
    generator.manual_seed(int(seed))
    return DataLoader(data.dataset, batch_sampler=[b.tolist() for b in batches], collate_fn=collate_inputs,
                      num_workers=workers, generator=generator, pin_memory=pin_memory,
                      persistent_workers=False)


def model_inputs(batch: dict[str, Any], device, dtype: torch.dtype) -> tuple[list, torch.Tensor]:
    """(the model's positional inputs, future) on `device`; floats in `dtype`."""
    inputs = []
    for key in INPUT_KEYS:
        t = batch[key]
        if t.is_floating_point():
            t = t.to(dtype)
        inputs.append(t.to(device, non_blocking=True))
    return inputs, batch["future"].to(device=device, dtype=dtype, non_blocking=True)


def numpy_batch(batch: dict[str, Any]) -> dict[str, np.ndarray]:
    """A collated batch as NumPy arrays (the layout of `mmtp.spec.batch`), for the baselines."""
    return {k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


__all__ = ["IN_MEMORY_BYTES", "TrainingData", "as_dataset", "batch_loader", "collate_inputs", "epoch_order", "model_inputs",
           "numpy_batch", "step_batches"]

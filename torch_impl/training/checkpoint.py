"""Checkpoints: written atomically, read with `torch.load(weights_only=True)` only.

A checkpoint is one `torch.save` file holding only tensors, numbers, strings, lists and dicts
(so the restricted unpickler of `weights_only=True` reads it; nothing else is ever unpickled):

    format, version            "mmtp-checkpoint", 2 (1: without ema, ema_updates)
    config                     the model Config as JSON
    settings                   the resolved TrainSettings as JSON
    encoding                   the cache manifests of the training data, as JSON ("[]" for in-memory data)
    model                      the model's state_dict (torch names; `mmtp export-weights` converts it)
    ema, ema_updates           the exponential moving average of the weights (a state_dict like model's; {} when
                               the run keeps none) and how many steps it has averaged. A checkpoint serves
                               (`served_weights`: load_model, evaluate, predict, export) the average if it has one
    optimizer, scheduler       their state_dicts (NAdam, StepLR)
    rng                        python (list form), numpy legacy global (list form), torch CPU, CUDA (per device)
    sampler                    {"seed", "epoch", "batch_in_epoch"}: the order is a function of (seed, epoch)
    epoch, step                the epoch in progress (or the next one), optimiser steps so far
    running                    the epoch's partial sums for its log line: loss, score_loss, trajectory_loss,
                               min_fde (sums over samples), samples, seconds
    best_min_fde, best_epoch   the best validation minFDE at K = 6 so far (training minFDE without validation)
    metrics                    the log line of the epoch the checkpoint ends (JSON; "{}" mid-epoch)

`Checkpoint` is these entries as read (`load_checkpoint`) and as written (`Checkpoint.save`);
`state.TrainState` is the live run they are taken from and restored into. A new entry: a field
of both, `VERSION` bumped, and `Checkpoint.from_entries` giving files of the older versions in
`READABLE_VERSIONS` a default for it.

Writing: `torch.save` through `mmtp.spec.files.atomic_write` (a temporary in the same folder,
flush, fsync, `os.replace` onto the name, fsync the folder): a reader sees the old file or the
new one, never a torn one, even after SIGKILL or a power cut.

Reading: a checkpoint is a zip archive whose members PyTorch's reader takes without checking
their CRC-32s or their names; `mmtp.spec.files.check_zip` checks both first, so a flipped byte in
a tensor or a member given twice is a ValueError naming the file, never a changed weight.
"""

from __future__ import annotations

import json
import os
import random
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmtp.spec import Config
from mmtp.spec.files import atomic_write, check_zip

FORMAT = "mmtp-checkpoint"
VERSION = 2  # what `Checkpoint.save` writes
READABLE_VERSIONS = (1, 2)  # what `load_checkpoint` reads: a new version keeps reading the old ones
# The settings a version's runs did not have, at the values that reproduce what those runs did: a
# checkpoint of that version reads as if it had them (a format-1 run kept no average of its weights,
# chose best.pt by the plain validation minFDE, augmented nothing, started from the initial weights, and
# its soft targets were the paper's softmax(-FDE), temperature 1 m).
SETTINGS_BEFORE = {1: {"ema_decay": 0.0, "selection": "plain", "mirror_probability": 0.0, "heading_noise": 0.0,
                       "init": "", "score_temperature": 1.0}}


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """torch.save(obj) to `path` atomically (`mmtp.spec.files.atomic_write`); the folder is made if missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, what="checkpoint") as f:
        torch.save(obj, f)
    return path


def capture_rng() -> dict[str, Any]:
    """Every global RNG state, in types `weights_only` loading accepts."""
    version, state, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    out = {
        "python": [int(version), [int(v) for v in state], gauss],
        "numpy": [str(kind), torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos), int(has_gauss),
                  float(cached)],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def restore_rng(rng: dict[str, Any]) -> None:
    """Inverse of `capture_rng`."""
    version, state, gauss = rng["python"]
    random.setstate((int(version), tuple(int(v) for v in state), gauss))
    kind, keys, pos, has_gauss, cached = rng["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), int(pos), int(has_gauss), float(cached)))
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])


@dataclass
class Checkpoint:
    """A checkpoint file's entries (the table above): what `load_checkpoint` reads and `save` writes.

    `TrainState.to_checkpoint` / `TrainState.restore` (state.py) turn a run's live state into one
    and back; `load_model` and `export_weights` read only `config` and `served_weights`."""

    @property
    def served_weights(self) -> dict[str, torch.Tensor]:
        """What the checkpoint serves: the weights' average if the run kept one, else the model's."""
        return self.ema if self.ema else self.model

    config: Config
    settings: dict[str, Any]  # the resolved TrainSettings, as a dict
    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] = field(default_factory=dict)
    scheduler: dict[str, Any] = field(default_factory=dict)
    rng: dict[str, Any] = field(default_factory=dict)
    sampler: dict[str, int] = field(default_factory=dict)
    epoch: int = 0
    step: int = 0
    running: dict[str, float] = field(default_factory=dict)
    best_min_fde: float = float("inf")
    best_epoch: int = -1
    encoding: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    ema: dict[str, torch.Tensor] = field(default_factory=dict)  # {} when the run keeps no average
    ema_updates: int = 0
    path: Path | None = None  # the file it was read from (None: not read from a file)

    def entries(self) -> dict[str, Any]:
        """The dict `torch.save` writes (version `VERSION`): tensors, numbers, strings, lists, dicts only."""
        return {
            "format": FORMAT, "version": VERSION,
            "config": self.config.to_json(), "settings": json.dumps(self.settings, indent=2, sort_keys=True),
            "encoding": json.dumps(self.encoding),
            "model": self.model, "optimizer": self.optimizer, "scheduler": self.scheduler,
            "rng": self.rng, "sampler": dict(self.sampler),
            "epoch": int(self.epoch), "step": int(self.step), "running": dict(self.running),
            "best_min_fde": float(self.best_min_fde), "best_epoch": int(self.best_epoch),
            "metrics": json.dumps(self.metrics), "ema": self.ema, "ema_updates": int(self.ema_updates),
        }

    @classmethod
    def from_entries(cls, raw: dict[str, Any], path: Path) -> "Checkpoint":
        """The inverse of `entries`, for a dict of a version this code reads (ValueError naming `path`)."""
        try:
            stored = Config.from_json(raw["config"])
            settings = json.loads(raw["settings"])
            encoding = json.loads(raw.get("encoding", "[]"))
            metrics = json.loads(raw.get("metrics", "{}"))
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{path}: checkpoint with an unusable config/settings entry ({exc})") from None
        if "model" not in raw:
            raise ValueError(f"{path}: checkpoint without a model entry")
        settings = {**SETTINGS_BEFORE.get(raw.get("version"), {}), **settings}
        return cls(config=stored, settings=settings, model=raw["model"], optimizer=raw.get("optimizer", {}),
                   scheduler=raw.get("scheduler", {}), rng=raw.get("rng", {}), sampler=raw.get("sampler", {}),
                   epoch=int(raw.get("epoch", 0)), step=int(raw.get("step", 0)), running=raw.get("running", {}),
                   best_min_fde=float(raw.get("best_min_fde", float("inf"))), best_epoch=int(raw.get("best_epoch", -1)),
                   encoding=encoding, metrics=metrics, ema=raw.get("ema", {}), ema_updates=int(raw.get("ema_updates", 0)),
                   path=path)

    def save(self, path: str | os.PathLike) -> Path:
        """Write it to `path` atomically (`atomic_torch_save`)."""
        return atomic_torch_save(self.entries(), path)


def config_difference(want: Config, have: Config) -> dict[str, tuple[Any, Any]]:
    """{field: (want, have)} for every field where two configurations differ."""
    a, b = want.to_dict(), have.to_dict()
    return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


def is_checkpoint_file(path: str | os.PathLike) -> bool:
    """True for a torch.save zip (it holds `<name>/data.pkl`), False for an .npz or anything else."""
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.endswith("/data.pkl") or n == "data.pkl" for n in z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def load_checkpoint(path: str | os.PathLike, config: Config | None = None) -> Checkpoint:
    """Read a checkpoint with `torch.load(weights_only=True)` (CPU tensors).

    With `config`, a checkpoint of another configuration is refused: ValueError naming every
    differing field, (given, checkpoint). Any unreadable or foreign file is a ValueError
    naming it; a missing one FileNotFoundError.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    check_zip(path, "checkpoint")  # torch.load checks neither CRCs nor duplicate names
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torn file, not a torch file, a pickle with objects: all refused alike
        raise ValueError(f"{path}: not a readable mmtp checkpoint ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{path}: not an mmtp checkpoint (no format entry {FORMAT!r})")
    if raw.get("version") not in READABLE_VERSIONS:
        raise ValueError(f"{path}: checkpoint version {raw.get('version')!r}, this code reads "
                         f"{', '.join(map(str, READABLE_VERSIONS))}")
    ckpt = Checkpoint.from_entries(raw, path)
    if config is not None and config != ckpt.config:
        raise ValueError(f"{path}: the checkpoint's configuration differs from the one given: "
                         f"{config_difference(config, ckpt.config)} (given, checkpoint)")
    return ckpt


def load_model(path: str | os.PathLike, config: Config | None = None, *, device="cpu",
               dtype: torch.dtype = torch.float32, attention: str = "fast"):
    """A ready `MultiModalTransformer` (in eval mode) from a checkpoint or a canonical `.npz`
    weight file (read by `mmtp.spec.load_weights`, no pickle). `config`, if given, must equal
    the file's (ValueError naming the differing fields)."""
    from mmtp.torch_impl import MultiModalTransformer

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint or weight file")
    if is_checkpoint_file(path):
        ckpt = load_checkpoint(path, config)
        model = MultiModalTransformer(ckpt.config, attention)
        try:
            model.load_state_dict(ckpt.served_weights, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"{path}: model weights do not fit its configuration ({str(exc)[:300]})") from None
        return model.to(device=device, dtype=dtype).eval()
    return MultiModalTransformer.from_weights_file(path, config, attention, dtype, device).eval()


def export_weights(checkpoint: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write a checkpoint's served weights (the average, if the run kept one) as canonical weights
    (`mmtp.spec.save_weights`, float64 is not forced: the parameters' own float32 values, exactly)."""
    from mmtp.spec import save_weights
    from mmtp.torch_impl import state_dict_to_canonical

    ckpt = load_checkpoint(checkpoint)
    weights = state_dict_to_canonical(ckpt.served_weights, ckpt.config)
    save_weights(out, weights, ckpt.config)
    return Path(out)


__all__ = ["Checkpoint", "FORMAT", "READABLE_VERSIONS", "SETTINGS_BEFORE", "VERSION", "atomic_torch_save", "capture_rng", "config_difference",
           "export_weights", "is_checkpoint_file", "load_checkpoint", "load_model", "restore_rng"]

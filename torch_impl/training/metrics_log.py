"""`metrics.jsonl`: one JSON line per finished epoch of a run, its keys, reading and writing it.

A line (users read these files; the keys do not change):

    epoch, step, lr                          the epoch (from 0), optimiser steps after it, its learning rate
    loss, score_loss, trajectory_loss        the epoch's mean loss terms (mmtp.spec's LOSS, SCORE_LOSS, TRAJECTORY_LOSS)
    train_minFDE_all_modes                   the training minFDE over all modes, during the epoch
    samples, seconds, samples_per_s          training samples, seconds in the steps, throughput
    val_<metric>_K=<k>                       validation metrics (mmtp.spec's MIN_ADE, MIN_FDE, BRIER_MIN_FDE,
                                             MISS_RATE) at K = 6 and 1, with a validation set
    val_seconds                              the validation's seconds, with a validation set
    best_epoch                               the best epoch so far (by `SELECTION_KEY`, else `TRAIN_MIN_FDE`)

A resumed run keeps the lines of the epochs its checkpoint had finished (`keep_epochs_before`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mmtp.spec.files import append_line as append_to_log
from mmtp.spec.files import check_input, parse_json, write_text
from mmtp.spec.schema import LOSS, MIN_FDE, SCORE_LOSS, TRAJECTORY_LOSS

from .evaluate import k_label

EPOCH, STEP, LR = "epoch", "step", "lr"
LOSS_KEYS = (LOSS, SCORE_LOSS, TRAJECTORY_LOSS)
TRAIN_MIN_FDE = f"train_{MIN_FDE}_all_modes"
SAMPLES, SECONDS, SAMPLES_PER_S = "samples", "seconds", "samples_per_s"
VAL_SECONDS = "val_seconds"
BEST_EPOCH = "best_epoch"
TIMING_KEYS = (SECONDS, SAMPLES_PER_S, VAL_SECONDS)  # the only values two identical runs may differ in


def val_key(metric: str, k: int) -> str:
    """The line's key of a validation metric at K = k: "val_minFDE_K=6"."""
    return f"val_{metric}_{k_label(k)}"


SELECTION_KEY = val_key(MIN_FDE, 6)  # the validation metric that chooses best.pt: minFDE at K = 6


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The lines of a metrics.jsonl (ValueError naming the file and line for a bad one)."""
    path = check_input(path, "metrics log")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"metrics log {str(path)!r}: cannot be read ({exc})") from None
    lines = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        entry = parse_json(line, f"{path}:{number}", allow_nan=True)  # a diverged epoch logs NaN
        if not isinstance(entry, dict) or not isinstance(entry.get(EPOCH), int):
            raise ValueError(f"{path}:{number}: not an epoch's line (a JSON object with an integer {EPOCH!r})")
        lines.append(entry)
    if not lines:
        raise ValueError(f"{path}: no epochs logged yet")
    return lines


def append_line(path: Path, line: dict[str, Any]) -> None:
    """Add one epoch's line to `path` (whole or not at all: `mmtp.spec.files.append_line`)."""
    append_to_log(path, json.dumps(line))


def keep_epochs_before(path: Path, epoch: int) -> None:
    """Rewrite `path` (atomically) with only the lines of epochs before `epoch` (none if the file is new)."""
    kept = [line for line in (path.read_text().splitlines() if path.exists() else [])
            if line.strip() and parse_json(line, str(path), allow_nan=True)[EPOCH] < epoch]
    write_text(path, "".join(line + "\n" for line in kept))


__all__ = ["BEST_EPOCH", "EPOCH", "LOSS_KEYS", "LR", "SAMPLES", "SAMPLES_PER_S", "SECONDS", "SELECTION_KEY", "STEP",
           "TIMING_KEYS", "TRAIN_MIN_FDE", "VAL_SECONDS", "append_line", "keep_epochs_before",
           "read_metrics", "val_key"]

"""`metrics.jsonl`: one JSON line per finished epoch of a run, its keys, reading and writing it.

A line (users read these files; the keys do not change):

    epoch, step, lr                          the epoch (from 0), optimiser steps after it, its learning rate
    loss, score_loss, trajectory_loss        the epoch's mean loss terms (mmtp.spec's LOSS, SCORE_LOSS, TRAJECTORY_LOSS)
    train_minFDE_all_modes                   the training minFDE over all modes, during the epoch
    soft_target_entropy                      the mean entropy H(p_gt) of L_score's soft targets: score_loss's
                                             floor (score_loss = H(p_gt) + KL(p_gt || p) >= H(p_gt))
    best_mode_probability                    the mean predicted probability of the best mode j* (training)
    samples, seconds, samples_per_s          training samples, seconds in the steps, throughput
    val_<metric>_K=<k>                       validation metrics (mmtp.spec's MIN_ADE, MIN_FDE, BRIER_MIN_FDE,
                                             MISS_RATE) at K = 6 and 1, with a validation set
    val_seconds                              the validation's seconds, with a validation set
    val_selection                            the value best.pt is chosen by (settings.selection): validation
                                             minFDE at K = 6, speed-stratified or plain; with validation
    best_epoch                               the best epoch so far (by `val_selection`, else `TRAIN_MIN_FDE`)

Lines of runs before the last two keys were logged lack them. A resumed run keeps the lines of the epochs its checkpoint had finished (`keep_epochs_before`).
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
SOFT_TARGET_ENTROPY = "soft_target_entropy"
BEST_MODE_PROBABILITY = "best_mode_probability"
SAMPLES, SECONDS, SAMPLES_PER_S = "samples", "seconds", "samples_per_s"
VAL_SECONDS = "val_seconds"
BEST_EPOCH = "best_epoch"
TIMING_KEYS = (SECONDS, SAMPLES_PER_S, VAL_SECONDS)  # the only values two identical runs may differ in


def val_key(metric: str, k: int) -> str:
    """The line's key of a validation metric at K = k: "val_minFDE_K=6"."""
    return f"val_{metric}_{k_label(k)}"


SELECTION_KEY = val_key(MIN_FDE, 6)  # the validation metric best.pt is chosen on: minFDE at K = 6
VAL_SELECTION = "val_selection"  # its value as the selection rule weighs it (stratified or plain)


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


__all__ = ["BEST_EPOCH", "BEST_MODE_PROBABILITY", "SOFT_TARGET_ENTROPY", "VAL_SELECTION", "EPOCH", "LOSS_KEYS", "LR", "SAMPLES", "SAMPLES_PER_S", "SECONDS", "SELECTION_KEY", "STEP",
           "TIMING_KEYS", "TRAIN_MIN_FDE", "VAL_SECONDS", "append_line", "keep_epochs_before",
           "read_metrics", "val_key"]

"""Row tables -> track grids: the step every file loader takes between reading a file and `Tracks`.

Argoverse 2 scenario parquets, sensor-log feathers and Argoverse 1 CSVs all hold one row per
(track, time). Each loader reads its file with pyarrow, then

    require_columns(names, required, path, what)   a missing column is a ValueError naming the
                                                   file, the missing columns and the expected ones
    column(table, name, path)                      one column as numpy; a null value is a ValueError
    first_appearance(track_ids)                    tracks in order of first appearance, the track
                                                   index of each row, the first row of each track
    check_one_row_per_step(track, step, ...)       two rows of one track on one step are a
                                                   ValueError naming the file, the track and the step
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np


def require_columns(names: Iterable[str], required: Sequence[str], path: str | Path, what: str) -> None:
    """`what` completes "...; <what> [columns]", e.g. "an Argoverse 2 scenario needs"."""
    have = set(names)
    missing = [c for c in required if c not in have]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; {what} {list(required)}")


def column(table, name: str, path: str | Path) -> np.ndarray:
    """Column `name` of a pyarrow table as a numpy array, refusing null (empty) values.

    `table.column` is a ChunkedArray, whose `to_numpy()` copies where it must; its
    `zero_copy_only` keyword exists only from pyarrow 13 (the project allows 12), so none is passed.
    """
    col = table.column(name)
    if col.null_count:
        raise ValueError(f"{path}: column {name!r} has {col.null_count} null (empty) values")
    return col.to_numpy()


def first_appearance(track_ids: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(ids in order of first appearance, track index of each row (R,), first row of each track)."""
    uniq, first, inverse = np.unique(track_ids, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order].tolist(), rank[inverse.reshape(-1)], first[order]


def check_one_row_per_step(track: np.ndarray, step: np.ndarray, num_steps: int, ids: Sequence[str],
                           path: str | Path, rows: str = "rows", unit: str = "step") -> None:
    """At most one row per (track, step): "<path>: track <id> has several <rows> at <unit> <s>"."""
    flat = track.astype(np.int64) * num_steps + step
    if len(np.unique(flat)) != len(flat):
        dup = int(np.flatnonzero(np.bincount(flat) > 1)[0])
        raise ValueError(f"{path}: track {ids[dup // num_steps]} has several {rows} at {unit} {dup % num_steps}")


__all__ = ["check_one_row_per_step", "column", "first_appearance", "require_columns"]

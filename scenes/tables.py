"""Row tables -> track grids: the step every file loader takes between reading a file and `Tracks`.

Argoverse 2 scenario parquets, sensor-log feathers and Argoverse 1 CSVs all hold one row per
(track, time). Each loader reads its file with pyarrow, then

    read_table(path, fmt, columns)                 the file as a pyarrow Table, validated in full
                                                   (`Table.validate(full=True)`) before any column
                                                   is converted: a damaged file (a flipped byte, a
                                                   corrupt snappy page) is a ValueError naming it,
                                                   never a crash in the conversion
    require_columns(names, required, path, what)   a missing column is a ValueError naming the
                                                   file, the missing columns and the expected ones
    check_types(schema, types, path)               each column's Arrow type against the format's
                                                   schema (av2-api's for Argoverse 2): a bool
                                                   position, "observed" as strings, a float
                                                   timestep are ValueErrors naming the column
    check_grid(tracks, span, path)                 a step range that would need an absurd track
                                                   grid (a timestep of 10^12) is refused before
                                                   anything is allocated
    column(table, name, path)                      one column as numpy; a null value is a ValueError
    first_appearance(track_ids)                    tracks in order of first appearance, the track
                                                   index of each row, the first row of each track
    check_one_row_per_step(track, step, ...)       two rows of one track on one step are a
                                                   ValueError naming the file, the track and the step
    check_one_type_per_track(track, types, ...)    a track whose type changes between its rows (two
                                                   objects under one id) is a ValueError naming it
    check_rate(times, step, path, column, ...)     time stamps at the dataset's rate: the median gap
                                                   between consecutive times is one step, so times
                                                   in another unit (milliseconds for seconds) are
                                                   refused, not read as a 49,001-step scene
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np


MAX_STEPS = 100_000  # 2.8 hours at 10 Hz: Argoverse 2 scenarios have 110 steps, sensor logs ~160
MAX_GRID_CELLS = 25_000_000  # tracks x steps: 1 GB of float64 states
FORMATS = ("parquet", "feather")
TYPE_KINDS = ("float", "int", "bool", "string")


def read_table(path: str | Path, fmt: str, columns: Sequence[str] | None = None):
    """A parquet or feather file as a pyarrow Table, validated in full before any conversion.

    `columns`: read only these (those present). Any failure to read or validate the file
    (pyarrow's ArrowInvalid, ArrowException, OSError for a corrupt page) is a ValueError
    naming the file.
    """
    import pyarrow as pa

    if fmt not in FORMATS:
        raise ValueError(f"fmt: expected one of {FORMATS}, got {fmt!r}")
    try:
        if fmt == "parquet":
            import pyarrow.parquet as pq

            schema = pq.read_schema(path)
            wanted = None if columns is None else [c for c in columns if c in schema.names]
            table = pq.read_table(path, columns=wanted)
        else:
            import pyarrow.feather as feather

            table = feather.read_table(path)
            if columns is not None:
                table = table.select([c for c in columns if c in table.column_names])
        table.validate(full=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except (pa.ArrowException, OSError, ValueError, TypeError, IndexError, KeyError) as exc:
        raise ValueError(f"{path}: not a readable {fmt} file ({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    return table


def _kind_of(arrow_type) -> str:
    import pyarrow as pa

    if pa.types.is_boolean(arrow_type):
        return "bool"
    if pa.types.is_integer(arrow_type):
        return "int"
    if pa.types.is_floating(arrow_type):
        return "float"
    if pa.types.is_string(arrow_type) or pa.types.is_large_string(arrow_type):
        return "string"
    return str(arrow_type)


def check_types(schema, types: dict[str, str], path: str | Path) -> None:
    """Each column named in `types` (and present in `schema`) has that kind of Arrow type:
    "float" (a floating or integer type: metres and radians, never bool), "int", "bool",
    "string". Otherwise a ValueError naming the file, the column, its type and the expected one."""
    for name, kind in types.items():
        if kind not in TYPE_KINDS:
            raise ValueError(f"check_types: kind of {name!r} must be one of {TYPE_KINDS}, got {kind!r}")
        if name not in schema.names:
            continue
        have = _kind_of(schema.field(name).type)
        if have != kind and not (kind == "float" and have == "int"):
            expected = "a floating-point (or integer) number" if kind == "float" else f"{kind}"
            raise ValueError(f"{path}: column {name!r} has type {schema.field(name).type}; expected {expected}")


def check_grid(num_tracks: int, span_steps: float, path: str | Path, unit: str = "timestep") -> None:
    """Refuse a step range (`span_steps`, last - first, as a float so no integer wraps) that
    would need an absurd (tracks, steps) grid, before anything is allocated."""
    if not np.isfinite(span_steps) or span_steps + 1 > MAX_STEPS:
        raise ValueError(f"{path}: the {unit}s span {span_steps:.6g} steps at 10 Hz; at most {MAX_STEPS} are "
                         f"accepted (is a {unit} corrupt?)")
    if num_tracks * (span_steps + 1) > MAX_GRID_CELLS:
        raise ValueError(f"{path}: {num_tracks} tracks over {int(span_steps) + 1} steps would need a grid of "
                         f"{num_tracks * (int(span_steps) + 1)} cells; at most {MAX_GRID_CELLS} are accepted")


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


def check_one_type_per_track(track: np.ndarray, types: np.ndarray, ids: Sequence[str], path: str | Path,
                             column: str) -> None:
    """Every row of a track carries the same type (column `column`); otherwise a ValueError
    naming the file, the track and its types (two objects under one id would be read as one)."""
    types = np.asarray(types).astype(str)
    kinds, code = np.unique(types, return_inverse=True)
    pairs = np.unique(np.stack([np.asarray(track, dtype=np.int64), code.reshape(-1).astype(np.int64)]), axis=1)
    if pairs.shape[1] > len(np.unique(track)):
        k = int(pairs[0][np.flatnonzero(np.diff(pairs[0]) == 0)[0]])
        found = sorted(kinds[pairs[1][pairs[0] == k]].tolist())
        raise ValueError(f"{path}: track {ids[k]} has several {column}s {found}; one track is one object of one "
                         f"type")


def check_rate(times: np.ndarray, step: float, path: str | Path, column: str, tolerance: float,
               unit: str) -> None:
    """The sorted distinct `times` (in `unit`) advance at the dataset's rate: the median gap
    between consecutive ones is one `step`, within `tolerance`. Otherwise a ValueError naming the
    file and the column, and the rate the times have."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 2:
        return
    median = float(np.median(np.diff(times)))
    if abs(median - step) > tolerance:
        ratio = median / step if step else float("inf")
        hint = (f"; are they in another unit ({ratio:g} times the dataset's)?" if ratio >= 10 or 0 < ratio <= 0.1
                else "")
        raise ValueError(f"{path}: column {column!r} advances by {median:g} {unit} from one time to the next (the "
                         f"median gap); the dataset samples every {step:g} {unit}{hint}")


__all__ = ["FORMATS", "MAX_GRID_CELLS", "MAX_STEPS", "check_grid", "check_one_row_per_step", "check_one_type_per_track",
           "check_rate", "check_types", "column", "first_appearance", "read_table", "require_columns"]

"""The cache file format: one scenario's encoded samples in one `.npz`, written atomically.

    save_samples(path, samples, config)      write a cache file
    load_cache_file(path) -> (arrays, meta)  read one back (through `mmtp.spec.read_npz`)
    load_samples(path) -> [Sample]           the same, as `Sample`s

Writing goes to `.<name>.tmp-<host>-<pid>` beside the file and is renamed into place
(`os.replace`, atomic on one filesystem): a file that exists is complete (against an
interrupted or killed run; there is no fsync, so not against a power cut). Reading never
unpickles, and any damaged file (empty, truncated, byte-flipped, not an archive, missing
arrays, another format version) is a ValueError naming it. The resumable, parallel pipeline
that writes a folder of these files is `pipeline.py`.

Layout (numpy .npz, no pickled objects anywhere):

    agents (S, N, T_h, 5), lanes (S, L, W, 3), future (S, T_f, 2)   float32 (or float64: `dtype`)
    agents_mask (S, N), lanes_mask (S, L)                          bool
    has_future (S,)                                                bool: False where the sample has no
                                                                   future (a test split's); its future
                                                                   rows are zeros, not a future
    lane_attributes (S, L, 3)                                      int8 (-1 .. 2)
    origin (S, 2), heading (S,)                                    float64, the frame in the city
    current_step (S,)                                              int64
    track_ids (A,), lane_table (M,)                                unicode: the ids used in this file
    agent_index (S, N), lane_index (S, L)                          int32 rows of those tables, -1 padding
                                                                   (slot 0 of agent_index is the target)
    meta ()                                                        unicode JSON: format_version,
                                                                   key, kind, path, scene_id, source,
                                                                   city, config, options
float32 stores positions to about 4 micrometres at 50 m; use float64 to keep them exact. A
sample holding a value that float32 cannot hold (|x| > 3.4e38 m, a lane that far from the
target) is a ValueError naming the array, never an inf in the file.

Format versions: 2 added `has_future`. Version 1 files (every sample with a future) are still
read: `load_cache_file` gives them a `has_future` of all True.
"""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import SAMPLE_KEYS, Config, read_npz

from .encoding import Sample

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)  # 1: before `has_future` (every sample had a future)
DTYPES = ("float32", "float64")
_HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
TMP_NAME = re.compile(r"\..+\.tmp-(?:(?P<host>[A-Za-z0-9_]+)-)?(?P<pid>[0-9]+)")
_FLOAT_KEYS = ("agents", "lanes", "future")


def sample_arrays(samples: Iterable[Sample], config: Config, dtype: str = "float32",
                  count: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of a cache file for `samples` (any number, 0 included).

    With `count`, `samples` may be an iterator (`SceneEncoder.iter_samples`): each sample is
    written into arrays allocated once, so only the stored arrays and one sample are in memory.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {DTYPES}, got {dtype!r}")
    if count is None:
        samples = list(samples)
        count = len(samples)
    n, t_h, t_f = config.num_agents, config.history_steps, config.future_steps
    l, w = config.num_lanes, config.waypoints_per_lane
    shapes = {"agents": (n, t_h, 5), "agents_mask": (n,), "lanes": (l, w, 3), "lane_attributes": (l, 3),
              "lanes_mask": (l,), "future": (t_f, 2)}
    types = {"agents_mask": np.bool_, "lanes_mask": np.bool_, "lane_attributes": np.int8}
    out = {key: np.zeros((count,) + shapes[key], dtype=types.get(key, np.dtype(dtype))) for key in SAMPLE_KEYS}
    out["origin"] = np.zeros((count, 2), dtype=np.float64)
    out["heading"] = np.zeros(count, dtype=np.float64)
    out["current_step"] = np.zeros(count, dtype=np.int64)
    out["has_future"] = np.zeros(count, dtype=bool)
    agent_ids, lane_ids = [], []
    limit = float(np.finfo(dtype).max)
    for k, s in enumerate(samples):
        if k >= count:
            raise ValueError(f"sample_arrays: more than the {count} samples announced")
        for key in _FLOAT_KEYS:
            if getattr(s, key) is None:  # a sample without a future: zero rows, has_future False
                continue
            value = np.asarray(getattr(s, key))
            if np.any(np.abs(value) > limit):
                raise ValueError(f"sample {k} (target {s.target_id} at step {s.current_step}): {key} holds "
                                 f"{float(np.max(np.abs(value))):.3g}, beyond what {dtype} can hold "
                                 f"({limit:.3g}); store float64 (--dtype float64)")
        for key in s.inputs():
            out[key][k] = getattr(s, key)
        out["origin"][k], out["heading"][k], out["current_step"][k] = s.origin, s.heading, s.current_step
        out["has_future"][k] = s.has_future
        agent_ids.append(s.agent_ids)
        lane_ids.append(s.lane_ids)
    if len(agent_ids) != count:
        raise ValueError(f"sample_arrays: {len(agent_ids)} samples, {count} announced")
    # ids as indices into per-file tables (a uuid per slot would outweigh the sample itself)
    for table_key, index_key, rows, width in (("track_ids", "agent_index", agent_ids, n),
                                              ("lane_table", "lane_index", lane_ids, l)):
        table = sorted({v for row in rows for v in row if v})
        lookup = {v: k for k, v in enumerate(table)}
        out[table_key] = np.array(table, dtype=np.str_).reshape(-1)
        out[index_key] = np.array([[lookup.get(v, -1) for v in row] for row in rows], dtype=np.int32).reshape(-1, width)
    return out


def temporary_name(path: Path) -> Path:
    """`.<name>.tmp-<host>-<pid>` beside `path`: hidden, and traceable to the process writing it,
    so a run never removes the temporary of another run in progress (`pipeline.clean_tmp`)."""
    return path.with_name(f".{path.name}.tmp-{_HOST}-{os.getpid()}")


def write_npz_atomic(path: Path, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """Write `path` through a temporary file in the same folder and an atomic rename."""
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as f:
            (np.savez_compressed if compress else np.savez)(f, **arrays)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: Path, text: str) -> None:
    """Write `path` through a temporary file in the same folder and an atomic rename."""
    tmp = temporary_name(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_samples(path: str | Path, samples: Iterable[Sample], config: Config, *, meta: dict[str, Any] | None = None,
                 dtype: str = "float32", compress: bool = False, count: int | None = None) -> Path:
    """One cache file holding `samples` (all from one scene), written atomically. `count`: see
    `sample_arrays` (needed when `samples` is an iterator)."""
    path = Path(path)
    arrays = sample_arrays(samples, config, dtype, count)
    arrays["meta"] = np.array(json.dumps({"format_version": FORMAT_VERSION, **(meta or {})}, sort_keys=True))
    write_npz_atomic(path, arrays, compress)
    return path


def load_cache_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, meta) of a cache file. Never unpickles; checks the format version and the arrays.

    Raises FileNotFoundError for a missing file, ValueError naming the file for anything else.
    """
    path = Path(path)
    arrays = read_npz(path, "cache file")
    try:
        meta = json.loads(str(arrays.pop("meta"))) if "meta" in arrays else {}
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"cache file: {str(path)!r} has an unreadable meta entry ({exc})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"cache file: {str(path)!r} has a meta entry that is not a JSON object")
    version = meta.get("format_version")
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise ValueError(f"{path}: cache format version {version!r}, expected one of {READABLE_VERSIONS}")
    missing = [k for k in SAMPLE_KEYS + ("current_step",) + (("has_future",) if version >= 2 else ()) if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    count = arrays["current_step"].shape[0] if arrays["current_step"].ndim == 1 else -1
    if version == 1:
        arrays["has_future"] = np.ones(max(count, 0), dtype=bool)  # version 1: every sample had a future
    wrong = [k for k in SAMPLE_KEYS + ("has_future",) if arrays[k].ndim < 1 or arrays[k].shape[0] != count]
    if count < 0 or wrong:
        raise ValueError(f"{path}: arrays {wrong or ['current_step']} do not hold one row per sample")
    if arrays["has_future"].dtype != np.bool_ or arrays["has_future"].ndim != 1:
        raise ValueError(f"{path}: has_future must be a bool array of one value per sample, got "
                         f"{arrays['has_future'].dtype} of shape {arrays['has_future'].shape}")
    return arrays, meta


def count_samples(path: str | Path) -> int:
    """The number of samples in a cache file, reading only its `current_step` array."""
    arrays = read_npz(path, "cache file", only=("current_step",))
    if "current_step" not in arrays or arrays["current_step"].ndim != 1:
        raise ValueError(f"cache file: {str(path)!r} has no current_step array of one row per sample")
    return int(arrays["current_step"].shape[0])


def count_without_future(path: str | Path) -> int:
    """The number of samples without a future in a cache file, reading only its `has_future`
    array (0 for a version 1 file, which has none: every sample of it had a future)."""
    arrays = read_npz(path, "cache file", only=("has_future",))
    flags = arrays.get("has_future")
    if flags is None:
        return 0
    if flags.dtype != np.bool_ or flags.ndim != 1:
        raise ValueError(f"cache file: {str(path)!r} has a has_future array that is not one bool per sample")
    return int(flags.size - np.count_nonzero(flags))


def slot_ids(arrays: dict[str, np.ndarray], row: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(agent ids, lane ids) of one row of a cache file, "" for padding."""
    def ids(table: np.ndarray, index: np.ndarray) -> tuple[str, ...]:
        return tuple(str(table[k]) if k >= 0 else "" for k in index)
    return ids(arrays["track_ids"], arrays["agent_index"][row]), ids(arrays["lane_table"], arrays["lane_index"][row])


def load_samples(path: str | Path) -> list[Sample]:
    """The samples of a cache file, as `Sample`s (floats as stored, attributes as int64)."""
    arrays, meta = load_cache_file(path)
    out = []
    for k in range(arrays["agents"].shape[0]):
        try:
            agent_ids, lane_ids = slot_ids(arrays, k)
        except (KeyError, IndexError) as exc:
            raise ValueError(f"{path}: sample {k} has an id table entry out of range ({exc!r})") from None
        out.append(Sample(
            agents=arrays["agents"][k], agents_mask=arrays["agents_mask"][k], lanes=arrays["lanes"][k],
            lane_attributes=arrays["lane_attributes"][k].astype(np.int64), lanes_mask=arrays["lanes_mask"][k],
            future=arrays["future"][k] if arrays["has_future"][k] else None,
            scene_id=meta.get("scene_id", ""), source=meta.get("source", ""),
            target_id=agent_ids[0], current_step=int(arrays["current_step"][k]),
            origin=arrays["origin"][k], heading=float(arrays["heading"][k]), agent_ids=agent_ids, lane_ids=lane_ids))
    return out


__all__ = ["DTYPES", "FORMAT_VERSION", "READABLE_VERSIONS", "TMP_NAME", "count_samples", "count_without_future", "load_cache_file", "load_samples",
           "sample_arrays", "save_samples", "slot_ids", "temporary_name", "write_npz_atomic", "write_text_atomic"]

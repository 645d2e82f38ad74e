"""The cache file format: one scenario's encoded samples in one `.npz`, written atomically.

    save_samples(path, samples, config)      write a cache file
    load_cache_file(path) -> (arrays, meta)  read one back (through `mmtp.spec.read_npz`)
    load_samples(path) -> [Sample]           the same, as `Sample`s

Writing goes through `mmtp.spec.files.atomic_write` (a temporary beside the file, fsynced and
renamed into place): a file that exists is complete, even after a kill or a power cut. Reading
never unpickles, and any damaged file (empty, truncated, byte-flipped, two members of one name,
not an archive, missing arrays, another format version) is a ValueError naming it; so are values
outside their domain (`check_values`: a non-finite coordinate of a present slot, an attribute
outside -1 .. 2, an id index out of its table), refused where they enter rather than as a NaN
loss. The resumable, parallel pipeline that writes a folder of these files is `pipeline.py`.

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
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import SAMPLE_KEYS, Config, read_npz
from mmtp.spec.arguments import exact_integers
from mmtp.spec.files import atomic_write, parse_json

from .encoding import Sample

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)  # 1: before `has_future` (every sample had a future)
DTYPES = ("float32", "float64")
_FLOAT_KEYS = ("agents", "lanes", "future")
FILE_KEYS = SAMPLE_KEYS + ("origin", "heading", "current_step", "has_future", "track_ids", "lane_table", "agent_index",
                           "lane_index")
"""The arrays of a cache file (besides `meta`), every one of them always written."""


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
        for key, value in s.inputs().items():
            out[key][k] = (exact_integers(f"sample {k}: {key}", value, out[key].dtype)
                           if out[key].dtype.kind == "i" else value)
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


def save_samples(path: str | Path, samples: Iterable[Sample], config: Config, *, meta: dict[str, Any] | None = None,
                 dtype: str = "float32", compress: bool = False, count: int | None = None, clean: bool = True) -> Path:
    """One cache file holding `samples` (all from one scene), written atomically, its values held to
    what `load_cache_file` admits (`check_values`) first. `count`: see
    `sample_arrays` (needed when `samples` is an iterator). `clean`: remove the temporaries of
    this name left by killed writers first (`encode_dataset` cleans its folder once instead)."""
    path = Path(path)
    arrays = sample_arrays(samples, config, dtype, count)
    check_values(arrays, {"config": config.to_dict()}, f"cache file {str(path)!r}")  # what is written reads back
    arrays["meta"] = np.array(json.dumps({"format_version": FORMAT_VERSION, **(meta or {})}, sort_keys=True))
    with atomic_write(path, clean=clean, what="cache file") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
    return path


def load_cache_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, meta) of a cache file. Never unpickles; checks the format version, the arrays'
    shapes against each other and against the file's configuration, and their values
    (`check_values`).

    Raises FileNotFoundError for a missing file, ValueError naming the file for anything else.
    """
    path = Path(path)
    arrays = read_npz(path, "cache file")
    where = f"cache file {str(path)!r}"
    meta = parse_json(str(arrays.pop("meta")), f"{where}: its meta entry") if "meta" in arrays else {}
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: has a meta entry that is not a JSON object")
    version = meta.get("format_version")
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise ValueError(f"{where}: cache format version {version!r}, expected one of {READABLE_VERSIONS}")
    keys = FILE_KEYS if version >= 2 else tuple(k for k in FILE_KEYS if k != "has_future")
    missing = [k for k in keys if k not in arrays]
    unexpected = sorted(set(arrays) - set(keys))
    if missing or unexpected:
        raise ValueError(f"{where}: holds other arrays than a cache file's: missing {missing}, unexpected "
                         f"{unexpected}")
    count = arrays["current_step"].shape[0] if arrays["current_step"].ndim == 1 else -1
    if version == 1:
        arrays["has_future"] = np.ones(max(count, 0), dtype=bool)  # version 1: every sample had a future
    wrong = [k for k in SAMPLE_KEYS + ("has_future",) if arrays[k].ndim < 1 or arrays[k].shape[0] != count]
    if count < 0 or wrong:
        raise ValueError(f"{where}: arrays {wrong or ['current_step']} do not hold one row per sample")
    if arrays["has_future"].dtype != np.bool_ or arrays["has_future"].ndim != 1:
        raise ValueError(f"{where}: has_future must be a bool array of one value per sample, got "
                         f"{arrays['has_future'].dtype} of shape {arrays['has_future'].shape}")
    check_values(arrays, meta, where)
    return arrays, meta


def _file_config(arrays: dict[str, np.ndarray], meta: dict[str, Any], where: str) -> Config:
    """The configuration a file was encoded for: its meta's, else the paper's with the file's windows."""
    if "config" in meta:
        try:
            return Config.from_dict(meta["config"])
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{where}: its meta entry holds an unusable config ({exc})") from None
    agents, future = arrays["agents"], arrays["future"]
    if agents.ndim != 4 or future.ndim != 3:
        raise ValueError(f"{where}: 'agents' {agents.shape} and 'future' {future.shape} are not (S, N, T_h, 5) "
                         f"and (S, T_f, 2)")
    return Config().replace(history_steps=max(agents.shape[2], 1), future_steps=max(future.shape[1], 1),
                            conv_kernel=min(Config().conv_kernel, max(agents.shape[2], 1)))


def check_values(arrays: dict[str, np.ndarray], meta: dict[str, Any], where: str) -> None:
    """A cache file's arrays are what `save_samples` writes: the model's arrays a valid batch of
    its configuration (`mmtp.spec.validate_batch`: shapes, finite present slots, attributes in
    range, a present target, a finite future) with as many slots as the configuration keeps, a
    finite frame, non-negative steps, and id indices within their tables. ValueError naming
    `where` and the array otherwise."""
    from mmtp.spec import validate_batch

    config = _file_config(arrays, meta, where)
    count = arrays["current_step"].shape[0]
    if "config" in meta:  # the slot counts its configuration keeps
        n, l, w = config.num_agents, config.num_lanes, config.waypoints_per_lane
    else:  # no configuration to hold them to: the file's own
        n = arrays["agents"].shape[1]
        l, w = arrays["lanes"].shape[1:3] if arrays["lanes"].ndim == 4 else (-1, -1)
    expected = {"agents": (count, n, config.history_steps, 5), "agents_mask": (count, n),
                "lanes": (count, l, w, 3), "lanes_mask": (count, l), "lane_attributes": (count, l, 3),
                "future": (count, config.future_steps, 2), "origin": (count, 2), "heading": (count,)}
    shapes = [f"{k} {arrays[k].shape} (expected {want})" for k, want in expected.items()
              if k in arrays and arrays[k].shape != want]
    if shapes:
        raise ValueError(f"{where}: arrays of other shapes than its configuration's: {'; '.join(shapes)}")
    kinds = {"agents": "f", "lanes": "f", "future": "f", "origin": "f", "heading": "f", "agents_mask": "b",
             "lanes_mask": "b", "lane_attributes": "i", "current_step": "i", "has_future": "b", "agent_index": "i", "lane_index": "i",
             "track_ids": "U", "lane_table": "U"}
    bad = [f"{k} ({arrays[k].dtype})" for k, kind in kinds.items() if k in arrays and arrays[k].dtype.kind != kind]
    if bad:
        raise ValueError(f"{where}: arrays of the wrong dtype: {bad}")
    if count == 0:
        return
    try:
        validate_batch({k: arrays[k] for k in SAMPLE_KEYS}, config, require_future=True, dtype=arrays["agents"].dtype)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    for key in ("origin", "heading"):
        if key in arrays and not np.all(np.isfinite(arrays[key])):
            raise ValueError(f"{where}: {key!r} holds a non-finite value (sample "
                             f"{int(np.argwhere(~np.isfinite(arrays[key]))[0][0])})")
    if np.any(arrays["current_step"] < 0):
        raise ValueError(f"{where}: 'current_step' holds a negative step")
    for table_key, index_key in (("track_ids", "agent_index"), ("lane_table", "lane_index")):
        if table_key not in arrays or index_key not in arrays:
            continue
        index, size = arrays[index_key], arrays[table_key].shape[0]
        if index.shape[0] != count or (index.ndim != 2):
            raise ValueError(f"{where}: {index_key!r} of shape {index.shape}, expected ({count}, slots)")
        if np.any(index < -1) or np.any(index >= size):
            raise ValueError(f"{where}: {index_key!r} holds an index outside -1 .. {size - 1} (the rows of "
                             f"{table_key!r})")
    if "agent_index" in arrays and np.any(arrays["agent_index"][:, 0] < 0):
        raise ValueError(f"{where}: 'agent_index' has no track id for a target (slot 0)")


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


INDEX = "index.json"


def index_entries(index: Any, where: str) -> dict[str, int]:
    """{file name: samples} of an `index.json` document; ValueError naming `where` and the entry
    for anything else (a name that is no cache file of the folder, a count that is no int >= 0)."""
    if not isinstance(index, dict):
        raise ValueError(f"{where}: expected a JSON object {{cache file name: samples}}")
    for name, samples in index.items():
        if not isinstance(samples, int) or isinstance(samples, bool) or samples < 0:
            raise ValueError(f"{where}: entry {name!r} is {samples!r}; expected a number of samples (an int >= 0)")
        if not name.endswith(".npz") or "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"{where}: entry {name!r} is not the name of a cache file in the folder")
    return dict(index)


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


__all__ = ["DTYPES", "FILE_KEYS", "FORMAT_VERSION", "INDEX", "READABLE_VERSIONS", "check_values", "count_samples",
           "count_without_future", "index_entries", "load_cache_file", "load_samples", "sample_arrays", "save_samples",
           "slot_ids"]

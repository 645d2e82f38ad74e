"""Encoded samples on disk: one file per scenario, written atomically, resumable, in parallel.

    encode_dataset(source, out, config, options, workers=8)

walks `source` (`sources.discover`, streamed), and for each scenario, log or CSV writes
`out/<key>.npz` holding all of that item's samples. Scaling to the full datasets:

- one file per item, written to `out/.<key>.npz.tmp-<host>-<pid>` and renamed into place
  (`os.replace`, atomic on one filesystem): a file that exists is complete (against an
  interrupted or killed run; there is no fsync, so not against a power cut). An interrupted
  run is resumed by running the same command again: existing files are skipped without being
  opened; stale temporaries (this host's whose process is gone, anyone's older than an hour)
  are removed, those of runs still writing into the folder (other shards) are not.
- `out/manifest.json` records the format version, the model Config and the EncodingOptions.
  Encoding into a folder made with different settings raises ValueError instead of mixing
  samples of two encodings.
- parallel over processes (concurrent.futures.ProcessPoolExecutor), at most 4 items per worker
  in flight, so memory stays that of a few scenarios whatever the dataset size; each worker
  loads its own inputs and writes its own file, and only a small summary comes back. Samples
  go one at a time into the file's arrays (`SceneEncoder.iter_samples`), so a worker holds
  one scene and its stored arrays, not every sample of it in float64 as well.
- a progress bar (tqdm) over items, with samples so far.
- a bad item (ValueError and the like from a loader) does not stop the run: it is recorded in
  `out/failures.jsonl` with its error, writes no file (so the next run retries it), and the
  report counts it; `strict=True` stops at the first one instead.
- `limit` / `shard=(i, n)` select a subset (`sources.select`).
- at the end `out/index.json` lists every complete file and its sample count, which
  `dataset.EncodedDataset` uses instead of opening every file.

File format (numpy .npz, read with allow_pickle=False; no pickled objects anywhere):

    agents (S, N, T_h, 5), lanes (S, L, W, 3), future (S, T_f, 2)   float32 (or float64: `dtype`)
    agents_mask (S, N), lanes_mask (S, L)                          bool
    lane_attributes (S, L, 3)                                      int8 (-1 .. 2)
    origin (S, 2), heading (S,)                                    float64, the frame in the city
    current_step (S,)                                              int64
    track_ids (A,), lane_table (M,)                                unicode: the ids used in this file
    agent_index (S, N), lane_index (S, L)                          int32 rows of those tables, -1 padding
                                                                   (slot 0 of agent_index is the target)
    meta ()                                                        unicode JSON: format_version,
                                                                   key, kind, path, scene_id, source,
                                                                   city, config, options
float32 stores positions to about 4 micrometres at 50 m; use float64 to keep them exact.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import Config

from .encoding import INPUT_KEYS, EncodingOptions, Sample, SceneEncoder
from .sources import SourceItem, discover, load_item, select

FORMAT_VERSION = 1
STALE_TMP_SECONDS = 3600.0
_HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
_TMP_NAME = re.compile(r"\..+\.tmp-(?:(?P<host>[A-Za-z0-9_]+)-)?(?P<pid>[0-9]+)")
DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class EncodeSettings:
    """Everything a worker needs to turn an item into a cache file (picklable)."""

    config: Config
    options: EncodingOptions
    dtype: str = "float32"
    compress: bool = False
    av1_map: str | None = None
    allow_empty_map: bool = False
    on_bad_lane: str = "error"

    def manifest(self) -> dict[str, Any]:
        return {"format_version": FORMAT_VERSION, "config": self.config.to_dict(), "options": self.options.to_dict(),
                "dtype": self.dtype, "allow_empty_map": self.allow_empty_map, "on_bad_lane": self.on_bad_lane,
                "av1_map": self.av1_map}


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
    out = {key: np.zeros((count,) + shapes[key], dtype=types.get(key, np.dtype(dtype))) for key in INPUT_KEYS}
    out["origin"] = np.zeros((count, 2), dtype=np.float64)
    out["heading"] = np.zeros(count, dtype=np.float64)
    out["current_step"] = np.zeros(count, dtype=np.int64)
    agent_ids, lane_ids = [], []
    for k, s in enumerate(samples):
        if k >= count:
            raise ValueError(f"sample_arrays: more than the {count} samples announced")
        for key in INPUT_KEYS:
            out[key][k] = getattr(s, key)
        out["origin"][k], out["heading"][k], out["current_step"][k] = s.origin, s.heading, s.current_step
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
    so a run never removes the temporary of another run in progress (`_clean_tmp`)."""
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
    """(arrays, meta) of a cache file. Never unpickles; checks the format version."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable cache file ({exc})") from None
    meta = json.loads(str(arrays.pop("meta"))) if "meta" in arrays else {}
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: cache format version {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
    missing = [k for k in INPUT_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    return arrays, meta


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
        agent_ids, lane_ids = slot_ids(arrays, k)
        out.append(Sample(
            agents=arrays["agents"][k], agents_mask=arrays["agents_mask"][k], lanes=arrays["lanes"][k],
            lane_attributes=arrays["lane_attributes"][k].astype(np.int64), lanes_mask=arrays["lanes_mask"][k],
            future=arrays["future"][k], scene_id=meta.get("scene_id", ""), source=meta.get("source", ""),
            target_id=agent_ids[0], current_step=int(arrays["current_step"][k]),
            origin=arrays["origin"][k], heading=float(arrays["heading"][k]), agent_ids=agent_ids, lane_ids=lane_ids))
    return out


@dataclass
class ItemResult:
    key: str
    path: str
    samples: int = 0
    seconds: float = 0.0
    error: str | None = None
    skipped: bool = False


def encode_item(item: SourceItem, out_dir: str, settings: EncodeSettings) -> ItemResult:
    """Load, encode and write one item (runs in a worker). Bad input becomes `error`."""
    start = time.perf_counter()
    result = ItemResult(item.key, item.path)
    try:
        scene = load_item(item, settings.config, av1_map=settings.av1_map, allow_empty_map=settings.allow_empty_map,
                          on_bad_lane=settings.on_bad_lane)
        encoder = SceneEncoder(scene, settings.config, settings.options)
        pairs = encoder.selection()
        meta = {"key": item.key, "kind": item.kind, "path": item.path, "scene_id": scene.scene_id,
                "source": scene.source, "city": scene.city, "config": settings.config.to_dict(),
                "options": settings.options.to_dict()}
        save_samples(Path(out_dir) / f"{item.key}.npz", encoder.iter_samples(pairs), settings.config, meta=meta,
                     dtype=settings.dtype, compress=settings.compress, count=len(pairs))
        result.samples = len(pairs)
    except (ValueError, FileNotFoundError, OSError, KeyError) as exc:
        result.error = f"{type(exc).__name__}: {exc}"
    result.seconds = time.perf_counter() - start
    return result


@dataclass
class EncodeReport:
    out_dir: str
    items: int = 0
    encoded: int = 0
    skipped: int = 0
    failed: int = 0
    samples: int = 0
    seconds: float = 0.0
    workers: int = 1
    failures: list[tuple[str, str]] = field(default_factory=list)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        return (f"{self.items} items: {self.encoded} encoded, {self.skipped} already done, {self.failed} failed; "
                f"{self.samples} samples in {self.seconds:.2f} s ({self.samples_per_second:.0f} samples/s, "
                f"{self.workers} worker{'s' if self.workers != 1 else ''}) -> {self.out_dir}")


def write_text_atomic(path: Path, text: str) -> None:
    """Write `path` through a temporary file in the same folder and an atomic rename."""
    tmp = temporary_name(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _check_manifest(out: Path, settings: EncodeSettings) -> None:
    path = out / "manifest.json"
    want = settings.manifest()
    if path.exists():
        try:
            have = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{path}: not a readable manifest ({exc}); delete the folder or encode into a new "
                             f"one") from None
        if not isinstance(have, dict) or have != want:
            have = have if isinstance(have, dict) else {}
            diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise ValueError(f"{out}: already holds samples encoded with different settings ({diff}); encode into a "
                             f"new folder, or delete this one")
    else:
        write_text_atomic(path, json.dumps(want, indent=2, sort_keys=True))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _clean_tmp(out: Path, stale_seconds: float = STALE_TMP_SECONDS) -> int:
    """Remove the temporaries of runs that ended without renaming them: those of this host
    whose process is gone, and any older than `stale_seconds` (another machine's, writing into
    a shared folder, say with --shard). Temporaries of runs in progress are left alone."""
    n, now = 0, time.time()
    for entry in os.scandir(out):
        match = _TMP_NAME.fullmatch(entry.name)
        if not match:
            continue
        host, pid = match.group("host"), int(match.group("pid"))
        mine = host is None or host == _HOST  # no host: named before temporaries carried one
        try:
            stale = (mine and not _pid_alive(pid)) or now - entry.stat().st_mtime > stale_seconds
            if stale:
                os.unlink(entry.path)
                n += 1
        except FileNotFoundError:  # renamed or removed meanwhile by its own run
            continue
    return n


def encode_dataset(source: str | Path | Iterable[SourceItem], out_dir: str | Path, config: Config | None = None,
                   options: EncodingOptions | None = None, *, workers: int = 1, limit: int | None = None,
                   shard: tuple[int, int] | None = None, dtype: str = "float32", compress: bool = False,
                   progress: bool = True, strict: bool = False, av1_map: str | None = None,
                   allow_empty_map: bool = False, on_bad_lane: str = "error") -> EncodeReport:
    """Encode every item of `source` (a path, or SourceItems) into `out_dir`, one file each."""
    from tqdm import tqdm

    config = config or Config()
    settings = EncodeSettings(config, options or EncodingOptions(), dtype, compress, av1_map, allow_empty_map,
                              on_bad_lane)
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {DTYPES}, got {dtype!r}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an int >= 1, got {workers!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file; the output is a folder (one cache file per scenario)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission, ...
        raise ValueError(f"{out}: cannot use it as the output folder ({exc.strerror or exc})") from None
    _check_manifest(out, settings)
    _clean_tmp(out)
    items_iter = discover(source) if isinstance(source, (str, Path)) else iter(source)
    items = list(select(items_iter, limit=limit, shard=shard))  # keys only: a few hundred bytes per item
    keys = [item.key for item in items]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})[:3]
        raise ValueError(f"{source}: several items share a cache name {dup}; encode them into separate folders")
    report = EncodeReport(str(out), items=len(items), workers=workers)
    counts: dict[str, int] = {}
    todo = []
    for item in items:
        if (out / f"{item.key}.npz").exists():
            report.skipped += 1
        else:
            todo.append(item)
    bar = tqdm(total=len(items), initial=report.skipped, unit="scene", disable=not progress, dynamic_ncols=True)
    failures = out / "failures.jsonl"
    start = time.perf_counter()

    def record(res: ItemResult) -> None:
        bar.update(1)
        if res.error is not None:
            report.failed += 1
            report.failures.append((res.key, res.error))
            with open(failures, "a") as f:
                f.write(json.dumps({"key": res.key, "path": res.path, "error": res.error}) + "\n")
            if strict:
                raise ValueError(f"{res.path}: {res.error}")
        else:
            report.encoded += 1
            report.samples += res.samples
            counts[f"{res.key}.npz"] = res.samples
            bar.set_postfix(samples=report.samples, refresh=False)

    try:
        if workers == 1:
            for item in todo:
                record(encode_item(item, str(out), settings))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                pending = set()
                queue = iter(todo)
                for item in queue:
                    pending.add(pool.submit(encode_item, item, str(out), settings))
                    if len(pending) >= 4 * workers:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in done:
                            record(fut.result())
                for fut in pending:
                    record(fut.result())
    finally:
        bar.close()
        report.seconds = time.perf_counter() - start
        write_index(out, counts)
    return report


def write_index(out: Path, new_counts: dict[str, int] | None = None) -> dict[str, int]:
    """`out/index.json`: {file name: sample count} for every complete cache file."""
    path = out / "index.json"
    known = json.loads(path.read_text()) if path.exists() else {}
    known.update(new_counts or {})
    index = {}
    for entry in sorted(os.scandir(out), key=lambda e: e.name):
        if entry.name.endswith(".npz") and not entry.name.startswith("."):
            if entry.name not in known:
                with np.load(entry.path, allow_pickle=False) as data:
                    known[entry.name] = int(data["current_step"].shape[0])
            index[entry.name] = int(known[entry.name])
    write_text_atomic(path, json.dumps(index, indent=0, sort_keys=True))
    return index


__all__ = ["DTYPES", "EncodeReport", "EncodeSettings", "FORMAT_VERSION", "ItemResult", "encode_dataset",
           "encode_item", "load_cache_file", "load_samples", "slot_ids", "sample_arrays", "save_samples", "write_index",
           "write_npz_atomic"]

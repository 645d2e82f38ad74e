"""The dataset pipeline: a folder of scenarios, logs or CSVs -> a folder of cache files,
resumable and parallel. (The file format itself is `cache.py`.)

    encode_dataset(source, out, config, options, workers=8)

walks `source` (`sources.discover`, streamed), and for each scenario, log or CSV writes
`out/<key>.npz` holding all of that item's samples (`cache.save_samples`). Scaling to the full
datasets:

- run-level problems stop the run up front, before any item: an output path that is a file,
  a folder that cannot be created or written into, a folder made with other settings, bad
  flags, an `--av1-map` module that cannot be imported. Everything after that concerns one
  item and never stops the run (below).
- one writer: the run holds the folder's lock (`mmtp.spec.files.folder_lock`; the shards of
  one encode, `--shard I/N`, share it, each holding its own shard's), so a second run into
  the same folder is refused, naming the one in progress; the lock of a killed run is taken
  over by the next.
- resumable: every file is written atomically (`mmtp.spec.files.atomic_write`), so a file that
  exists is complete; running the same command again skips existing files without reading
  their data. A file that is in the folder but not in `index.json` (its run was killed
  before writing the index) has its headers read; a damaged one (truncated, byte-flipped by
  something else) is recorded in failures.jsonl and encoded again. Stale temporaries (this
  host's whose process is gone, anyone's older than an hour) are removed, those of runs still
  writing into the folder (other shards) are not.
- `out/manifest.json` records the format version, the model Config and the EncodingOptions.
  Encoding into a folder made with different settings raises ValueError instead of mixing
  samples of two encodings.
- parallel over processes (concurrent.futures.ProcessPoolExecutor), at most 4 items per worker
  in flight, so memory stays that of a few scenarios whatever the dataset size; each worker
  loads its own inputs and writes its own file, and only a small summary comes back. Samples
  go one at a time into the file's arrays (`SceneEncoder.iter_samples`), so a worker holds
  one scene and its stored arrays, not every sample of it in float64 as well. Each worker
  watches its parent and exits when the parent is gone (killed), so no worker outlives a run.
- user code is bounded: each item (its reader, an `--av1-map` factory) has `item_timeout`
  seconds (`mmtp.spec.bounds.deadline`, in the process that runs it); one that runs past it is
  a failure like any other ("did not finish within"), and the run goes on.
- a bad item does not stop the run: any exception while loading, encoding or writing it is
  recorded in `out/failures.jsonl` with the item and the reason, writes no file (so the next
  run retries it), and the report counts it; `strict=True` stops at the first one instead.
  A worker process that dies (a crash in a library, the kernel's OOM killer) breaks the
  pool: the items it may have held are then retried one at a time in a fresh worker, and
  the one whose worker dies again is recorded as "worker process died". A full disk while
  writing (ENOSPC, EDQUOT) or a folder turned read-only (EROFS) is a run-level error: the
  run stops, naming the folder.
- a progress bar (tqdm) over items, with samples so far.
- `limit` / `shard=(i, n)` select a subset (`sources.select`).
- at the end `out/index.json` lists every complete file and its sample count, which
  `dataset.EncodedDataset` uses instead of opening every file (and holds each file to when
  it reads it).
"""

from __future__ import annotations

import errno
import json
import os
import threading
import time
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmtp.spec import Config
from mmtp.spec.bounds import TimeLimitExceeded, deadline

from mmtp.spec.files import (HOST, FolderLocked, append_line, clean_temporaries, folder_lock,
                             read_json, write_json)

from .cache import DTYPES, FORMAT_VERSION, INDEX, count_samples, index_entries, save_samples
from .encoding import EncodingOptions, SceneEncoder
from . import sources
from .sources import SourceItem, check_load_options, discover, load_item, select

MAX_IN_FLIGHT_PER_WORKER = 4
DEFAULT_ITEM_TIMEOUT = 600.0  # seconds: a sensor log of thousands of samples takes well under a minute
ITEM_WORK = "reading and encoding it (its reader, an --av1-map factory included)"  # what an item's limit bounds
_OUTPUT_ERRORS = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
                  errno.EROFS: "the output folder became read-only"}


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
    item_timeout: float | None = DEFAULT_ITEM_TIMEOUT  # seconds an item may take (user code: a map factory, a reader)

    def manifest(self) -> dict[str, Any]:
        return {"format_version": FORMAT_VERSION, "config": self.config.to_dict(), "options": self.options.to_dict(),
                "dtype": self.dtype, "allow_empty_map": self.allow_empty_map, "on_bad_lane": self.on_bad_lane,
                "av1_map": self.av1_map}


@dataclass
class ItemResult:
    key: str
    path: str
    samples: int = 0
    seconds: float = 0.0
    error: str | None = None
    output_problem: str | None = None  # a run-level problem of the output folder (a full disk)


def encode_item(item: SourceItem, out_dir: str, settings: EncodeSettings) -> ItemResult:
    """Load, encode and write one item (runs in a worker). Any exception becomes `error`:
    a bad item is the item's problem, never the run's."""
    start = time.perf_counter()
    result = ItemResult(item.key, item.path)
    try:
        with deadline(settings.item_timeout, ITEM_WORK, "--item-timeout"):  # user code (reader, map): bounded
            scene = load_item(item, settings.config, av1_map=settings.av1_map,
                              allow_empty_map=settings.allow_empty_map, on_bad_lane=settings.on_bad_lane)
            encoder = SceneEncoder(scene, settings.config, settings.options)
            pairs = encoder.selection()
            meta = {"key": item.key, "kind": item.kind, "path": item.path, "scene_id": scene.scene_id,
                    "source": scene.source, "city": scene.city, "config": settings.config.to_dict(),
                    "options": settings.options.to_dict()}
            save_samples(Path(out_dir) / f"{item.key}.npz", encoder.iter_samples(pairs), settings.config, meta=meta,
                         dtype=settings.dtype, compress=settings.compress, count=len(pairs), clean=False)
        result.samples = len(pairs)
    except TimeLimitExceeded as exc:  # the message says what and the flag
        result.error = str(exc)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 -- one item's failure of any kind (a user's
        # --av1-map factory calling sys.exit included) is recorded, and the run goes on; Ctrl-C is not caught
        result.error = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, OSError) and exc.errno in _OUTPUT_ERRORS:
            result.output_problem = _OUTPUT_ERRORS[exc.errno]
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
    damaged: list[str] = field(default_factory=list)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        return (f"{self.items} items: {self.encoded} encoded, {self.skipped} already done, {self.failed} failed; "
                f"{self.samples} samples in {self.seconds:.2f} s ({self.samples_per_second:.0f} samples/s, "
                f"{self.workers} worker{'s' if self.workers != 1 else ''}) -> {self.out_dir}")


def prepare_output(out: Path, settings: EncodeSettings) -> None:
    """The run-level checks of the output folder: creatable, writable, made with these settings."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file; the output is a folder (one cache file per scenario)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission, a symlink loop, ...
        raise ValueError(f"{out}: cannot use it as the output folder ({exc.strerror or exc})") from None
    path = out / "manifest.json"
    want = settings.manifest()
    if path.exists():
        try:
            have = read_json(path, "manifest", kind=None)
        except ValueError as exc:
            raise ValueError(f"{exc}; delete the folder or encode into a new one") from None
        if not isinstance(have, dict) or have != want:
            have = have if isinstance(have, dict) else {}
            diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise ValueError(f"{out}: already holds samples encoded with different settings ({diff}); encode into a "
                             f"new folder, or delete this one")
    try:
        probe = out / f".write-probe-{HOST}-{os.getpid()}"
        with open(probe, "w"):
            pass
        probe.unlink()
        if not path.exists():
            write_json(path, want, sort_keys=True)
    except OSError as exc:  # read-only, no permission, full
        raise ValueError(f"{out}: cannot write into the output folder ({exc.strerror or exc})") from None


def _read_index(out: Path) -> dict[str, int]:
    """The sample counts `out/index.json` records ({} for a damaged index, rebuilt from the files)."""
    try:
        return index_entries(read_json(out / INDEX, "index"), "index") if (out / INDEX).exists() else {}
    except ValueError:
        return {}


def write_index(out: Path, new_counts: dict[str, int] | None = None) -> dict[str, int]:
    """`out/index.json`: {file name: sample count} for every complete cache file. A file not yet
    indexed is counted from its `current_step` array; a damaged one is left out. Shards finishing
    together take turns (a short lock of its own)."""
    for _ in range(200):
        try:
            with folder_lock(out, name=".mmtp-lock-index", what="cache folder index"):
                known = _read_index(out)
                known.update(new_counts or {})
                index = {}
                for entry in sorted(os.scandir(out), key=lambda e: e.name):
                    if entry.name.endswith(".npz") and not entry.name.startswith("."):
                        if entry.name not in known:
                            try:
                                known[entry.name] = count_samples(entry.path)
                            except (ValueError, OSError):
                                continue
                        index[entry.name] = int(known[entry.name])
                write_json(out / INDEX, index, indent=0, sort_keys=True, clean=False)
                return index
        except FolderLocked:
            time.sleep(0.05)
    raise ValueError(f"{out / INDEX}: another shard kept it locked for 10 s")


def _start_worker(parent: int, readers: list) -> None:
    """Worker initializer: the parent's table of readers (one registered at run time reaches a
    worker started by spawn or forkserver too), and exit as soon as the process that started the
    pool is gone (killed with SIGKILL, it cannot tell its workers), instead of waiting for work
    forever."""
    sources.READERS[:] = readers

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="mmtp-parent-watch", daemon=True).start()


def _pool(workers: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, initargs=(os.getpid(), sources.READERS))


def _run_pool(todo: list[SourceItem], out: str, settings: EncodeSettings, workers: int, record) -> None:
    """Every item of `todo` through a pool of `workers`; items whose worker died are retried
    alone, and recorded as failures when their worker dies again."""
    suspects: list[SourceItem] = []
    queue = iter(todo)
    while True:
        broken = False
        with _pool(workers) as pool:
            pending: dict = {}

            def collect(futures) -> None:
                nonlocal broken
                for fut in futures:
                    item = pending.pop(fut)
                    try:
                        record(fut.result())
                    except BrokenProcessPool:
                        broken = True
                        suspects.append(item)

            for item in queue:
                pending[pool.submit(encode_item, item, out, settings)] = item
                if len(pending) >= MAX_IN_FLIGHT_PER_WORKER * workers:
                    done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                    collect(done)
                    if broken:
                        break
            collect(list(pending))
        if not broken:
            break
    for item in suspects:  # one at a time: a death now is this item's
        with _pool(1) as pool:
            try:
                record(pool.submit(encode_item, item, out, settings).result())
            except BrokenProcessPool:
                record(ItemResult(item.key, item.path, error="worker process died while encoding this item "
                                                            "(a crash in a library, or killed by the system)"))


def check_load_options_within(seconds: float | None, **options) -> None:
    """`sources.check_load_options` (user code: each reader's `check_options`, importing an
    `--av1-map` module), made once per run within `seconds` (None or 0: unbounded): past them,
    a ValueError saying so."""
    try:
        with deadline(seconds or None, "checking the load options (each reader's, importing the --av1-map "
                                       "module)", "--item-timeout"):
            check_load_options(**options)
    except TimeLimitExceeded as exc:
        raise ValueError(str(exc)) from None


def encode_dataset(source: str | Path | Iterable[SourceItem], out_dir: str | Path, config: Config | None = None,
                   options: EncodingOptions | None = None, *, workers: int = 1, limit: int | None = None,
                   shard: tuple[int, int] | None = None, dtype: str = "float32", compress: bool = False,
                   progress: bool = True, strict: bool = False, av1_map: str | None = None,
                   allow_empty_map: bool = False, on_bad_lane: str = "error",
                   item_timeout: float | None = DEFAULT_ITEM_TIMEOUT) -> EncodeReport:
    """Encode every item of `source` (a path, or SourceItems) into `out_dir`, one file each;
    each item within `item_timeout` seconds (None: unbounded), or recorded as failed."""
    config = config or Config()
    settings = EncodeSettings(config, options or EncodingOptions(), dtype, compress, av1_map, allow_empty_map,
                              on_bad_lane, item_timeout or None)
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {DTYPES}, got {dtype!r}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers (--workers): expected an int >= 1, got {workers!r}")
    check_load_options_within(item_timeout, av1_map=av1_map, allow_empty_map=allow_empty_map, on_bad_lane=on_bad_lane)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file; the output is a folder (one cache file per scenario)")
    with ExitStack() as held:  # one writer (the shards of one encode each hold their shard)
        try:
            held.enter_context(folder_lock(out, shared=shard is not None, what="cache folder"))
            if shard is not None:
                held.enter_context(folder_lock(out, name=f".mmtp-lock-shard-{shard[0]}-of-{shard[1]}",
                                               what=f"cache folder (shard {shard[0]}/{shard[1]})"))
        except FolderLocked as exc:
            raise FolderLocked(f"{exc} (shards of one encode, --shard I/N, may run together)") from None
        return _encode(source, out, settings, workers=workers, limit=limit, shard=shard, progress=progress,
                       strict=strict)


def _encode(source, out: Path, settings: EncodeSettings, *, workers: int, limit, shard, progress: bool,
            strict: bool) -> EncodeReport:
    """`encode_dataset` once its folder is held."""
    from tqdm import tqdm

    prepare_output(out, settings)
    clean_temporaries(out)
    items_iter = discover(source) if isinstance(source, (str, Path)) else iter(source)
    items = list(select(items_iter, limit=limit, shard=shard))  # keys only: a few hundred bytes per item
    keys = [item.key for item in items]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})[:3]
        raise ValueError(f"{source}: several items share a cache name {dup}; encode them into separate folders")
    report = EncodeReport(str(out), items=len(items), workers=workers)
    failures = out / "failures.jsonl"

    def log_failure(key: str, path: str, error: str) -> None:
        try:
            append_line(failures, json.dumps({"key": key, "path": path, "error": error}))
        except OSError as exc:
            raise ValueError(f"{failures}: cannot record a failure ({exc.strerror or exc})") from None

    indexed = _read_index(out)
    counts: dict[str, int] = {}
    todo = []
    for item in items:
        name = f"{item.key}.npz"
        if not (out / name).exists():
            todo.append(item)
            continue
        if name not in indexed:  # its run ended before writing the index: read its headers
            try:
                counts[name] = count_samples(out / name)
            except (ValueError, OSError) as exc:
                report.damaged.append(name)
                log_failure(item.key, item.path, f"damaged cache file, encoded again: {exc}")
                todo.append(item)
                continue
        report.skipped += 1
    bar = tqdm(total=len(items), initial=report.skipped, unit="scene", disable=not progress, dynamic_ncols=True)
    start = time.perf_counter()

    def record(res: ItemResult) -> None:
        bar.update(1)
        if res.error is not None:
            report.failed += 1
            report.failures.append((res.key, res.error))
            log_failure(res.key, res.path, res.error)
            if res.output_problem is not None:
                raise ValueError(f"{out}: {res.output_problem} ({res.error}); fix it and run again to resume")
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
            _run_pool(todo, str(out), settings, workers, record)
    finally:
        bar.close()
        report.seconds = time.perf_counter() - start
        try:
            write_index(out, counts)
        except OSError:
            pass  # the index is an optimisation: EncodedDataset rebuilds a stale one
    return report


__all__ = ["EncodeReport", "EncodeSettings", "ItemResult", "MAX_IN_FLIGHT_PER_WORKER", "encode_dataset",
           "encode_item", "prepare_output", "write_index"]

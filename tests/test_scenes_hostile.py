"""Hostile input to the scene loaders, the dataset pipeline and `mmtp scenes` (issue 11).

Every class of damaged or wrong-typed file ends in a ValueError naming the file (one line and
exit 2 on the command line), never a crash or a silent wrong value; one bad item never stops
a dataset run; dead workers and a killed parent leave nothing behind. The poisoned files
come from tests/poison.py.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

import poison
from mmtp.cli import main
from mmtp.scenes import pipeline
from mmtp.scenes.argoverse1 import load_argoverse1
from mmtp.scenes.argoverse2 import load_scenario
from mmtp.scenes.cache import load_cache_file
from mmtp.scenes.dataset import EncodedDataset
from mmtp.scenes.encoding import EncodingOptions
from mmtp.scenes.pipeline import encode_dataset
from mmtp.scenes.sensor_logs import load_sensor_log
from mmtp.scenes.sources import SourceItem, discover, load_item, synthetic_items
from mmtp.spec import Config, small_config

CONFIG = small_config()
ALL = EncodingOptions(targets="all")
IN_PROCESS = sorted(set(poison.POISONS) - {"flipped_feather", "float32_overflow"})  # the first would crash pytest


def mmtp(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mmtp", *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def quick(tmp_path: Path) -> list[str]:
    """Encode flags for speed: the small config, two samples per item."""
    return ["--config", str(_config_file(tmp_path)), "--max-samples-per-scene", "2"]


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The stderr of a failed command: one line, no traceback."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("kind", IN_PROCESS)
def test_each_poisoned_item_is_a_value_error_naming_its_file(tmp_path, kind):
    item, message = poison.POISONS[kind](tmp_path)
    with pytest.raises(ValueError) as info:
        load_item(next(discover(item)), CONFIG, allow_empty_map=True)
    assert message in str(info.value) and str(item) in str(info.value), str(info.value)


def test_a_byte_flipped_feather_is_a_named_error_in_one_process_and_with_workers(tmp_path):
    item, message = poison.poison_flipped_feather(tmp_path / "src")
    proc = mmtp("scenes", "inspect", str(item))  # converted unvalidated, this was SIGSEGV
    assert proc.returncode == 2 and message in one_line_error(proc)
    good = poison.good_items(tmp_path / "src")
    proc = mmtp("scenes", "encode", str(tmp_path / "src"), str(tmp_path / "out"), "--workers", "2", "--no-progress",
                "--allow-empty-map", *quick(tmp_path))  # was BrokenProcessPool
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    failures = [json.loads(line) for line in (tmp_path / "out" / "failures.jsonl").read_text().splitlines()]
    assert [f["key"] for f in failures] == ["sensor_log-flipped-feather"] and message in failures[0]["error"]
    assert len(list((tmp_path / "out").glob("*.npz"))) == len(good)


def test_a_float32_cache_refuses_values_float32_cannot_hold(tmp_path):
    item, message = poison.poison_float32_overflow(tmp_path / "src")
    report = encode_dataset(item, tmp_path / "f32", CONFIG, progress=False)
    assert report.failed == 1 and message in report.failures[0][1] and not list((tmp_path / "f32").glob("*.npz"))
    report = encode_dataset(item, tmp_path / "f64", CONFIG, dtype="float64", progress=False)
    assert report.encoded == 1
    arrays, _ = load_cache_file(next((tmp_path / "f64").glob("*.npz")))
    assert np.all(np.isfinite(arrays["lanes"])) and np.abs(arrays["lanes"]).max() > np.finfo(np.float32).max


def test_a_dataset_with_one_poisoned_item_of_each_kind_writes_every_good_item_and_lists_every_bad_one(tmp_path):
    src = tmp_path / "src"
    good = [Path(p) for p in poison.good_items(src)]
    bad = {kind: fn(src) for kind, fn in poison.POISONS.items()}
    factory, csvs = poison.dying_map_items(tmp_path)
    for city, path in csvs.items():
        os.replace(path, src / path.name)
    out = tmp_path / "out"
    proc = mmtp("scenes", "encode", str(src), str(out), "--workers", "2", "--no-progress", "--allow-empty-map",
                "--av1-map", factory, *quick(tmp_path), env={"PYTHONPATH": str(tmp_path)}, timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    written = sorted(p.stem for p in out.glob("*.npz"))
    want = sorted(next(discover(p)).key for p in good + [src / "city-pit.csv"])
    assert written == want
    failures = {f["key"]: f for f in map(json.loads, (out / "failures.jsonl").read_text().splitlines())}
    expected = {next(discover(item)).key: message for item, message in bad.values()}
    expected["argoverse1-city-die"] = "worker process died"
    expected["argoverse1-city-raise"] = "RuntimeError: this map factory fails for city RAISE"
    assert sorted(failures) == sorted(expected)
    for key, message in expected.items():
        assert message in failures[key]["error"], (key, failures[key]["error"])
    index = json.loads((out / "index.json").read_text())
    assert sorted(index) == [f"{k}.npz" for k in want]


@pytest.mark.parametrize("error", [MemoryError("no memory for this item"), RecursionError("too deep"),
                                   RuntimeError("a library bug"), KeyError("missing"), SystemError("odd"),
                                   SystemExit("a map factory called sys.exit")])
def test_any_exception_from_one_item_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch, error):
    items = synthetic_items(4, seed=1)
    real = pipeline.load_item

    def load(item, *args, **kwargs):
        if item == items[1]:
            raise error
        return real(item, *args, **kwargs)

    monkeypatch.setattr(pipeline, "load_item", load)
    report = encode_dataset(items, tmp_path, CONFIG, ALL, progress=False)
    assert (report.encoded, report.failed) == (3, 1)
    assert report.failures == [(items[1].key, f"{type(error).__name__}: {error}")]
    logged = json.loads((tmp_path / "failures.jsonl").read_text())
    assert logged["key"] == items[1].key and type(error).__name__ in logged["error"]
    assert sorted(p.stem for p in tmp_path.glob("*.npz")) == sorted(i.key for i in items if i != items[1])


def test_run_level_errors_stop_the_run_up_front(tmp_path):
    for spec, message in (("no_such_module_here:factory", "cannot import 'no_such_module_here'"),
                          ("json:no_such_name", "json:no_such_name is not a callable"), ("nocolon", "module:factory")):
        with pytest.raises(ValueError, match=message):
            encode_dataset(synthetic_items(2), tmp_path / "out", CONFIG, av1_map=spec, progress=False)
        assert not (tmp_path / "out").exists()  # refused before the folder was made
    for workers in (0, True, 1.5):
        with pytest.raises(ValueError, match="workers \\(--workers\\): expected an int >= 1"):
            encode_dataset(synthetic_items(2), tmp_path / "out", CONFIG, workers=workers, progress=False)


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    config = tmp_path / "config.json"
    config.write_text(Config().to_json())
    proc = subprocess.Popen([sys.executable, "-m", "mmtp", "scenes", "encode", "synthetic", str(tmp_path / "out"),
                             "--synthetic", "500", "--workers", "2", "--no-progress", "--targets", "all",
                             "--steps", "all", "--config", str(config)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and proc.poll() is None:
        workers = poison.children(proc.pid)
        if len(workers) >= 2 and list((tmp_path / "out").glob("*.npz")):
            break
        time.sleep(0.05)
    assert proc.poll() is None and len(workers) >= 2, "the run ended before its workers could be seen"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 15
    while any(poison.alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [w for w in workers if poison.alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their killed parent"


def test_symlink_loops_under_an_input_folder_are_walked_once(tmp_path, capsys):
    src = tmp_path / "src"
    good = poison.good_items(src / "deeper")
    (src / "deeper" / "up").symlink_to("..")  # back to src: a loop
    (src / "itself").symlink_to("itself")  # ELOOP
    (src / "dangling").symlink_to("nowhere")
    (src / "loop.csv").symlink_to("loop.csv")  # a looping "CSV": an item that fails by name
    keys = [item.key for item in discover(src)]
    # the looping "CSV" has no file behind it, so it is named by the link
    assert sorted(keys) == sorted([next(discover(p)).key for p in good] + ["argoverse1-loop.csv"])
    assert main(["scenes", "encode", str(src), str(tmp_path / "out"), "--no-progress", "--allow-empty-map",
                 *quick(tmp_path)]) == 1
    assert "Traceback" not in capsys.readouterr().err
    failure = json.loads((tmp_path / "out" / "failures.jsonl").read_text())
    assert failure["key"] == "argoverse1-loop.csv" and "loop.csv" in failure["error"]


def test_a_read_only_or_full_output_folder_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    real_open = open

    def read_only(path, *args, **kwargs):
        if Path(path).parent == tmp_path / "ro" and args and "w" in args[0]:
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, *args, **kwargs)

    (tmp_path / "ro").mkdir()
    monkeypatch.setattr("builtins.open", read_only)
    assert main(["scenes", "encode", "synthetic", str(tmp_path / "ro"), "--synthetic", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'ro'}: cannot write into the output folder (Read-only file system)" in err, err
    monkeypatch.undo()

    def full(f, **arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    assert main(["scenes", "encode", "synthetic", str(tmp_path / "full"), "--synthetic", "3", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{tmp_path / 'full'}: the disk is full" in err and "Traceback" not in err, err
    assert len((tmp_path / "full" / "failures.jsonl").read_text().splitlines()) == 1  # stopped at the first


def test_resuming_over_a_truncated_cache_file_encodes_it_again(tmp_path, capsys):
    items = synthetic_items(3, seed=2)
    out = tmp_path / "out"
    encode_dataset(items, out, CONFIG, ALL, progress=False)
    (out / "index.json").unlink()  # as if the run had been killed before writing its index
    victim = out / f"{items[1].key}.npz"
    good = victim.read_bytes()
    victim.write_bytes(good[: len(good) // 3])
    report = encode_dataset(items, out, CONFIG, ALL, progress=False)
    assert (report.skipped, report.encoded, report.failed, report.damaged) == (2, 1, 0, [victim.name])
    assert victim.read_bytes() == good  # encoded again, the same bytes
    assert "damaged cache file, encoded again" in (out / "failures.jsonl").read_text()
    victim.write_bytes(good[:100])  # damaged after it was indexed: found when read
    dataset = EncodedDataset(out)
    with pytest.raises(ValueError, match=f"{victim.name}' is"):
        [dataset[k] for k in range(len(dataset))]
    (out / "index.json").unlink()
    assert main(["scenes", "encode", "synthetic:2", str(out), "--synthetic", "3", "--no-progress",
                 "--config", str(_config_file(tmp_path)), "--targets", "all"]) == 0
    assert f"{victim.name}: was damaged (unreadable); encoded again" in capsys.readouterr().err


def _config_file(tmp_path: Path) -> Path:
    path = tmp_path / "small.json"
    path.write_text(CONFIG.to_json())
    return path


def test_absurd_step_ranges_are_refused_before_allocating(tmp_path):
    log = poison.write_sensor_log(poison.scene(3), tmp_path / "log")
    for name in ("annotations.feather", "city_SE3_egovehicle.feather"):
        table = feather.read_table(log / name)
        t = table.column("timestamp_ns").to_numpy().copy()
        t[t == t.max()] = t.min() + 10**10 * 100_000_000  # exactly on the 10 Hz grid, 10^10 steps on
        feather.write_feather(table.set_column(0, "timestamp_ns", pa.array(t)), log / name)
    with pytest.raises(ValueError, match="annotations.feather: the sweep timestamps span 1e\\+10 steps"):
        load_sensor_log(log)
    csv = poison.write_argoverse1_csv(poison.scene(3), tmp_path / "a.csv")
    lines = csv.read_text().splitlines()
    lines[-1] = "1e11," + lines[-1].split(",", 1)[1]
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="a.csv: the TIMESTAMPs span 9.9684e\\+11 steps"):
        load_argoverse1(csv, allow_empty_map=True)


@pytest.mark.parametrize("change, message", [
    (lambda lane: lane["centerline"][1].update(x="1.5"), "point 1 is {'x': '1.5'"),
    (lambda lane: lane["centerline"][1].update(y=None), "point 1 is {'x': "),
    (lambda lane: lane["centerline"].__setitem__(1, [1.0, 2.0]), "point 1 is \\[1.0, 2.0\\]"),
    (lambda lane: lane.update(is_intersection=1), "is_intersection is 1; expected true, false or null"),
    (lambda lane: lane.update(id=True), "lane segment #0 has id True"),
    (lambda lane: lane.update(lane_type=["VEHICLE"]), "lane_type is \\['VEHICLE'\\]"),
])
def test_wrong_typed_map_fields_are_refused_by_name(tmp_path, change, message):
    item = poison._scenario(tmp_path, "s")
    poison._rewrite_map(item, lambda data: change(poison._first_lane(data)))
    with pytest.raises(ValueError, match=message):
        load_scenario(item)


def test_every_byte_of_a_snappy_page_flipped_is_a_named_error_or_a_load(tmp_path):
    item = poison._scenario(tmp_path, "s")
    path = poison._parquet(item)
    original = path.read_bytes()
    outcomes = {"loaded": 0, "refused": 0}
    for k in range(len(original) // 4, len(original) // 4 + 40):
        data = bytearray(original)
        data[k] ^= 0xFF
        path.write_bytes(bytes(data))
        try:
            load_scenario(item)
            outcomes["loaded"] += 1  # parquet pages carry no checksum: a flipped value can pass
        except ValueError as exc:
            assert str(path) in str(exc), str(exc)
            outcomes["refused"] += 1
    assert outcomes["refused"] > 0


def test_cache_items_of_one_run_are_unaffected_by_an_item_that_kills_its_worker(tmp_path, monkeypatch):
    factory, csvs = poison.dying_map_items(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    items = [SourceItem("argoverse1", str(p)) for p in csvs.values()] + synthetic_items(5, seed=3)
    report = encode_dataset(items, tmp_path / "out", CONFIG, ALL, workers=2, av1_map=factory, allow_empty_map=True,
                            progress=False)
    assert (report.encoded, report.failed) == (6, 2)
    assert dict(report.failures)["argoverse1-city-die"].startswith("worker process died")


def test_a_lane_of_1e21_m_is_resampled_within_bounded_memory(tmp_path):
    """Found by the long fuzz run: a boundary point at 2^70 m asked numpy for a point every 2 m
    ("Maximum allowed size exceeded", no file named). The centreline now has at most 10,000 points."""
    from mmtp.scenes.argoverse2 import load_av2_map

    item = poison._scenario(tmp_path, "s")
    poison._rewrite_map(item, lambda data: poison._first_lane(data)["left_lane_boundary"][-1].update(x=2**70))
    lanes = load_av2_map(poison._map(item), centerline_source="boundaries")
    assert max(len(c) for c in lanes.centerlines) == 10_000

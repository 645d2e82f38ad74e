"""Per-scenario cache files (atomic, resumable, parallel, no pickle), the torch Dataset, and the CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from mmtp.cli import main
from mmtp.spec import Config, small_config, validate_batch
from mmtp.scenes import cache as cache_module
from mmtp.spec.files import HOST
from mmtp.scenes.cache import load_cache_file, load_samples, save_samples
from mmtp.scenes.pipeline import encode_dataset
from mmtp.scenes.dataset import EncodedDataset, FileGroupedSampler, SampleDataset, collate
from mmtp.scenes.encoding import EncodingOptions, encode_scene
from mmtp.scenes.sources import SourceItem, detect, discover, parse_shard, select, synthetic_items
from mmtp.scenes.synthetic import generate_scene, synthetic_samples
from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario, write_sensor_log

CONFIG = small_config()
ALL = EncodingOptions(targets="all")


def test_save_and_load_round_trip_without_pickle(tmp_path):
    samples = synthetic_samples(CONFIG, 9, seed=1)
    path = save_samples(tmp_path / "a.npz", samples, CONFIG, meta={"scene_id": "s"}, dtype="float64")
    with np.load(path, allow_pickle=False) as data:  # would raise on any object array
        assert all(data[k].dtype != object for k in data.files)
    back = load_samples(path)
    for a, b in zip(samples, back):
        for key in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask", "future", "origin"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), key
        assert (a.target_id, a.agent_ids, a.lane_ids, a.current_step, a.heading) == (
            b.target_id, b.agent_ids, b.lane_ids, b.current_step, b.heading)
    streamed = load_samples(save_samples(tmp_path / "s.npz", iter(samples), CONFIG, dtype="float64", count=9))
    assert all(np.array_equal(a.lanes, b.lanes) and a.lane_ids == b.lane_ids for a, b in zip(samples, streamed))
    for count in (8, 10):
        with pytest.raises(ValueError, match="announced"):
            save_samples(tmp_path / "t.npz", iter(samples), CONFIG, count=count)
    assert not (tmp_path / "t.npz").exists()
    f32 = load_samples(save_samples(tmp_path / "b.npz", samples, CONFIG))
    assert f32[0].agents.dtype == np.float32 and np.allclose(f32[0].future, samples[0].future, atol=1e-4)
    empty = save_samples(tmp_path / "c.npz", [], CONFIG)
    arrays, _ = load_cache_file(empty)
    assert arrays["agents"].shape == (0, CONFIG.num_agents, CONFIG.history_steps, 5)
    assert load_samples(empty) == []


def test_bad_cache_files_are_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz' is not a readable .npz file"):
        load_cache_file(tmp_path / "junk.npz")
    np.savez(tmp_path / "old.npz", meta=np.array(json.dumps({"format_version": 0})))
    with pytest.raises(ValueError, match="format version 0"):
        load_cache_file(tmp_path / "old.npz")
    np.savez(tmp_path / "obj.npz", agents=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="obj.npz' holds an entry that would need pickle"):
        load_cache_file(tmp_path / "obj.npz")  # pickled objects are never loaded


@pytest.mark.parametrize("damage", ["empty", "truncated", "bit-flipped", "rows"])
def test_damaged_cache_files_are_a_value_error_naming_the_file(tmp_path, damage):
    good = save_samples(tmp_path / "good.npz", encode_scene(generate_scene(3, 20, 8), CONFIG, ALL)[:3], CONFIG)
    data = bytearray(good.read_bytes())
    bad = tmp_path / "bad.npz"
    if damage == "empty":
        bad.write_bytes(b"")
    elif damage == "truncated":
        bad.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "bit-flipped":  # inside the agents array's data: only the zip CRC notices
        arrays, _ = load_cache_file(good)
        k = bytes(data).index(arrays["agents"].tobytes()[:64]) + 17
        data[k] ^= 0x10
        bad.write_bytes(bytes(data))
    else:  # a valid archive whose arrays disagree on the number of samples
        arrays, meta = load_cache_file(good)
        arrays["future"] = arrays["future"][:2]
        np.savez(bad, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(ValueError, match="bad.npz"):
        load_cache_file(bad)
    with pytest.raises(ValueError, match="bad.npz"):
        load_samples(bad)


def test_an_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    def crash(f, **arrays):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(KeyboardInterrupt):
        save_samples(tmp_path / "x.npz", synthetic_samples(CONFIG, 2), CONFIG)
    assert list(tmp_path.iterdir()) == []


def test_encode_dataset_in_parallel_then_resume(tmp_path):
    items = synthetic_items(6, seed=2)
    out = tmp_path / "out"
    report = encode_dataset(items, out, CONFIG, ALL, workers=2, progress=False)
    assert (report.encoded, report.skipped, report.failed) == (6, 0, 0) and report.samples > 6
    files = sorted(p.name for p in out.glob("*.npz"))
    assert files == sorted(f"{i.key}.npz" for i in items)
    index = json.loads((out / "index.json").read_text())
    assert sum(index.values()) == report.samples
    # the same samples as encoding in this process
    direct = encode_scene(generate_scene(int(items[0].name), CONFIG.history_steps + CONFIG.future_steps,
                                         CONFIG.history_steps), CONFIG, ALL)
    cached = load_samples(out / f"{items[0].key}.npz")
    assert [s.target_id for s in cached] == [s.target_id for s in direct]
    assert np.allclose(cached[0].lanes, direct[0].lanes, atol=1e-4)
    # interrupted run: one file missing, a stale temporary left behind
    (out / f"{items[3].key}.npz").unlink()
    (out / f".{items[4].key}.npz.tmp-99999").write_bytes(b"half")
    mtime = os.stat(out / f"{items[0].key}.npz").st_mtime_ns
    again = encode_dataset(items, out, CONFIG, ALL, workers=1, progress=False)
    assert (again.encoded, again.skipped) == (1, 5)
    assert not list(out.glob(".*tmp*")) and os.stat(out / f"{items[0].key}.npz").st_mtime_ns == mtime
    assert json.loads((out / "index.json").read_text()) == index


def cache_contents(folder):
    return {p.name: load_cache_file(p)[0] for p in sorted(folder.glob("*.npz"))}


def assert_same_contents(a, b):
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].keys() == b[name].keys() and all(np.array_equal(a[name][k], b[name][k]) for k in a[name]), name


def test_a_run_interrupted_mid_write_resumes_where_it_stopped(tmp_path, monkeypatch):
    items = synthetic_items(6, seed=4)
    out = tmp_path / "out"
    real_savez, calls = np.savez, []

    def savez(f, **arrays):  # Ctrl-C while the fourth file is half written
        calls.append(1)
        if len(calls) == 4:
            f.write(b"partial")
            raise KeyboardInterrupt
        real_savez(f, **arrays)

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(KeyboardInterrupt):
        encode_dataset(items, out, CONFIG, ALL, workers=1, progress=False)
    monkeypatch.undo()
    done = sorted(f"{i.key}.npz" for i in items[:3])
    assert sorted(p.name for p in out.glob("*.npz")) == done and not list(out.glob(".*tmp*"))
    index = json.loads((out / "index.json").read_text())  # the interrupted run still wrote its index
    assert sorted(index) == done and all(len(load_samples(out / name)) == index[name] for name in done)
    mtimes = {name: os.stat(out / name).st_mtime_ns for name in done}
    again = encode_dataset(items, out, CONFIG, ALL, workers=2, progress=False)
    assert (again.encoded, again.skipped, again.failed) == (3, 3, 0)
    assert {name: os.stat(out / name).st_mtime_ns for name in done} == mtimes  # not rewritten
    fresh = tmp_path / "fresh"
    encode_dataset(items, fresh, CONFIG, ALL, workers=1, progress=False)
    assert_same_contents(cache_contents(out), cache_contents(fresh))
    assert json.loads((out / "index.json").read_text()) == json.loads((fresh / "index.json").read_text())


def test_a_killed_run_resumes(tmp_path):
    out, config_file = tmp_path / "out", tmp_path / "small.json"
    config_file.write_text(CONFIG.to_json())
    proc = subprocess.Popen([sys.executable, "-m", "mmtp", "scenes", "encode", "synthetic", str(out), "--synthetic",
                             "30", "--config", str(config_file), "--targets", "all", "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while len(list(out.glob("*.npz"))) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)  # no finally, no index: whatever it was writing stays half done
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    assert 3 <= len(before) < 30, len(before)
    for name in before:
        load_cache_file(out / name)  # every file there is complete
    items = synthetic_items(30)
    report = encode_dataset(items, out, CONFIG, ALL, progress=False)  # the same settings as the killed command
    assert (report.skipped, report.encoded, report.failed) == (len(before), 30 - len(before), 0)
    assert {name: (out / name).stat().st_mtime_ns for name in before} == before
    assert not list(out.glob(".*tmp*"))
    fresh = tmp_path / "fresh"
    encode_dataset(items, fresh, CONFIG, ALL, progress=False)
    assert_same_contents(cache_contents(out), cache_contents(fresh))


def test_only_stale_temporaries_are_removed(tmp_path):
    encode_dataset(synthetic_items(1), tmp_path, CONFIG, ALL, progress=False)
    host = HOST
    running = tmp_path / f".argoverse2-x.npz.tmp-{host}-{os.getpid()}"  # this very process: in progress
    other = tmp_path / ".argoverse2-y.npz.tmp-otherhost-12"  # another machine's shard, fresh
    old = tmp_path / ".argoverse2-z.npz.tmp-otherhost-13"  # another machine's, two hours old
    gone = subprocess.Popen([sys.executable, "-c", ""])
    gone.wait()
    dead = tmp_path / f".argoverse2-w.npz.tmp-{host}-{gone.pid}"  # a process of this host that has ended
    for path in (running, other, old, dead):
        path.write_bytes(b"half")
    os.utime(old, (time.time() - 7200, time.time() - 7200))
    encode_dataset(synthetic_items(1), tmp_path, CONFIG, ALL, progress=False)
    assert running.exists() and other.exists() and not old.exists() and not dead.exists()


def test_encode_refuses_a_folder_of_other_settings(tmp_path):
    encode_dataset(synthetic_items(1), tmp_path, CONFIG, ALL, progress=False)
    with pytest.raises(ValueError, match="different settings \\(\\['options'\\]\\)"):
        encode_dataset(synthetic_items(1), tmp_path, CONFIG, EncodingOptions(), progress=False)
    with pytest.raises(ValueError, match="different settings \\(\\['config'\\]\\)"):
        encode_dataset(synthetic_items(1), tmp_path, CONFIG.replace(history_steps=9), ALL, progress=False)


def test_bad_items_are_recorded_and_retried_not_fatal(tmp_path):
    src = tmp_path / "src"
    scene = generate_scene(5, 60, 20)
    write_av2_scenario(scene, src / "good", scenario_id="good")
    (src / "bad.csv").parent.mkdir(parents=True, exist_ok=True)
    (src / "bad.csv").write_text("TIMESTAMP,TRACK_ID\n0.0,a\n")
    out = tmp_path / "out"
    report = encode_dataset(src, out, Config(), progress=False, allow_empty_map=True)
    assert (report.encoded, report.failed) == (1, 1)
    failure = json.loads((out / "failures.jsonl").read_text().splitlines()[0])
    assert failure["key"] == "argoverse1-bad" and "missing column(s)" in failure["error"]
    assert not (out / "argoverse1-bad.npz").exists()
    assert encode_dataset(src, out, Config(), progress=False, allow_empty_map=True).failed == 1  # retried
    with pytest.raises(ValueError, match="missing column"):
        encode_dataset(src, tmp_path / "strict", Config(), progress=False, strict=True, allow_empty_map=True)


def test_discovery_and_subsets(tmp_path):
    scene = generate_scene(1, 60, 20)
    write_av2_scenario(scene, tmp_path / "train" / "s1", scenario_id="s1")
    write_av2_scenario(scene, tmp_path / "train" / "s2", scenario_id="s2")
    write_sensor_log(scene, tmp_path / "logs" / "log-a")
    write_argoverse1_csv(scene, tmp_path / "av1" / "17.csv")
    items = list(discover(tmp_path))
    assert [(i.kind, i.key) for i in items] == [
        ("argoverse1", "argoverse1-17"), ("sensor_log", "sensor_log-log-a"),
        ("argoverse2", "argoverse2-s1"), ("argoverse2", "argoverse2-s2")]
    assert detect(tmp_path / "train" / "s1") == "argoverse2" and detect(tmp_path) is None
    assert detect(next((tmp_path / "train" / "s1").glob("*.parquet"))) == "argoverse2"
    assert [i.key for i in select(items, limit=2)] == ["argoverse1-17", "sensor_log-log-a"]
    assert [i.key for i in select(items, shard=(1, 2))] == ["sensor_log-log-a", "argoverse2-s2"]
    assert parse_shard("1/4") == (1, 4)
    for bad in ("4/4", "x", "1/0"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)
    assert [i.path for i in discover("synthetic")] == ["synthetic:0"]
    with pytest.raises(FileNotFoundError):
        list(discover(tmp_path / "missing"))
    out = tmp_path / "out"
    report = encode_dataset(tmp_path, out, Config(), limit=3, progress=False, allow_empty_map=True)
    assert report.items == 3 and report.failed == 0


def test_encoded_dataset_and_collate(tmp_path):
    out = tmp_path / "out"
    encode_dataset(synthetic_items(4, seed=9), out, CONFIG, ALL, progress=False)
    ds = EncodedDataset(out, config=CONFIG)
    expected = [s for f in sorted(out.glob("*.npz")) for s in load_samples(f)]
    assert len(ds) == len(expected)
    for k in (0, len(ds) // 2, len(ds) - 1, -1):
        item, want = ds[k], expected[k]
        assert np.array_equal(item["agents"], want.agents) and item["target_id"] == want.target_id
        assert item["lane_attributes"].dtype == np.int64
    with pytest.raises(IndexError):
        ds[len(ds)]
    batch = collate([ds[k] for k in range(5)])
    assert batch["agents"].dtype == torch.float32 and batch["agents_mask"].dtype == torch.bool
    assert batch["lane_attributes"].dtype == torch.int64 and batch["origin"].dtype == torch.float64
    assert batch["agents"].shape == (5, CONFIG.num_agents, CONFIG.history_steps, 5)
    assert isinstance(batch["scene_id"], list) and len(batch["target_id"]) == 5
    validate_batch({k: v.numpy() for k, v in batch.items() if isinstance(v, torch.Tensor)}, CONFIG,
                   require_future=True)
    sampler = FileGroupedSampler(ds, seed=3)
    order = list(sampler)
    assert sorted(order) == list(range(len(ds)))
    files = [ds.locate(i)[0] for i in order]
    assert all(a == b for a, b in zip(files, sorted(files, key=files.index)))  # each file visited in one run
    loader = DataLoader(ds, batch_size=8, sampler=sampler, collate_fn=collate)
    assert sum(b["agents"].shape[0] for b in loader) == len(ds)
    with pytest.raises(ValueError, match="differ from the config"):
        EncodedDataset(out, config=Config())
    (out / "index.json").unlink()  # without the index: counts by opening the files
    assert len(EncodedDataset(out, in_memory=True)) == len(ds)


def test_sample_dataset_feeds_a_dataloader():
    ds = SampleDataset(synthetic_samples(Config(), 10, seed=4))
    batch = next(iter(DataLoader(ds, batch_size=10, collate_fn=collate)))
    assert batch["future"].shape == (10, 30, 2) and batch["lanes"].shape == (10, 40, 10, 3)
    with pytest.raises(ValueError, match="no items"):
        collate([])


def test_cli_inspect_and_encode_synthetic(tmp_path, capsys):
    assert main(["scenes", "inspect", "synthetic:3"]) == 0
    out = capsys.readouterr().out
    assert "synthetic synthetic-3" in out and "samples (20 history / 30 future steps): 1" in out
    assert main(["scenes", "inspect", "synthetic", "--json", "--windows", "av2", "--targets", "all"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["windows"] == {"history_steps": 50, "future_steps": 60} and summary["samples"] >= 1
    assert main(["scenes", "encode", "synthetic", str(tmp_path / "o"), "--synthetic", "3", "--no-progress",
                 "--targets", "all", "--workers", "2"]) == 0
    assert "3 items: 3 encoded" in capsys.readouterr().out
    assert len(list((tmp_path / "o").glob("*.npz"))) == 3
    assert main(["scenes", "inspect", str(tmp_path / "nothing")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["scenes", "encode", "synthetic", str(tmp_path / "o"), "--synthetic", "3", "--no-progress"]) == 2


@pytest.mark.parametrize("args, message", [
    (["encode", "synthetic", "{tmp}/a-file"], "argument out: .*a-file' is a file; expected a folder"),
    (["encode", "synthetic", "{tmp}/a-file/below"], "argument out: .*a-file' is a file, not a folder"),
    (["encode", "synthetic:abc", "{tmp}/o"], "synthetic:abc: expected synthetic:SEED with an integer seed"),
    (["encode", "synthetic:-1", "{tmp}/o"], "expected a seed >= 0, got -1"),
    (["inspect", "synthetic:-5"], "generate_scene: expected an integer seed >= 0, got -5"),
    (["encode", "synthetic", "{tmp}/o", "--synthetic", "-3"], "argument --synthetic: expected an integer in 1 .. 10000000"),
    (["encode", "synthetic", "{tmp}/o", "--limit", "-1"], "argument --limit: expected an integer >= 0"),
    (["inspect", "synthetic", "--config", "{tmp}/a-file"], "--config: config file .*a-file.*not valid JSON"),
    (["inspect", "synthetic", "--config", "{tmp}/none.json"], "argument --config: no such file: .*none.json"),
    (["inspect", "synthetic", "--config", "{tmp}/torn"], "argument --config: .*torn' is a folder; expected a file"),
    (["inspect", "synthetic", "--config", "{tmp}/list.json"], "--config: config file .*list.json.*expected a JSON object"),
    (["inspect", "synthetic", "--config", "{tmp}/binary.json"], "--config: config file .*binary.json.*cannot be read"),
    (["encode", "synthetic", "{tmp}/torn", "--synthetic", "1"], "manifest .*torn/manifest.json': not valid JSON"),
])
def test_cli_bad_paths_and_values_are_exit_code_2_with_a_message(tmp_path, capsys, args, message):
    import re

    (tmp_path / "a-file").write_text("not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "binary.json").write_bytes(bytes(range(256)))
    (tmp_path / "torn").mkdir()
    (tmp_path / "torn" / "manifest.json").write_text('{"format_version": 1, "con')  # a write cut short
    assert main(["scenes"] + [a.format(tmp=tmp_path) for a in args] + (["--no-progress"] if args[0] == "encode"
                                                                      else [])) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err, err


def test_cli_encode_exit_code_reports_failures(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    (src / "bad.csv").write_text("TIMESTAMP\n0\n")
    assert main(["scenes", "encode", str(src), str(tmp_path / "o"), "--no-progress"]) == 1
    assert "failed argoverse1-bad" in capsys.readouterr().err


def test_cache_module_never_imports_torch():
    code = ("import sys, mmtp.scenes, mmtp.scenes.cache, mmtp.scenes.cli; "
            "assert 'torch' not in sys.modules and 'pyarrow' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert cache_module.FORMAT_VERSION == 2 and cache_module.READABLE_VERSIONS == (1, 2)
    assert SourceItem("synthetic", "synthetic:5").key == "synthetic-5"

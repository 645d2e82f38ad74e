"""Per-scenario cache files (atomic, resumable, parallel, no pickle), the torch Dataset, and the CLI."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from mmtp.cli import main
from mmtp.reference import Config, small_config, validate_batch
from mmtp.scenes import cache as cache_module
from mmtp.scenes.cache import encode_dataset, load_cache_file, load_samples, save_samples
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
    f32 = load_samples(save_samples(tmp_path / "b.npz", samples, CONFIG))
    assert f32[0].agents.dtype == np.float32 and np.allclose(f32[0].future, samples[0].future, atol=1e-4)
    empty = save_samples(tmp_path / "c.npz", [], CONFIG)
    arrays, _ = load_cache_file(empty)
    assert arrays["agents"].shape == (0, CONFIG.num_agents, CONFIG.history_steps, 5)
    assert load_samples(empty) == []


def test_bad_cache_files_are_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable cache file"):
        load_cache_file(tmp_path / "junk.npz")
    np.savez(tmp_path / "old.npz", meta=np.array(json.dumps({"format_version": 0})))
    with pytest.raises(ValueError, match="format version 0"):
        load_cache_file(tmp_path / "old.npz")
    np.savez(tmp_path / "obj.npz", agents=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="not a readable cache file"):
        load_cache_file(tmp_path / "obj.npz")  # pickled objects are never loaded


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
    (["encode", "synthetic", "{tmp}/a-file"], "is a file; the output is a folder"),
    (["encode", "synthetic", "{tmp}/a-file/below"], "cannot use it as the output folder"),
    (["encode", "synthetic:abc", "{tmp}/o"], "synthetic:abc: expected synthetic:SEED with an integer seed"),
    (["encode", "synthetic", "{tmp}/o", "--synthetic", "-3"], "--synthetic: expected a number of scenes >= 1"),
    (["encode", "synthetic", "{tmp}/o", "--limit", "-1"], "--limit.*expected None or an int >= 0"),
    (["inspect", "synthetic", "--config", "{tmp}/a-file"], "--config .*a-file: not a model configuration in JSON"),
    (["inspect", "synthetic", "--config", "{tmp}/none.json"], "--config .*none.json: cannot read it"),
    (["encode", "synthetic", "{tmp}/torn", "--synthetic", "1"], "torn/manifest.json: not a readable manifest"),
])
def test_cli_bad_paths_and_values_are_exit_code_2_with_a_message(tmp_path, capsys, args, message):
    import re

    (tmp_path / "a-file").write_text("not json")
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
    import subprocess
    import sys

    code = ("import sys, mmtp.scenes, mmtp.scenes.cache, mmtp.scenes.cli; "
            "assert 'torch' not in sys.modules and 'pyarrow' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert cache_module.FORMAT_VERSION == 1
    assert SourceItem("synthetic", "synthetic:5").key == "synthetic-5"

"""Predicting where the future is unknown.

- Samples without a future: which targets the encoder takes (against the brute-force rule),
  a scene that ends at its present, `--split test`, the challenge's targets (focal, scored).
- Every sample kind (with and without a future, and both in one file) round-trips through the
  cache format and the consolidated layout, old versions still read; datasets, stacking and
  evaluation keep the kinds apart (evaluation refuses, naming the folder).
- A test-split-like folder (a scenario truncated to its observed steps, a sensor log cut at a
  step) encodes, predicts and writes a parquet that av2's own reader reads back identically
  (where av2 imports; the documented schema otherwise), in the city frame to 1e-6 m, scored
  against the truncated-off ground truth. Synthetic sources always, the shared data where set.
- Logs: one prediction per (track, step) in JSON lines; in a parquet, refused naming
  --latest-per-track, which keeps each track's latest step.
- The `Predictor` on a scene built from NumPy arrays gives the command line's output on the
  same scene, refuses a bad scene naming the field, runs in inference mode on reused buffers.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
import torch

from mmtp.cli import main
from mmtp.scenes import (EncodingOptions, SceneEncoder, encode_scene, generate_scene, load_samples, load_scenario,
                         load_sensor_log, save_samples, scene_from_arrays, stack_samples)
from mmtp.scenes.cache import load_cache_file
from mmtp.scenes.consolidated import ConsolidatedDataset, consolidate
from mmtp.scenes.dataset import EncodedDataset, SampleDataset, collate
from mmtp.scenes.lanes import turn_direction
from mmtp.scenes.writers import write_av2_scenario, write_sensor_log
from mmtp.spec import init_weights, save_weights, small_config, validate_batch
from mmtp.spec.schema import SAMPLE_MIN_ADE, SAMPLE_MIN_FDE
from mmtp.torch_impl import Predictor
from mmtp.torch_impl.training import evaluate_predictors, latest_per_track, write_submission
from mmtp.torch_impl.training.evaluate import score
from mmtp.torch_impl.training.predict import strictly_decreasing

pytestmark = pytest.mark.filterwarnings("ignore:The inplace keyword")  # av2's own reader, under pandas 3

SMALL_AV2 = small_config().with_windows("av2")  # 50 observed steps, 60 predicted, 3 modes
T_H, T_F = SMALL_AV2.history_steps, SMALL_AV2.future_steps

try:  # av2 installs with `pip install --no-deps av2` beside pandas and universal_pathlib
    from av2.datasets.motion_forecasting.eval.metrics import compute_ade, compute_fde
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission
except ImportError:
    ChallengeSubmission = None


# ---- test-split-like folders -------------------------------------------------------------------
def truncate_scenario(folder: Path, root: Path) -> Path:
    """The scenario as the test split ships it: only its observed rows (steps 0 .. 49)."""
    out = root / folder.name
    out.mkdir(parents=True)
    parquet = next(folder.glob("scenario_*.parquet"))
    table = pq.read_table(parquet)
    pq.write_table(table.filter(pc.field("observed")), out / parquet.name)
    shutil.copy(next(folder.glob("log_map_archive_*.json")), out)
    return out


def cut_sensor_log(folder: Path, root: Path, step: int) -> Path:
    """The log up to its `step`-th annotated sweep: what a test split would hold of it."""
    out = root / folder.name
    out.mkdir(parents=True)
    annotations = feather.read_table(folder / "annotations.feather")
    sweeps = np.unique(annotations["timestamp_ns"].to_numpy())
    last = int(sweeps[step])
    feather.write_feather(annotations.filter(pc.less_equal(annotations["timestamp_ns"], last)),
                          out / "annotations.feather")
    poses = feather.read_table(folder / "city_SE3_egovehicle.feather")
    feather.write_feather(poses.filter(pc.less_equal(poses["timestamp_ns"], last)), out / "city_SE3_egovehicle.feather")
    shutil.copytree(folder / "map", out / "map")
    return out


def _scored(folder: Path, scored: list[str]) -> None:
    """Rewrite object_category: the focal track 3, `scored` 2, every other track 1 (unscored)."""
    parquet = next(folder.glob("scenario_*.parquet"))
    d = pq.read_table(parquet).to_pydict()
    d["object_category"] = [3 if t == f else 2 if t in scored else 1 for t, f in zip(d["track_id"], d["focal_track_id"])]
    pq.write_table(pa.table(d), parquet)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: on a shared 2-core machine more are many times slower (docs/training.md)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """Canonical weights of the small model with Argoverse 2 windows (`mmtp predict` reads them)."""
    path = tmp_path_factory.mktemp("weights") / "w.npz"
    save_weights(path, init_weights(SMALL_AV2, seed=3), SMALL_AV2)
    (path.parent / "small_av2.json").write_text(SMALL_AV2.to_json())
    return path


@pytest.fixture(scope="module")
def synthetic_sources(tmp_path_factory):
    """A synthetic scenario (110 steps, present 49) and a synthetic sensor log (130 steps), in full."""
    root = tmp_path_factory.mktemp("full")
    scene = generate_scene(3, 110, T_H)
    write_av2_scenario(scene, root / "scenarios" / scene.scene_id)
    eligible = [scene.tracks.ids[a] for a in np.flatnonzero(SceneEncoder(scene, SMALL_AV2).eligible()[:, 49])]
    _scored(root / "scenarios" / scene.scene_id, [t for t in eligible if t != scene.focal_id][:2])
    write_sensor_log(generate_scene(4, 130, T_H), root / "logs" / "log-4")
    return {"scenario": root / "scenarios" / scene.scene_id, "log": root / "logs" / "log-4", "log_cut": 60}


def _argoverse2_dir() -> Path:
    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set: the real Argoverse 2 samples are absent on this machine")
    return Path(value)


def _sources(kind: str, synthetic_sources) -> dict:
    if kind == "synthetic":
        return synthetic_sources
    data = _argoverse2_dir()
    return {"scenario": next((data / "scenarios").iterdir()),
            "log": data / "sensor_logs" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede", "log_cut": 90}


# ---- which samples ---------------------------------------------------------------------------
def test_eligibility_with_and_without_a_future_is_the_brute_force_rule():
    config = small_config()  # 8 history steps, 6 future
    scene = generate_scene(5, 40, 8)
    rng = np.random.default_rng(0)
    scene.tracks.present &= rng.random(scene.tracks.present.shape) > 0.08  # gaps everywhere
    present, (a_n, t_n) = scene.tracks.present, scene.tracks.present.shape
    for future in ("none", "required"):
        encoder = SceneEncoder(scene, config, EncodingOptions(future=future))
        got = encoder.eligible()
        for a in range(a_n):
            for c in range(t_n):
                history = c - 7 >= 0 and present[a, c - 7: c + 1].all()
                ahead = c + 6 < t_n and present[a, c + 1: c + 7].all()
                want = bool(history and (future == "none" or ahead))
                assert got[a, c] == want, (future, a, c)
                assert (encoder.why_not(a, c) is None) == want, (future, a, c, encoder.why_not(a, c))
        for sample in encoder.iter_samples([(a, c) for a, c in np.argwhere(got)[:20]]):
            assert (sample.future is None) == (future == "none") and sample.has_future == (future == "required")


def test_a_scene_that_ends_at_its_present_encodes_without_a_future(tmp_path, synthetic_sources):
    full = load_scenario(synthetic_sources["scenario"])
    test = load_scenario(truncate_scenario(synthetic_sources["scenario"], tmp_path))
    assert full.has_future and not test.has_future
    assert test.tracks.num_steps == 50 and test.default_current_step == 49 and len(full.scored_ids) == 2
    assert test.scored_ids == full.scored_ids
    (sample,) = encode_scene(test, SMALL_AV2)  # "auto": the focal track at 49, no future
    (with_future,) = encode_scene(full, SMALL_AV2)
    assert sample.future is None and sample.target_id == full.focal_id and sample.current_step == 49
    for key in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask", "origin"):
        assert np.array_equal(getattr(sample, key), getattr(with_future, key)), key  # the observed part only
    scored = encode_scene(test, SMALL_AV2, EncodingOptions(targets="scored"))
    assert [s.target_id for s in scored] == [full.focal_id, *full.scored_ids]
    with pytest.raises(ValueError, match="has no future.*--split test"):
        encode_scene(test, SMALL_AV2, EncodingOptions(future="required"))
    # --split test on the full scenario: the same samples, its recorded future ignored
    (split_test,) = encode_scene(full, SMALL_AV2, EncodingOptions(future="none", steps="present"))
    assert split_test.future is None and np.array_equal(split_test.agents, sample.agents)


def test_split_test_on_a_log_takes_every_target_at_its_last_step(tmp_path, synthetic_sources):
    log = cut_sensor_log(synthetic_sources["log"], tmp_path / "test", synthetic_sources["log_cut"])
    scene = load_sensor_log(log)
    assert scene.tracks.num_steps == synthetic_sources["log_cut"] + 1 and scene.has_future  # nothing says it ends
    assert main(["scenes", "encode", str(log), str(tmp_path / "c"), "--config", "small",
                 "--windows", "av2", "--split", "test", "--no-progress"]) == 0
    samples = load_samples(next((tmp_path / "c").glob("*.npz")))
    eligible = SceneEncoder(scene, SMALL_AV2, EncodingOptions(future="none")).eligible()[:, -1]
    assert sorted(s.target_id for s in samples) == sorted(scene.tracks.ids[a] for a in np.flatnonzero(eligible))
    assert all(s.future is None and s.current_step == scene.tracks.num_steps - 1 for s in samples) and samples
    assert main(["scenes", "encode", str(log), str(tmp_path / "v"), "--config", "small", "--windows", "av2",
                 "--split", "val", "--steps", "present", "--no-progress"]) == 0
    assert EncodedDataset(tmp_path / "v").counts.sum() == 0  # at its last step no target has a future to require


def test_an_argoverse1_test_sequence_ends_at_its_present(tmp_path):
    from mmtp.scenes import load_argoverse1
    from mmtp.scenes.writers import write_argoverse1_csv

    scene = generate_scene(6, 20, 20)  # the Argoverse 1 test split: 2 s observed, nothing after
    csv = write_argoverse1_csv(scene, tmp_path / "1.csv")
    test = load_argoverse1(csv, scene.lane_map)
    assert not test.has_future and test.default_current_step == 19
    (sample,) = encode_scene(test, small_config().with_windows("paper"))
    assert sample.future is None and sample.current_step == 19 and sample.target_id == test.focal_id


def test_a_reader_of_a_source_without_a_future_is_one_registry_line(tmp_path, synthetic_sources):
    """A test-split reader: a module's Reader(has_future=False) and register_reader; its scenes
    (here full scenarios, in folders named *-now) encode without a future at their present."""
    from mmtp.scenes import Reader, argoverse2, register_reader, sources
    from mmtp.scenes.sources import discover, load_item

    saved = list(sources.READERS)
    try:
        register_reader(Reader(kind="argoverse2_now", description="an Argoverse 2 scenario held at its present",
                               load=argoverse2._load_item, folder_item=_now_folder, has_future=False),
                        before="argoverse2")
        folder = tmp_path / "x-now"
        shutil.copytree(synthetic_sources["scenario"], folder)
        (item,) = discover(tmp_path)
        scene = load_item(item, SMALL_AV2)
        assert item.kind == "argoverse2_now" and not scene.has_future and scene.tracks.num_steps == 110
        (sample,) = encode_scene(scene, SMALL_AV2)
        assert sample.future is None and sample.current_step == 49
    finally:
        sources.READERS[:] = saved


def _now_folder(folder: Path) -> bool:
    from mmtp.scenes.argoverse2 import is_scenario_folder

    return folder.name.endswith("-now") and is_scenario_folder(folder)


# ---- the cache, the consolidated layout, datasets ----------------------------------------------
def _kinds(synthetic_sources, tmp_path):
    """Samples of both kinds from the same scenes: with a future, without, both in one list."""
    full = load_scenario(synthetic_sources["scenario"])
    options = EncodingOptions(targets="all", steps="all", step_stride=7)
    with_future = encode_scene(full, SMALL_AV2, options)[:4]
    without = encode_scene(full, SMALL_AV2, EncodingOptions(targets="all", future="none"))[:3]
    return {"with": with_future, "without": without, "mixed": [without[0], *with_future[:2], without[1]]}


def _same_sample(a, b, dtype) -> None:
    for key in ("agents", "lanes", "origin"):
        assert np.array_equal(np.asarray(getattr(b, key)), np.asarray(getattr(a, key)).astype(
            dtype if key != "origin" else np.float64)), key
    for key in ("agents_mask", "lanes_mask", "lane_attributes", "agent_ids", "lane_ids", "target_id", "current_step",
                "heading", "has_future"):
        assert np.array_equal(np.asarray(getattr(b, key)), np.asarray(getattr(a, key))), key
    assert (b.future is None) == (a.future is None)
    if a.future is not None:
        assert np.array_equal(b.future, a.future.astype(dtype))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_every_sample_kind_round_trips_through_the_cache(tmp_path, synthetic_sources, dtype):
    for kind, samples in _kinds(synthetic_sources, tmp_path).items():
        path = save_samples(tmp_path / f"{kind}.npz", samples, SMALL_AV2, dtype=dtype)
        arrays, meta = load_cache_file(path)
        assert meta["format_version"] == 2
        assert arrays["has_future"].tolist() == [s.has_future for s in samples], kind
        assert not arrays["future"][~arrays["has_future"]].any()  # zeros, never a made-up future
        for a, b in zip(samples, load_samples(path), strict=True):
            _same_sample(a, b, np.dtype(dtype))


def test_version_1_caches_and_layouts_are_still_read(tmp_path, synthetic_sources):
    samples = _kinds(synthetic_sources, tmp_path)["with"]
    new = save_samples(tmp_path / "new.npz", samples, SMALL_AV2)
    arrays = dict(np.load(new))
    meta = json.loads(str(arrays.pop("meta")))
    arrays.pop("has_future")
    np.savez(tmp_path / "old.npz", meta=np.array(json.dumps({**meta, "format_version": 1})), **arrays)
    old, old_meta = load_cache_file(tmp_path / "old.npz")
    assert old_meta["format_version"] == 1 and old["has_future"].all() and len(old["has_future"]) == len(samples)
    for a, b in zip(samples, load_samples(tmp_path / "old.npz"), strict=True):
        _same_sample(a, b, np.dtype("float32"))
    np.savez(tmp_path / "torn.npz", meta=np.array(json.dumps(meta)), **arrays)  # version 2 without has_future
    with pytest.raises(ValueError, match=r"torn.npz.*missing \['has_future'\]"):
        load_cache_file(tmp_path / "torn.npz")
    np.savez(tmp_path / "bad.npz", meta=np.array(json.dumps(meta)), has_future=np.ones(len(samples), np.int8), **arrays)
    with pytest.raises(ValueError, match="bad.npz': has_future must be a bool array"):
        load_cache_file(tmp_path / "bad.npz")
    # a consolidated folder of version 1 (no has_future.npy, no digests): refused, naming the remedy
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "manifest.json").write_text("{}")
    shutil.copy(tmp_path / "old.npz", cache / "a.npz")
    out = consolidate([cache], tmp_path / "mm")
    (out / "has_future.npy").unlink()
    layout = json.loads((out / "layout.json").read_text())
    (out / "layout.json").write_text(json.dumps({**layout, "version": 1}))
    with pytest.raises(ValueError, match="version 1, expected 2 .*consolidate its cache folders again"):
        ConsolidatedDataset(out)


def test_every_sample_kind_round_trips_through_the_consolidated_layout(tmp_path, synthetic_sources):
    kinds = _kinds(synthetic_sources, tmp_path)
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "manifest.json").write_text(json.dumps({"config": SMALL_AV2.to_dict()}))
    for kind, samples in kinds.items():
        save_samples(cache / f"{kind}.npz", samples, SMALL_AV2, meta={"scene_id": kind})
    out = consolidate([cache], tmp_path / "mm")
    by_file, merged = EncodedDataset(cache, config=SMALL_AV2), ConsolidatedDataset(out, config=SMALL_AV2)
    expected = [s for name in sorted(kinds) for s in kinds[name]]  # file-name order
    assert len(merged) == len(by_file) == len(expected)
    assert merged.without_future() == by_file.without_future() == sum(not s.has_future for s in expected) == 5
    assert json.loads((out / "layout.json").read_text())["without_future"] == 5
    for i, s in enumerate(expected):
        a, b = by_file[i], merged[i]
        assert set(a) == set(b)
        for key in a:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), (i, key)
        assert bool(a["has_future"]) == s.has_future and a["target_id"] == s.target_id
        if not s.has_future:
            assert not np.any(a["future"])
    batch = collate([merged[i] for i in range(len(merged))])
    assert batch["has_future"].dtype == torch.bool and batch["has_future"].tolist() == [s.has_future for s in expected]


def test_batches_keep_the_two_kinds_apart(synthetic_sources, tmp_path):
    kinds = _kinds(synthetic_sources, tmp_path)
    with pytest.raises(ValueError, match=r"samples \[0, 3\] have no future and the others have one"):
        stack_samples(kinds["mixed"])
    inputs_only = stack_samples(kinds["without"], meta=True)
    assert "future" not in inputs_only and not inputs_only["has_future"].any()
    validate_batch(inputs_only, SMALL_AV2)  # a batch to predict from
    with pytest.raises(ValueError, match="missing key 'future'"):
        validate_batch(inputs_only, SMALL_AV2, require_future=True)
    dataset = SampleDataset(kinds["mixed"])
    assert dataset.without_future() == 2
    assert dataset[0]["future"].shape == (T_F, 2) and not dataset[0]["has_future"] and dataset[1]["has_future"]
    assert SampleDataset(kinds["without"])[0]["future"].shape == (0, 2)  # no length to borrow: no future steps at all


def test_evaluation_refuses_samples_without_a_future_naming_the_folder(tmp_path, synthetic_sources, weights, capsys):
    test = truncate_scenario(synthetic_sources["scenario"], tmp_path / "test")
    assert main(["scenes", "encode", str(test.parent), str(tmp_path / "cache"), "--config", "small", "--windows", "av2",
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(weights), str(tmp_path / "cache"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "cache") in err and "1 of 1 samples have no future" in err and "mmtp predict" in err
    assert main(["consolidate", str(tmp_path / "cache"), str(tmp_path / "mm")]) == 0
    assert main(["evaluate", str(weights), str(tmp_path / "mm"), "--no-progress"]) == 2
    assert str(tmp_path / "mm") in capsys.readouterr().err
    assert main(["evaluate", str(weights), str(tmp_path / "cache"), "--train", str(tmp_path / "cache"),
                 "--no-progress"]) == 2  # fitting the physics baseline needs futures too
    assert "fitting the physics baseline" in capsys.readouterr().err
    without = _kinds(synthetic_sources, tmp_path)["mixed"]
    with pytest.raises(ValueError, match="2 of 4 samples have no future"):
        evaluate_predictors({"cv": lambda b: (np.zeros((len(b["agents"]), 1, T_F, 2)), np.ones((len(b["agents"]), 1)))},
                            without, SMALL_AV2)
    assert main(["predict", str(weights), str(tmp_path / "cache"), str(tmp_path / "p.jsonl")]) == 0  # predict does


# ---- the submission ------------------------------------------------------------------------------
def _test_split(kind: str, synthetic_sources, root: Path, weights: Path) -> dict:
    """A test-split-like folder (the truncated scenario, the log cut at a step), encoded and
    predicted by the command line: JSON lines and the multi-agent parquet."""
    sources = _sources(kind, synthetic_sources)
    test = root / "test"
    truncate_scenario(sources["scenario"], test)
    cut_sensor_log(sources["log"], test, sources["log_cut"])
    cache = root / "cache"
    common = ["--config", "small", "--windows", "av2", "--no-progress"]
    assert main(["scenes", "encode", str(test), str(cache), "--split", "test", "--dtype", "float64", *common]) == 0
    assert main(["predict", str(weights), str(cache), str(root / "p.jsonl"), "--batch-size", "1"]) == 0
    assert main(["predict", str(weights), str(cache), str(root / "multi.parquet"), "--layout", "multi-agent",
                 "--batch-size", "1"]) == 0
    records = [json.loads(line) for line in (root / "p.jsonl").read_text().splitlines()]
    return {**sources, "cache": cache, "records": records, "multi": root / "multi.parquet"}


def _read_back(path: Path) -> dict:
    """{scenario: (probabilities (K,) as av2 keeps them, {track: trajectories (K, T, 2)})}: av2's own
    reader where it imports, else the rows read with pyarrow against the documented schema."""
    if ChallengeSubmission is not None:
        return {s: (np.asarray(p), {t: np.asarray(v) for t, v in tracks.items()})
                for s, (p, tracks) in ChallengeSubmission.from_parquet(path).predictions.items()}
    table = pq.read_table(path)
    assert table.schema == pa.schema([("scenario_id", pa.string()), ("track_id", pa.string()),
                                      ("probability", pa.float64()), ("predicted_trajectory_x", pa.list_(pa.float64())),
                                      ("predicted_trajectory_y", pa.list_(pa.float64()))])
    d = table.to_pydict()
    out: dict = {}
    for s, t, p, x, y in zip(*(d[c] for c in table.column_names)):  # rows are written in descending probability
        probs, tracks = out.setdefault(s, ({}, {}))
        probs.setdefault(t, []).append(p)
        tracks.setdefault(t, []).append(np.stack([x, y], axis=-1))
    for s, (probs, tracks) in out.items():
        for t, p in probs.items():
            assert np.all(np.diff(p) < 0), (s, t)  # strictly decreasing: any sort reads this order
        out[s] = (np.asarray(probs[sorted(probs)[-1]]), {t: np.stack(v) for t, v in tracks.items()})
    return out


def _ground_truth_scenario(folder: Path, track_id: str) -> np.ndarray:
    d = pq.read_table(next(folder.glob("scenario_*.parquet")),
                      columns=["track_id", "timestep", "position_x", "position_y"]).to_pydict()
    rows = sorted((t, x, y) for i, t, x, y in zip(d["track_id"], d["timestep"], d["position_x"], d["position_y"])
                  if i == track_id and 50 <= t < 50 + T_F)
    assert [r[0] for r in rows] == list(range(50, 50 + T_F))
    return np.array([r[1:] for r in rows])


@pytest.mark.parametrize("kind", ["synthetic", pytest.param("argoverse2", marks=pytest.mark.argoverse)])
def test_a_test_split_folder_gives_a_parquet_av2_reads_back_identically(kind, tmp_path, synthetic_sources, weights,
                                                                        capsys):
    run = _test_split(kind, synthetic_sources, tmp_path, weights)
    records, scenario_id = run["records"], load_scenario(run["scenario"]).scene_id
    focal = [r for r in records if r["scenario_id"] == scenario_id]
    log = [r for r in records if r["scenario_id"] != scenario_id]
    assert len(focal) == 1 and len(log) >= 2 and {r["current_step"] for r in log} == {run["log_cut"]}
    # the single-agent layout holds one track per scenario: the log's many are refused, naming the layout
    capsys.readouterr()
    assert main(["predict", str(weights), str(run["cache"]), str(tmp_path / "single.parquet")]) == 2
    assert "--layout multi-agent" in capsys.readouterr().err and not (tmp_path / "single.parquet").exists()
    write_submission([dict(focal[0], probabilities=np.array(focal[0]["probabilities"]),
                           trajectories=np.array(focal[0]["trajectories"]))], tmp_path / "single.parquet")
    for path, layout in ((tmp_path / "single.parquet", "single-agent"), (run["multi"], "multi-agent")):
        back = _read_back(path)
        by_scenario: dict = {}
        for r in records:
            by_scenario.setdefault(r["scenario_id"], []).append(r)
        assert set(back) == ({scenario_id} if layout == "single-agent" else set(by_scenario))
        for sid, (probabilities, tracks) in back.items():
            written = by_scenario[sid]
            assert set(tracks) == {r["track_id"] for r in written}
            own = {r["track_id"]: np.sort(np.array(r["probabilities"]))[::-1] for r in written}
            expected_p = np.mean(list(own.values()), axis=0) if layout == "multi-agent" else own[written[0]["track_id"]]
            assert np.allclose(probabilities, expected_p, rtol=0, atol=1e-15) and np.isclose(probabilities.sum(), 1)
            for r in written:
                order = np.argsort(-np.array(r["probabilities"]), kind="stable")
                assert np.array_equal(tracks[r["track_id"]], np.array(r["trajectories"])[order])  # identically
    # in the city frame: the model's own target-frame output, taken back by R(h) P + o, to 1e-6 m;
    # scored against the truncated-off ground truth (the scenario's rows 50 .. 109)
    full = encode_scene(load_scenario(run["scenario"]), SMALL_AV2)[0]
    predictor = Predictor.from_checkpoint(weights, dtype=torch.float32)
    local = predictor.outputs(stack_samples([full]))["trajectories"][0]  # (K, T_f, 2) target frame
    c, s = np.cos(full.heading), np.sin(full.heading)
    city = local @ np.array([[c, s], [-s, c]]) + full.origin  # independent of mmtp's frame code
    _, tracks = _read_back(run["multi"])[scenario_id]
    order = np.argsort(-np.array(focal[0]["probabilities"]), kind="stable")
    assert np.abs(tracks[full.target_id] - city[order]).max() < 1e-6
    truth = _ground_truth_scenario(run["scenario"], full.target_id)  # (T_f, 2) city frame
    assert np.abs((full.future @ np.array([[c, s], [-s, c]]) + full.origin) - truth).max() < 1e-6
    errors = np.hypot(*(tracks[full.target_id] - truth).transpose(2, 0, 1))  # (K, T_f)
    if ChallengeSubmission is not None:  # av2's own metrics on the city-frame arrays
        assert np.allclose(compute_ade(tracks[full.target_id], truth), errors.mean(axis=1))
        assert np.allclose(compute_fde(tracks[full.target_id], truth), errors[:, -1])
    ours = score(local[None], np.array(focal[0]["probabilities"])[None], full.future[None], 3, "argoverse2", 2.0)
    assert np.isclose(ours[SAMPLE_MIN_FDE][0], errors[:, -1].min(), atol=1e-6)
    best = np.argmin(errors[:, -1])  # minADE is the ADE of the mode of least final error
    assert np.isclose(ours[SAMPLE_MIN_ADE][0], errors[best].mean(), atol=1e-6)
    # the log: each target's prediction scored against the log's own rows after the cut
    whole = load_sensor_log(run["log"])
    for r in log:
        row = whole.tracks.index(r["track_id"])
        ahead = slice(run["log_cut"] + 1, run["log_cut"] + 1 + T_F)
        if not whole.tracks.present[row, ahead].all():
            continue  # the track leaves the view: no full ground truth
        truth = whole.tracks.states[row, ahead, :2]
        sample = SceneEncoder(whole, SMALL_AV2, EncodingOptions(future="required")).sample(r["track_id"],
                                                                                           run["log_cut"])
        c, s = np.cos(sample.heading), np.sin(sample.heading)
        assert np.abs((sample.future @ np.array([[c, s], [-s, c]]) + sample.origin) - truth).max() < 1e-6
        fde = np.hypot(*(np.array(r["trajectories"])[:, -1] - truth[-1]))
        assert np.all(np.isfinite(fde))


def test_ties_are_read_back_in_the_written_order(tmp_path):
    rng = np.random.default_rng(1)
    traj = rng.normal(size=(3, 4, T_F, 2)) * 100
    records = [{"scenario_id": "s", "track_id": f"t{k}", "current_step": 49, "probabilities": np.full(4, 0.25),
                "trajectories": traj[k]} for k in range(3)]
    write_submission(records[:1], tmp_path / "single.parquet")
    write_submission(records, tmp_path / "multi.parquet", layout="multi-agent")
    probabilities, tracks = _read_back(tmp_path / "single.parquet")["s"]
    assert np.array_equal(tracks["t0"], traj[0]) and np.isclose(probabilities.sum(), 1)
    assert np.all(np.diff(probabilities) < 0) and np.abs(probabilities - 0.25).max() < 1e-15
    probabilities, tracks = _read_back(tmp_path / "multi.parquet")["s"]
    for k in range(3):
        assert np.array_equal(tracks[f"t{k}"], traj[k])  # the worlds stay aligned across the tracks
    p = strictly_decreasing(np.array([0.5, 0.2, 0.2, 0.1, 0.0, 0.0]))
    assert np.all(np.diff(p) < 0) and np.all(p >= 0) and np.abs(p - [0.5, 0.2, 0.2, 0.1, 0.0, 0.0]).max() < 1e-15


def test_the_multi_agent_layout_keeps_one_probability_vector_per_scenario(tmp_path):
    rng = np.random.default_rng(2)
    records = []
    for k, p in enumerate(([0.7, 0.2, 0.1], [0.1, 0.3, 0.6])):
        records.append({"scenario_id": "s", "track_id": f"t{k}", "current_step": 49, "probabilities": np.array(p),
                        "trajectories": rng.normal(size=(3, T_F, 2))})
    assert write_submission(records, tmp_path / "m.parquet", layout="multi-agent") == 2
    probabilities, tracks = _read_back(tmp_path / "m.parquet")["s"]
    assert np.allclose(probabilities, [0.65, 0.25, 0.1])  # the mean of the tracks' sorted probabilities
    assert np.array_equal(tracks["t1"], records[1]["trajectories"][[2, 1, 0]])  # its own modes, most probable first
    d = pq.read_table(tmp_path / "m.parquet").to_pydict()
    by_track = {t: [p for tt, p in zip(d["track_id"], d["probability"]) if tt == t] for t in ("t0", "t1")}
    assert by_track["t0"] == by_track["t1"]  # every track writes the scenario's vector


def test_a_submission_refuses_what_the_challenge_cannot_take(tmp_path):
    r = {"scenario_id": "s", "track_id": "t", "current_step": 49, "probabilities": np.array([0.5, 0.5]),
         "trajectories": np.zeros((2, T_F, 2))}
    for records, layout, message in (
            ([r, dict(r, current_step=50)], "single-agent", "predicted at 2 steps.*--latest-per-track"),
            ([r, r], "single-agent", "at step 49 is given 2 times"),
            ([r, dict(r, track_id="u")], "single-agent", "holds 2 tracks.*--layout multi-agent"),
            ([dict(r, trajectories=np.zeros((2, 30, 2)))], "single-agent", "60 future steps.*--windows av2"),
            ([dict(r, probabilities=np.full(7, 1 / 7), trajectories=np.zeros((7, T_F, 2)))], "single-agent",
             "at most 6"),
            ([dict(r, probabilities=np.array([0.5, 0.6]))], "single-agent", "sum 1.1"),
            ([r, dict(r, scenario_id="x"), dict(r, track_id="u")], "multi-agent", "appears in two places"),
            ([r], "joint", "layout")):
        with pytest.raises(ValueError, match=message):
            write_submission(records, tmp_path / "x.parquet", layout=layout)
        assert not (tmp_path / "x.parquet").exists() and not list(tmp_path.glob(".x.parquet.tmp-*"))


def test_latest_per_track_keeps_each_tracks_latest_step():
    rng = np.random.default_rng(3)
    records = [{"scenario_id": f"s{k // 40}", "track_id": f"t{rng.integers(6)}", "current_step": int(rng.integers(90)),
                "probabilities": np.ones(1), "trajectories": np.zeros((1, T_F, 2))} for k in range(120)]
    records.sort(key=lambda r: r["scenario_id"])
    kept = list(latest_per_track(records))
    want = {}
    for r in records:
        key = (r["scenario_id"], r["track_id"])
        want[key] = max(want.get(key, -1), r["current_step"])
    assert {(r["scenario_id"], r["track_id"]): r["current_step"] for r in kept} == want and len(kept) == len(want)


def test_a_log_predicts_every_track_and_step_or_the_latest_per_track(tmp_path, synthetic_sources, weights, capsys):
    cache = tmp_path / "cache"
    assert main(["scenes", "encode", str(synthetic_sources["log"]), str(cache), "--config", "small", "--windows", "av2",
                 "--stride", "5", "--no-progress"]) == 0
    assert main(["predict", str(weights), str(cache), str(tmp_path / "all.jsonl")]) == 0
    every = [json.loads(line) for line in (tmp_path / "all.jsonl").read_text().splitlines()]
    assert len(every) == len(EncodedDataset(cache)) and len({(r["track_id"], r["current_step"]) for r in every}) == len(every)
    capsys.readouterr()
    assert main(["predict", str(weights), str(cache), str(tmp_path / "s.parquet"), "--layout", "multi-agent"]) == 2
    err = capsys.readouterr().err
    assert "--latest-per-track" in err and "predicted at" in err and "steps" in err
    assert main(["predict", str(weights), str(cache), str(tmp_path / "s.parquet"), "--layout", "multi-agent",
                 "--latest-per-track"]) == 0
    latest = {}
    for r in every:
        latest[r["track_id"]] = max(latest.get(r["track_id"], -1), r["current_step"])
    (probabilities, tracks), = _read_back(tmp_path / "s.parquet").values()
    assert set(tracks) == set(latest)
    for track_id, step in latest.items():
        (r,) = [r for r in every if r["track_id"] == track_id and r["current_step"] == step]
        order = np.argsort(-np.array(r["probabilities"]), kind="stable")
        assert np.array_equal(tracks[track_id], np.array(r["trajectories"])[order])


# ---- the Predictor ------------------------------------------------------------------------------
def scenario_arrays(folder: Path) -> dict:
    """A scenario folder read with pyarrow and json alone, as scene_from_arrays' arguments (a
    program's own arrays: no mmtp loader involved)."""
    d = pq.read_table(next(folder.glob("scenario_*.parquet"))).to_pydict()
    ids = list(dict.fromkeys(d["track_id"]))  # first appearance
    steps = max(d["timestep"]) + 1
    positions = np.full((len(ids), steps, 2), np.nan)
    velocities, headings = np.zeros((len(ids), steps, 2)), np.zeros((len(ids), steps))
    types = {}
    for i, t, x, y, vx, vy, h, kind in zip(d["track_id"], d["timestep"], d["position_x"], d["position_y"],
                                           d["velocity_x"], d["velocity_y"], d["heading"], d["object_type"]):
        a = ids.index(i)
        positions[a, t], velocities[a, t], headings[a, t], types[i] = (x, y), (vx, vy), h, kind
    lanes, lane_ids, attributes = [], [], []
    segments = json.loads(next(folder.glob("log_map_archive_*.json")).read_text())["lane_segments"]
    for seg in segments.values():
        centre = np.array([[p["x"], p["y"]] for p in seg["centerline"]])
        lanes.append(centre)
        lane_ids.append(str(seg["id"]))
        attributes.append([turn_direction(centre), int(seg["is_intersection"]), -1])
    return dict(positions=positions, velocities=velocities, headings=headings, ids=ids,
                types=[types[i] for i in ids], lanes=lanes, lane_ids=lane_ids,
                lane_attributes=np.array(attributes), focal_id=d["focal_track_id"][0], scene_id=d["scenario_id"][0])


@pytest.mark.parametrize("kind", ["synthetic", pytest.param("argoverse2", marks=pytest.mark.argoverse)])
def test_the_predictor_on_a_scene_from_arrays_gives_the_command_lines_output(kind, tmp_path, synthetic_sources,
                                                                            weights):
    sources = _sources(kind, synthetic_sources)
    test = truncate_scenario(sources["scenario"], tmp_path / "test")
    assert main(["scenes", "encode", str(test.parent), str(tmp_path / "cache"), "--config", "small", "--windows",
                 "av2", "--dtype", "float64", "--no-progress"]) == 0
    assert main(["predict", str(weights), str(tmp_path / "cache"), str(tmp_path / "p.jsonl")]) == 0
    (cli,) = [json.loads(line) for line in (tmp_path / "p.jsonl").read_text().splitlines()]
    scene = scene_from_arrays(**scenario_arrays(test))
    assert scene.tracks.num_steps == 50 and not scene.has_future
    prediction = Predictor.from_checkpoint(weights)(scene, scene.focal_id, 49, attention=True)
    assert (prediction.scene_id, prediction.target_id, prediction.current_step) == (cli["scenario_id"],
                                                                                    cli["track_id"], 49)
    assert np.abs(prediction.trajectories - np.array(cli["trajectories"])).max() < 1e-6  # metres, city frame
    assert np.abs(prediction.probabilities - np.array(cli["probabilities"])).max() < 1e-9
    assert np.isclose(prediction.probabilities.sum(), 1.0) and prediction.trajectories.shape == (3, T_F, 2)
    assert prediction.agent_attention.shape == (SMALL_AV2.num_heads, SMALL_AV2.num_agents)
    assert prediction.map_attention.shape == (3, SMALL_AV2.num_lanes, SMALL_AV2.waypoints_per_lane)


def _simple_scene(**changes):
    t = np.arange(T_H) * 0.1
    positions = np.stack([np.stack([8 * t, 0 * t], -1), np.stack([6 * t, 3.5 + 0 * t], -1)]) + [3000.0, -2000.0]
    args = dict(positions=positions, lanes=[np.array([[2990.0, -2000], [3060, -2000]]),
                                            np.array([[2990.0, -1996.5], [3060, -1996.5]])], ids=["car", "van"])
    args.update(changes)
    return scene_from_arrays(**args)


BAD_SCENES = [  # (argument changed, its bad value, what the error must say)
    ("positions", np.zeros((2, T_H)), "positions: expected shape"),
    ("positions", np.full((2, T_H, 2), "x"), "positions: expected a real numeric array"),
    ("present", np.ones((2, 3), bool), r"present: expected shape \(2, 50\)"),
    ("present", np.ones((2, T_H)), "present: expected a bool array"),
    ("velocities", np.full((2, T_H, 2), np.inf), "velocities: track 'car' at step 0 is not finite"),
    ("headings", np.zeros((2, 3)), "headings: expected shape"),
    ("ids", ["a", "a"], r"ids: duplicate ids \['a'\]"),
    ("ids", ["a"], "ids: expected 2 ids"),
    ("types", ["car", "vehicle"], r"types: unknown object types \['car'\]"),
    ("lanes", [np.zeros((1, 2))], r"lanes\[0\] \(lane '0'\): expected a finite centreline of at least two"),
    ("lanes", [np.array([[0.0, 0], [np.nan, 1]])], r"lanes\[0\]"),
    ("lanes", 5, "lanes: expected a sequence"),
    ("lane_attributes", np.array([[0, 0, 0]]), r"lane_attributes: expected an int array of shape \(2, 3\)"),
    ("lane_attributes", np.array([[0, 0, 0], [0, 3, 0]]), r"lane_attributes\[1, 1\] \(lane '1' is_intersection\) = 3"),
    ("focal_id", "bus", "focal_id: 'bus' is not among"),
    ("current_step", T_H, "current_step: expected an int in 0 .. 49"),
    ("step_seconds", 0.0, "step_seconds: expected a positive number"),
]


@pytest.mark.parametrize("field,value,message", BAD_SCENES, ids=[f"{b[0]}-{k}" for k, b in enumerate(BAD_SCENES)])
def test_a_bad_scene_is_refused_naming_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        _simple_scene(**{field: value})


def test_the_predictor_refuses_what_it_cannot_predict_naming_it(weights):
    predictor = Predictor.from_checkpoint(weights)
    scene = _simple_scene()
    with pytest.raises(ValueError, match="scene: expected a mmtp.scenes.Scene"):
        predictor({"positions": 1}, "car")
    with pytest.raises(ValueError, match="target_id: the scene 'scene' has no focal track"):
        predictor(scene)
    with pytest.raises(ValueError, match="track 'bus' is not among"):
        predictor(scene, "bus")
    with pytest.raises(ValueError, match="step: expected an int"):
        predictor(scene, "car", 4.5)
    positions = scene.tracks.states[:, :, :2].copy()
    positions[0, 10] = np.nan  # a gap in the car's history
    with pytest.raises(ValueError, match="target_history='full' needs steps 0 .. 49 observed; missing \\[10\\]"):
        predictor(_simple_scene(positions=positions), "car")
    batch = stack_samples([predictor.sample(scene, "car")], meta=True)
    batch["agents"] = batch["agents"].copy()
    batch["agents"][0, 1, 3, 0] = np.nan  # a present neighbour's state
    with pytest.raises(ValueError, match=r"batch\['agents'\]: non-finite value in a present slot"):
        predictor.batch(batch)
    batch["agents"][0, 1, 3, 0] = 1e30  # beyond what a float32 model keeps finite
    with pytest.raises(ValueError, match="working range"):
        predictor.batch(batch)
    del batch["origin"]
    with pytest.raises(ValueError, match="missing 'origin'"):
        predictor.batch(batch)


def test_the_predictor_runs_without_gradients_on_reused_buffers(weights):
    predictor = Predictor.from_checkpoint(weights)
    seen = []
    forward = predictor.model.forward

    def spy(*inputs):
        seen.append((torch.is_inference_mode_enabled(), [t.data_ptr() for t in inputs]))
        return forward(*inputs)

    predictor.model.forward = spy
    scene = _simple_scene()
    moved = _simple_scene(positions=scene.tracks.states[:, :, :2] + 1.0,
                          lanes=[lane.centerline + 1.0 for lane in scene.lane_map.lanes()])
    first, again = predictor(scene, "car"), predictor(moved, "car")
    assert all(mode for mode, _ in seen) and seen[0][1] == seen[1][1]  # the same input tensors, refilled
    assert np.abs(again.trajectories - first.trajectories - 1.0).max() < 1e-9  # moved with the scene, not stale
    assert len(predictor._buffers) == 1


def test_a_batch_equals_one_target_at_a_time(weights, synthetic_sources, tmp_path):
    predictor = Predictor.from_checkpoint(weights, dtype=torch.float64)
    scene = load_scenario(truncate_scenario(synthetic_sources["scenario"], tmp_path))
    targets = [scene.focal_id, *scene.scored_ids]
    batch = predictor.batch([predictor.sample(scene, t) for t in targets], attention=True)
    assert len(batch) == len(targets) and batch.target_ids == tuple(targets)
    for k, target in enumerate(targets):
        one = predictor(scene, target, attention=True)
        assert np.abs(batch[k].trajectories - one.trajectories).max() < 1e-9
        assert np.abs(batch[k].probabilities - one.probabilities).max() < 1e-12
        present = np.array([i != "" for i in one.agent_ids])
        assert np.allclose(one.agent_attention.sum(axis=-1), 1.0) and not one.agent_attention[:, ~present].any()
        lanes = np.array([i != "" for i in one.lane_ids])
        assert np.allclose(one.map_attention.sum(axis=(-2, -1)), 1.0) and not one.map_attention[:, ~lanes].any()


def test_the_predictor_reads_a_training_checkpoint():
    from mmtp.scenes import synthetic_samples
    from mmtp.torch_impl.training import load_model

    path = Path(__file__).parent / "data" / "checkpoint_v1" / "best.pt"
    predictor = Predictor.from_checkpoint(path)
    samples = synthetic_samples(predictor.config, 3, seed=2)
    got = predictor.batch(samples)
    model = load_model(path)
    with torch.no_grad():
        batch = stack_samples(samples, meta=True)
        out = model(*[torch.as_tensor(batch[k]) if batch[k].dtype.kind != "f" else torch.as_tensor(batch[k]).float()
                      for k in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask")])
    assert np.allclose(got.probabilities, out["probabilities"].double().numpy(), atol=1e-6)
    assert got.trajectories.shape == (3, predictor.config.num_modes, predictor.config.future_steps, 2)


def test_the_bench_part_times_one_target():
    from mmtp.benchmarks.parts import PARTS

    options = {"config": "small", "device": "cpu", "latency_repeats": 2, "repeats": 2, "warmup": 1, "threads": 1}
    result = PARTS["latency.torch_predictor"](options)
    assert result["repeats"] == 2 and result["median_s"] > 0 and result["target"] == "focal"

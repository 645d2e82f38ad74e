"""The real Argoverse 2 samples (../shared/data/argoverse2): one scenario and three sensor logs.

Found through MMTP_ARGOVERSE2_DIR (set by .ci/run); skipped, saying so, where it is unset, and
failing loudly where it is set but wrong. Every check reads the raw files independently
(pyarrow, json, scipy's Rotation) and compares the encoded samples against them.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation
from test_scenes_oracles import angle_diff, check_nearest, check_waypoints, resample, rotate, to_city, to_local

from mmtp.cli import main
from mmtp.spec import Config, validate_batch
from mmtp.scenes.argoverse2 import load_scenario
from mmtp.scenes.cache import load_samples, save_samples
from mmtp.scenes.encoding import EncodingOptions, SceneEncoder, encode_sample, encode_scene, stack_samples
from mmtp.scenes.scene import DYNAMIC_TYPES
from mmtp.scenes.sensor_logs import CATEGORY_TYPES, load_sensor_log

pytestmark = pytest.mark.argoverse
PAPER, AV2 = Config(), Config(history_steps=50, future_steps=60)


@pytest.fixture(scope="module")
def data_dir() -> Path:
    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the variable only: set it to the folder of the real Argoverse 2 samples to run this test)")
    path = Path(value)
    if not (path / "scenarios").is_dir() or not (path / "sensor_logs").is_dir():
        pytest.fail(f"MMTP_ARGOVERSE2_DIR={value!r} is set but does not hold scenarios/ and sensor_logs/")
    return path


@pytest.fixture(scope="module")
def scenario_dir(data_dir) -> Path:
    dirs = sorted(p for p in (data_dir / "scenarios").iterdir() if p.is_dir())
    if not dirs:
        pytest.fail(f"{data_dir}/scenarios holds no scenario folder")
    return dirs[0]


@pytest.fixture(scope="module")
def log_dirs(data_dir) -> list[Path]:
    dirs = sorted(p for p in (data_dir / "sensor_logs").iterdir() if p.is_dir())
    if len(dirs) != 3:
        pytest.fail(f"{data_dir}/sensor_logs: expected the three shared logs, found {len(dirs)}")
    return dirs


# ---- independent readers -----------------------------------------------------------------

def raw_scenario(folder: Path):
    """{track_id: {timestep: (x, y, vx, vy, heading)}}, {track_id: object_type}, focal id."""
    t = pq.read_table(next(folder.glob("scenario_*.parquet"))).to_pydict()
    rows, types = defaultdict(dict), {}
    for k, tid in enumerate(t["track_id"]):
        rows[tid][t["timestep"][k]] = (t["position_x"][k], t["position_y"][k], t["velocity_x"][k],
                                       t["velocity_y"][k], t["heading"][k])
        types[tid] = t["object_type"][k]
    return rows, {k: v in DYNAMIC_TYPES for k, v in types.items()}, t["focal_track_id"][0]


def raw_map_lanes(path: Path, derive: bool = False) -> dict:
    data = json.loads(path.read_text())
    lanes = {}
    for seg in data["lane_segments"].values():
        def pts(key, seg=seg):
            return np.array([[p["x"], p["y"]] for p in seg[key]])

        if derive:
            left, right = pts("left_lane_boundary"), pts("right_lane_boundary")
            length = 0.5 * sum(np.hypot(*np.diff(b, axis=0).T).sum() for b in (left, right))
            n = math.ceil(length / 2.0) + 1
            lanes[str(seg["id"])] = 0.5 * (resample(left, n) + resample(right, n))
        else:
            lanes[str(seg["id"])] = pts("centerline")
    return lanes


def raw_lane_intersections(path: Path) -> dict:
    return {str(seg["id"]): int(seg["is_intersection"]) for seg in json.loads(path.read_text())["lane_segments"].values()}


def raw_sweep_times(folder: Path) -> np.ndarray:
    """Seconds since the first annotated sweep, one per step (these logs drop no sweep)."""
    sweeps = sorted(set(feather.read_table(folder / "annotations.feather").column("timestamp_ns").to_pylist()))
    return np.array([(t - sweeps[0]) / 1e9 for t in sweeps])


def differenced_velocity(track_rows: dict, t: int, times: np.ndarray) -> np.ndarray:
    """The stated rule from raw rows: backward difference, forward at the first step of a run, else 0."""
    a, b = (t - 1, t) if t - 1 in track_rows else (t, t + 1) if t + 1 in track_rows else (None, None)
    if a is None:
        return np.zeros(2)
    return (np.array(track_rows[b][:2]) - np.array(track_rows[a][:2])) / (times[b] - times[a])


def raw_sensor_log(folder: Path):
    """City-frame rows per track and sweep index, by scipy's Rotation (not our quaternion code)."""
    ann = feather.read_table(folder / "annotations.feather").to_pydict()
    pose = feather.read_table(folder / "city_SE3_egovehicle.feather").to_pydict()
    pose_at = {t: k for k, t in enumerate(pose["timestamp_ns"])}
    sweeps = sorted(set(ann["timestamp_ns"]))
    step = {t: k for k, t in enumerate(sweeps)}
    assert all(abs((t - sweeps[0]) / 1e8 - k) < 0.05 for t, k in step.items())  # no dropped sweep in these logs

    def ego(t):
        k = pose_at[t]
        return (Rotation.from_quat([pose["qx"][k], pose["qy"][k], pose["qz"][k], pose["qw"][k]]),
                np.array([pose["tx_m"][k], pose["ty_m"][k], pose["tz_m"][k]]))

    rows, dynamic = defaultdict(dict), {}
    for k, uuid in enumerate(ann["track_uuid"]):
        if ann["category"][k] == "EGO_VEHICLE":
            continue
        r_ego, t_ego = ego(ann["timestamp_ns"][k])
        r_obj = Rotation.from_quat([ann["qx"][k], ann["qy"][k], ann["qz"][k], ann["qw"][k]])
        p = r_ego.apply([ann["tx_m"][k], ann["ty_m"][k], ann["tz_m"][k]]) + t_ego
        yaw = (r_ego * r_obj).as_matrix()
        rows[uuid][step[ann["timestamp_ns"][k]]] = (p[0], p[1], math.atan2(yaw[1, 0], yaw[0, 0]))
        dynamic[uuid] = CATEGORY_TYPES.get(ann["category"][k], "unknown") in DYNAMIC_TYPES
    for t, k in step.items():
        r_ego, t_ego = ego(t)
        m = r_ego.as_matrix()
        rows["ego"][k] = (t_ego[0], t_ego[1], math.atan2(m[1, 0], m[0, 0]))
    dynamic["ego"] = True
    return rows, dynamic


def check_real_sample(sample, rows, dynamic, lanes, config, velocities=True, sweep_times=None, intersections=None):
    """The done-when properties of one sample, against the raw rows. Velocities: the raw
    fields (`velocities`), or differences of the raw positions over `sweep_times`."""
    c = sample.current_step
    target = rows[sample.target_id]
    origin, heading = np.array(target[c][:2]), target[c][-1]
    assert np.abs(sample.origin - origin).max() < 1e-9 and angle_diff(sample.heading, heading) < 1e-9
    # the encoded target history ends at the origin, heading along +x
    assert np.all(sample.agents[0, -1, [0, 1, 4]] == 0.0)
    # neighbours: all within 30 m, and exactly the nearest dynamic agents observed now
    near = sorted((math.hypot(r[c][0] - origin[0], r[c][1] - origin[1]), tid) for tid, r in rows.items()
                  if tid != sample.target_id and c in r and dynamic[tid])
    near = [(d, tid) for d, tid in near if d <= config.neighbour_radius]
    got = [tid for tid in sample.agent_ids[1:] if tid]
    assert sorted(got) == sorted(tid for _, tid in near[: config.max_neighbours]) or (
        len(near) > config.max_neighbours and near[config.max_neighbours - 1][0] == near[config.max_neighbours][0])
    for slot in range(1, len(sample.agent_ids)):
        if sample.agents_mask[slot]:
            assert np.hypot(*sample.agents[slot, -1, :2]) <= config.neighbour_radius + 1e-9
    # histories: the raw rows in the target frame, zeros where a step is missing
    for slot, tid in enumerate(sample.agent_ids):
        if not tid:
            assert np.all(sample.agents[slot] == 0.0)
            continue
        for j, t in enumerate(range(c - config.history_steps + 1, c + 1)):
            got_row = sample.agents[slot, j]
            if t not in rows[tid]:
                assert np.all(got_row == 0.0)
                continue
            raw = rows[tid][t]
            assert np.abs(to_local(np.array(raw[:2]), origin, heading) - got_row[:2]).max() < 1e-6
            assert angle_diff(got_row[4], raw[-1] - heading) < 1e-9
            if sweep_times is not None:
                want_v = differenced_velocity(rows[tid], t, sweep_times)
                assert np.abs(rotate(want_v, -heading) - got_row[2:4]).max() < 1e-6
            elif velocities:
                assert np.abs(rotate(np.array(raw[2:4]), -heading) - got_row[2:4]).max() < 1e-9
    # lanes: the 40 nearest, by brute force; waypoints and directions from the raw polylines
    check_nearest(sample.lane_ids, origin, lanes, config.num_lanes, tol=1e-6)
    for slot, lane_id in enumerate(sample.lane_ids):
        if not lane_id:
            assert not sample.lanes_mask[slot] and np.all(sample.lanes[slot] == 0.0)
            continue
        check_waypoints(sample.lanes[slot], lanes[lane_id], origin, heading, atol=1e-6)
        assert sample.lane_attributes[slot, 2] == -1  # Argoverse 2 records no traffic control
        if intersections is not None:
            assert sample.lane_attributes[slot, 1] == intersections[lane_id]
    # the ground-truth future: the raw rows after the inverse transform, to within 1e-6 m
    want = np.array([target[t][:2] for t in range(c + 1, c + 1 + config.future_steps)])
    assert np.abs(to_city(sample.future, origin, heading) - want).max() < 1e-6
    assert np.abs(sample.frame().points_to_city(sample.future) - want).max() < 1e-6
    validate_batch(stack_samples([sample]), config, require_future=True)


# ---- the scenario ------------------------------------------------------------------------

@pytest.mark.parametrize("config", [PAPER, AV2], ids=["paper-windows", "av2-windows"])
def test_scenario_focal_sample(scenario_dir, config):
    rows, dynamic, focal = raw_scenario(scenario_dir)
    lanes = raw_map_lanes(next(scenario_dir.glob("log_map_archive_*.json")))
    scene = load_scenario(scenario_dir)
    assert scene.focal_id == focal == "138951" and scene.default_current_step == 49
    sample = encode_sample(scene, config)
    assert sample.target_id == focal and sample.current_step == 49
    check_real_sample(sample, rows, dynamic, lanes, config,
                      intersections=raw_lane_intersections(next(scenario_dir.glob("log_map_archive_*.json"))))


def test_scenario_any_agent_any_step(scenario_dir):
    rows, dynamic, _ = raw_scenario(scenario_dir)
    lanes = raw_map_lanes(next(scenario_dir.glob("log_map_archive_*.json")))
    scene = load_scenario(scenario_dir)
    samples = encode_scene(scene, PAPER, EncodingOptions(targets="all", steps="all"))
    assert len(samples) > 500 and len({s.target_id for s in samples}) > 10  # one scenario, many samples
    rng = np.random.default_rng(0)
    for k in rng.choice(len(samples), 40, replace=False):
        check_real_sample(samples[k], rows, dynamic, lanes, PAPER)


def test_scenario_headings_come_from_the_heading_field_which_survives_standing_still(scenario_dir):
    """The dataset's heading column, not the displacement: for agents standing still the
    displacement direction is noise while the heading field stays put."""
    rows, _, _ = raw_scenario(scenario_dir)
    scene = load_scenario(scenario_dir)
    standing = 0
    noisy = 0
    for tid, r in rows.items():
        steps = sorted(r)
        st = np.array([r[t] for t in steps])
        a = scene.tracks.index(tid)
        assert np.array_equal(scene.tracks.states[a, steps, 4], st[:, 4])  # the field, as is
        if len(steps) >= 20 and np.hypot(st[:, 2], st[:, 3]).max() < 0.3:
            standing += 1
            mean = np.angle(np.mean(np.exp(1j * st[:, 4])))
            assert np.percentile(angle_diff(st[:, 4], mean), 90) < math.radians(15), tid
            d = np.diff(st[:, :2], axis=0)
            disp = np.arctan2(d[:, 1], d[:, 0])
            noisy += np.percentile(angle_diff(disp, np.angle(np.mean(np.exp(1j * disp)))), 90) > math.radians(45)
    assert standing >= 10 and noisy >= 0.8 * standing


def test_centrelines_from_boundaries_agree_with_the_stored_ones(scenario_dir):
    from mmtp.scenes.argoverse2 import load_av2_map

    path = next(scenario_dir.glob("log_map_archive_*.json"))
    stored, derived = load_av2_map(path), load_av2_map(path, centerline_source="boundaries")
    assert stored.ids == derived.ids and len(stored) == 71
    worst = 0.0
    for a, b in zip(stored.centerlines, derived.centerlines):
        assert a.shape == b.shape  # ceil(mean boundary length / 2 m) + 1 points, as Argoverse 2 stores them
        worst = max(worst, float(np.abs(a - b).max()))
    assert worst < 0.015, f"derived centrelines differ from the stored ones by up to {worst:.4f} m"
    # and so do the encoder's waypoints and the derived turn directions
    assert np.abs(stored.waypoints(10)[0] - derived.waypoints(10)[0]).max() < 0.015
    assert np.array_equal(stored.attributes, derived.attributes)


def test_scenario_cache_round_trip_is_exact_in_float64(scenario_dir, tmp_path):
    rows, dynamic, _ = raw_scenario(scenario_dir)
    lanes = raw_map_lanes(next(scenario_dir.glob("log_map_archive_*.json")))
    samples = encode_scene(load_scenario(scenario_dir), PAPER, EncodingOptions(targets="all"))
    path = save_samples(tmp_path / "s.npz", samples, PAPER, dtype="float64")
    back = load_samples(path)
    assert [s.target_id for s in back] == [s.target_id for s in samples]
    for a, b in zip(samples, back):
        assert np.array_equal(a.future, b.future) and np.array_equal(a.lanes, b.lanes)
        assert a.agent_ids == b.agent_ids and a.lane_ids == b.lane_ids
    check_real_sample(back[0], rows, dynamic, lanes, PAPER)


def test_cli_inspect_the_real_scenario(scenario_dir, capsys):
    assert main(["scenes", "inspect", str(scenario_dir)]) == 0
    out = capsys.readouterr().out
    assert "focal track 138951, scored tracks 1, default current step 49" in out and "lanes 71" in out
    assert main(["scenes", "inspect", str(scenario_dir), "--json", "--targets", "all", "--steps", "all"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["tracks"] == 58 and summary["samples"] > 500


# ---- the sensor logs -----------------------------------------------------------------------

def test_sensor_logs_yield_thousands_of_correct_samples(log_dirs):
    total = 0
    for folder in log_dirs:
        rows, dynamic = raw_sensor_log(folder)
        map_path = next((folder / "map").glob("*.json"))
        lanes, intersections = raw_map_lanes(map_path, derive=True), raw_lane_intersections(map_path)
        times = raw_sweep_times(folder)
        scene = load_sensor_log(folder)
        assert scene.tracks.num_steps in (156, 157)
        total += len(SceneEncoder(scene, PAPER).selection())
        # a spread-out subset, checked completely against the raw annotations
        samples = encode_scene(scene, PAPER, EncodingOptions(max_samples_per_scene=60))
        assert len(samples) == 60
        for sample in samples:
            check_real_sample(sample, rows, dynamic, lanes, PAPER, sweep_times=times, intersections=intersections)
    assert total > 3000, total


def test_sensor_log_velocities_and_av2_windows(log_dirs):
    folder = log_dirs[0]
    rows, dynamic = raw_sensor_log(folder)
    lanes = raw_map_lanes(next((folder / "map").glob("*.json")), derive=True)
    scene = load_sensor_log(folder)
    for sample in encode_scene(scene, AV2, EncodingOptions(max_samples_per_scene=10)):
        check_real_sample(sample, rows, dynamic, lanes, AV2, sweep_times=raw_sweep_times(folder))
    # velocities: differences of consecutive city positions over the true sweep interval
    sweeps = np.unique(feather.read_table(folder / "annotations.feather").column("timestamp_ns").to_numpy())
    tid = scene.tracks.ids[0]
    r = rows[tid]
    a = scene.tracks.index(tid)
    for t in sorted(r)[1:20]:
        if t - 1 in r:
            want = (np.array(r[t][:2]) - np.array(r[t - 1][:2])) / ((sweeps[t] - sweeps[t - 1]) / 1e9)
            assert np.abs(scene.tracks.states[a, t, 2:4] - want).max() < 1e-9
    # the ego vehicle is a track, and can be a target
    pairs = SceneEncoder(scene, PAPER, EncodingOptions(target_types=("vehicle",))).selection()
    assert scene.tracks.index("ego") in {a for a, _ in pairs}

"""The three file loaders on files written from synthetic scenes, and every class of bad input.

These run everywhere (no real data needed): a synthetic scene is written in each on-disk
format and loaded back, then the files are broken one way at a time.
"""

from __future__ import annotations

import json
import math
import warnings
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
from test_scenes_oracles import angle_diff

from mmtp.spec import Config, validate_batch
from mmtp.scenes.argoverse1 import Argoverse1Map, load_argoverse1
from mmtp.scenes.argoverse2 import load_av2_map, load_scenario
from mmtp.scenes.encoding import EncodingOptions, encode_sample, encode_scene, stack_samples
from mmtp.scenes.map_protocol import Lane, LaneSet
from mmtp.scenes.sensor_logs import load_sensor_log
from mmtp.scenes.synthetic import generate_scene
from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario, write_sensor_log


@pytest.fixture(scope="module")
def scene():
    return generate_scene(21, num_steps=60, history_steps=20)


@pytest.fixture()
def av2_dir(scene, tmp_path):
    return write_av2_scenario(scene, tmp_path / "scenario", scenario_id="abc")


@pytest.fixture()
def log_dir(scene, tmp_path):
    return write_sensor_log(scene, tmp_path / "log-1")


def rewrite_parquet(folder, change):
    path = next(folder.glob("scenario_*.parquet"))
    table = change(pq.read_table(path))
    pq.write_table(table, path)
    return path


def rewrite_map(folder, change, pattern="log_map_archive_*.json"):
    path = next(folder.rglob(pattern))
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))
    return path


# ---- Argoverse 2 scenarios -------------------------------------------------------------------

def test_av2_scenario_round_trip(scene, av2_dir):
    loaded = load_scenario(av2_dir)
    assert loaded.scene_id == "abc" and loaded.focal_id == "focal" and loaded.default_current_step == 19
    assert loaded.tracks.ids == scene.tracks.ids and loaded.tracks.types == scene.tracks.types
    assert np.array_equal(loaded.tracks.present, scene.tracks.present)
    assert np.array_equal(loaded.tracks.states, scene.tracks.states)
    assert len(loaded.lane_map) == len(scene.lane_map)
    for a, b in zip(loaded.lane_map.lanes(), scene.lane_map.lanes()):
        assert np.allclose(a.centerline, b.centerline) and a.is_intersection == b.is_intersection
        assert a.turn_direction == b.turn_direction and a.has_traffic_control == -1  # AV2 has no such flag
    s, t = encode_sample(loaded, Config()), encode_sample(scene, Config())
    assert np.array_equal(s.agents, t.agents) and np.allclose(s.lanes, t.lanes) and np.array_equal(s.future, t.future)


def test_av2_centrelines_can_come_from_the_boundaries(av2_dir):
    path = next(av2_dir.glob("*.json"))
    stored, derived = load_av2_map(path), load_av2_map(path, centerline_source="boundaries")
    for a, b in zip(stored.centerlines, derived.centerlines):
        assert np.allclose(a[[0, -1]], b[[0, -1]], atol=1e-9)
    # the writer offsets the boundaries +-1.75 m along vertex normals; on the tight junction
    # connectors the midpoint of equal arc-length fractions drifts a few centimetres off the
    # original centreline (inner and outer boundaries differ in length)
    assert np.abs(stored.waypoints(10)[0] - derived.waypoints(10)[0]).max() < 0.1


@pytest.mark.parametrize("column", ["heading", "track_id", "focal_track_id", "timestep"])
def test_av2_missing_column_names_the_file_and_column(av2_dir, column):
    path = rewrite_parquet(av2_dir, lambda t: t.drop_columns([column]))
    with pytest.raises(ValueError, match=f"{path.name}.*missing column\\(s\\) \\['{column}'\\]"):
        load_scenario(av2_dir)


def test_av2_unknown_focal_id(av2_dir):
    def change(t):
        return t.set_column(t.schema.get_field_index("focal_track_id"), "focal_track_id",
                            pa.array(["ghost"] * t.num_rows))
    rewrite_parquet(av2_dir, change)
    with pytest.raises(ValueError, match="focal track 'ghost'.*is not among the"):
        load_scenario(av2_dir)


def test_av2_duplicate_rows_and_bad_values(av2_dir):
    path = next(av2_dir.glob("*.parquet"))
    table = pq.read_table(path)
    pq.write_table(pa.concat_tables([table, table.slice(0, 1)]), path)
    with pytest.raises(ValueError, match="several rows at timestep"):
        load_scenario(av2_dir)
    values = table.column("heading").to_numpy().copy()
    values[5] = np.nan
    pq.write_table(table.set_column(table.schema.get_field_index("heading"), "heading", pa.array(values)), path)
    with pytest.raises(ValueError, match="non-finite position/velocity/heading for track"):
        load_scenario(av2_dir)


def drop_rows(folder, track_id, steps):
    ts = pq.read_table(next(folder.glob("*.parquet"))).to_pydict()
    keep = [not (tid == track_id and t in steps) for tid, t in zip(ts["track_id"], ts["timestep"])]
    rewrite_parquet(folder, lambda t: t.filter(pa.array(keep)))
    return load_scenario(folder)


def test_av2_gap_in_a_neighbours_history_is_zero_padded(scene, av2_dir):
    config = Config()
    before = encode_sample(scene, config)
    neighbour = before.agent_ids[1]
    after = encode_sample(drop_rows(av2_dir, neighbour, (12, 13)), config)
    assert after.agent_ids == before.agent_ids
    slot = 1
    assert np.all(after.agents[slot, 12:14] == 0.0) and np.any(before.agents[slot, 12:14] != 0.0)
    rest = [t for t in range(config.history_steps) if t not in (12, 13)]
    assert np.array_equal(after.agents[slot, rest], before.agents[slot, rest])


def test_av2_gap_in_the_targets_window_is_refused_or_skipped(scene, av2_dir):
    config = Config()
    gapped = drop_rows(av2_dir, "focal", (45,))
    with pytest.raises(ValueError, match="track focal at step 19: the future has missing steps \\[45\\]"):
        encode_sample(gapped, config)
    with pytest.raises(ValueError, match="the focal track cannot be the target at the default step"):
        encode_scene(gapped, config)
    options = EncodingOptions(targets="focal", steps="all", target_history="current")
    assert [x.current_step for x in encode_scene(gapped, config, options)] == list(range(15))  # 14 + 30 < 45


def test_av2_lane_with_fewer_than_two_points_errors_or_is_skipped(av2_dir):
    def change(data):
        first = next(iter(data["lane_segments"].values()))
        first["centerline"] = first["centerline"][:1]
    path = rewrite_map(av2_dir, change)
    with pytest.raises(ValueError, match=f"{path.name}: lane 1 centreline: has 1 point"):
        load_scenario(av2_dir)
    with pytest.warns(UserWarning, match="skipping a bad lane"):
        scene = load_scenario(av2_dir, on_bad_lane="skip")
    assert "1" not in scene.lane_map.ids and scene.lane_map.skipped[0][0] == "1"


@pytest.mark.parametrize("change, match", [
    (lambda d: d.update(lane_segments={}), "no usable lanes"),
    (lambda d: d.pop("lane_segments"), "expected a JSON object with 'lane_segments'"),
    (lambda d: next(iter(d["lane_segments"].values())).update(centerline=[{"x": 1}, {"y": 2}]), "numeric 'x' and 'y'"),
])
def test_av2_bad_maps(av2_dir, change, match):
    rewrite_map(av2_dir, change)
    with pytest.raises(ValueError, match=match):
        load_scenario(av2_dir)


def test_av2_empty_map_is_allowed_only_when_asked(av2_dir):
    rewrite_map(av2_dir, lambda d: d.update(lane_segments={}))
    scene = load_scenario(av2_dir, allow_empty_map=True)
    sample = encode_sample(scene, Config())
    assert not sample.lanes_mask.any()
    validate_batch(stack_samples([sample]), Config(), require_future=True)


def test_av2_folder_must_hold_one_scenario_and_its_map(tmp_path, av2_dir):
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "nothing")
    next(av2_dir.glob("*.json")).unlink()
    with pytest.raises(ValueError, match="expected one log_map_archive"):
        load_scenario(av2_dir)


def test_av2_lane_types_filter(av2_dir):
    assert len(load_av2_map(next(av2_dir.glob("*.json")), lane_types=("VEHICLE",))) > 0
    with pytest.raises(ValueError, match="no usable lanes"):
        load_av2_map(next(av2_dir.glob("*.json")), lane_types=("BUS",))


# ---- Argoverse 2 sensor logs ---------------------------------------------------------------

def test_sensor_log_round_trip(scene, log_dir):
    log = load_sensor_log(log_dir)
    assert log.focal_id is None and log.default_current_step is None and log.city == "SYN"
    assert log.tracks.num_steps == scene.tracks.num_steps
    ego = log.tracks.index("ego")
    assert np.allclose(log.tracks.states[ego, :, :2], scene.tracks.states[0, :, :2], atol=1e-9)
    for k, track_id in enumerate(scene.tracks.ids[1:], start=1):
        j = log.tracks.index(f"uuid-{track_id}")
        p = scene.tracks.present[k]
        assert np.array_equal(log.tracks.present[j], p)
        assert np.allclose(log.tracks.states[j, p, :2], scene.tracks.states[k, p, :2], atol=1e-9)
        assert np.all(angle_diff(log.tracks.states[j, p, 4], scene.tracks.states[k, p, 4]) < 1e-9)
    # the map kept only boundaries: centrelines derived from them match the originals
    for a, b in zip(log.lane_map.centerlines, scene.lane_map.centerlines):
        assert np.allclose(a[[0, -1]], b[[0, -1]], atol=1e-9)
    samples = encode_scene(log, Config())
    assert samples and {s.current_step for s in samples} != {samples[0].current_step}  # every step


def test_sensor_log_velocities_are_differences_over_sweep_times(log_dir):
    log = load_sensor_log(log_dir)
    sweeps = np.unique(feather.read_table(log_dir / "annotations.feather").column("timestamp_ns").to_numpy())
    times = (sweeps - sweeps[0]) / 1e9
    for a in range(log.tracks.num_tracks):
        p = log.tracks.present[a]
        for t in range(1, log.tracks.num_steps):
            if p[t] and p[t - 1]:
                want = (log.tracks.states[a, t, :2] - log.tracks.states[a, t - 1, :2]) / (times[t] - times[t - 1])
                assert np.allclose(log.tracks.states[a, t, 2:4], want, atol=1e-9)


@pytest.mark.parametrize("name, column", [("annotations.feather", "track_uuid"), ("annotations.feather", "qz"),
                                          ("city_SE3_egovehicle.feather", "tx_m")])
def test_sensor_log_missing_column(log_dir, name, column):
    table = feather.read_table(log_dir / name)
    feather.write_feather(table.drop_columns([column]), log_dir / name)
    with pytest.raises(ValueError, match=f"{name}: missing column\\(s\\) \\['{column}'\\]"):
        load_sensor_log(log_dir)


@pytest.mark.parametrize("name, column, value, match", [
    ("annotations.feather", "tx_m", np.nan, "annotations.feather: row 7 \\(track uuid-.*, 3159.* ns\\) has a non-finite "
                                            "cuboid centre"),
    ("annotations.feather", "qw", np.inf, "annotations.feather: row 7 \\(track uuid-.*\\) has a zero or non-finite "
                                          "quaternion"),
    ("city_SE3_egovehicle.feather", "qz", np.nan, "city_SE3_egovehicle.feather: the pose at sweep 3159.* ns .* has a "
                                                  "zero or non-finite quaternion"),
])
def test_sensor_log_bad_values_name_the_row_and_track(log_dir, name, column, value, match):
    table = feather.read_table(log_dir / name)
    values = table.column(column).to_numpy().copy()
    values[7 if name == "annotations.feather" else 6] = value  # the poses alternate sweep, midpoint
    feather.write_feather(table.set_column(table.schema.get_field_index(column), column, pa.array(values)),
                          log_dir / name)
    with pytest.raises(ValueError, match=match):
        load_sensor_log(log_dir)


def test_sensor_log_sweep_without_ego_pose(log_dir):
    table = feather.read_table(log_dir / "city_SE3_egovehicle.feather")
    feather.write_feather(table.slice(1), log_dir / "city_SE3_egovehicle.feather")  # sorted: the first sweep
    with pytest.raises(ValueError, match="no ego pose at sweep timestamp"):
        load_sensor_log(log_dir)


def test_sensor_log_off_grid_sweep(log_dir):
    for name in ("annotations.feather", "city_SE3_egovehicle.feather"):
        table = feather.read_table(log_dir / name)
        t = table.column("timestamp_ns").to_numpy().copy()
        t[t == np.unique(t)[-1]] += 40_000_000  # the last sweep 40 ms late
        feather.write_feather(table.set_column(0, "timestamp_ns", pa.array(t)), log_dir / name)
    with pytest.raises(ValueError, match="ms off the 10 Hz grid"):
        load_sensor_log(log_dir)


def test_sensor_log_track_with_gaps_stays_gapped(log_dir, scene):
    table = feather.read_table(log_dir / "annotations.feather")
    ts = table.column("timestamp_ns").to_numpy()
    uuid = table.column("track_uuid").to_numpy()
    sweeps = np.unique(ts)
    # a moving track observed at steps 8 .. 14, so the gap at 10 .. 12 has neighbours on both sides
    target = next(f"uuid-{tid}" for k, tid in enumerate(scene.tracks.ids) if tid.startswith("vehicle")
                  and scene.tracks.present[k, 8:15].all())
    drop = (uuid == target) & np.isin(ts, sweeps[10:13])
    assert drop.sum() == 3
    feather.write_feather(table.filter(pa.array(~drop)), log_dir / "annotations.feather")
    log = load_sensor_log(log_dir)
    j = log.tracks.index(target)
    assert not log.tracks.present[j, 10:13].any() and np.all(log.tracks.states[j, 10:13] == 0.0)
    assert log.tracks.present[j, [8, 9, 13, 14]].all()
    p, v, t = log.tracks.states[j, :, :2], log.tracks.states[j, :, 2:4], (sweeps - sweeps[0]) / 1e9
    # before the gap: a backward difference; after it: a forward one; never across it
    assert np.allclose(v[9], (p[9] - p[8]) / (t[9] - t[8]), atol=1e-9)
    assert np.allclose(v[13], (p[14] - p[13]) / (t[14] - t[13]), atol=1e-9)


def test_sensor_log_boundary_with_one_point(log_dir):
    def change(data):
        first = next(iter(data["lane_segments"].values()))
        first["left_lane_boundary"] = first["left_lane_boundary"][:1]
    rewrite_map(log_dir, change)
    with pytest.raises(ValueError, match="lane 1 centreline: has 1 point"):
        load_sensor_log(log_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert "1" not in load_sensor_log(log_dir, on_bad_lane="skip").lane_map.ids


def test_sensor_log_missing_files(tmp_path, log_dir):
    with pytest.raises(FileNotFoundError):
        load_sensor_log(tmp_path / "no-log")
    for f in (log_dir / "map").glob("*.json"):
        f.unlink()
    with pytest.raises(ValueError, match="expected one map/log_map_archive"):
        load_sensor_log(log_dir)


# ---- Argoverse 1 -------------------------------------------------------------------------

def test_argoverse1_round_trip_with_a_map_through_the_protocol(scene, tmp_path):
    path = write_argoverse1_csv(scene, tmp_path / "1234.csv", av_id=scene.tracks.ids[1])
    loaded = load_argoverse1(path, scene.lane_map)
    assert loaded.scene_id == "1234" and loaded.focal_id == "focal" and loaded.default_current_step == 19
    assert loaded.city == "PIT" and loaded.tracks.raw_types[loaded.tracks.index(scene.tracks.ids[1])] == "AV"
    for k, track_id in enumerate(scene.tracks.ids):
        j = loaded.tracks.index(track_id)
        assert np.array_equal(loaded.tracks.present[j], scene.tracks.present[k])
        assert np.allclose(loaded.tracks.states[j, :, :2], scene.tracks.states[k, :, :2], atol=1e-9)
    # moving vehicles: displacement headings close to the generator's headings
    f = loaded.tracks.index("focal")
    assert np.median(angle_diff(loaded.tracks.states[f, 5:, 4], scene.tracks.states[0, 5:, 4])) < math.radians(5)
    sample = encode_sample(loaded, Config())
    validate_batch(stack_samples([sample]), Config(), require_future=True)
    assert sample.lanes_mask.all()


def test_argoverse1_parked_car_takes_the_lane_direction(scene, tmp_path):
    parked = [i for i in scene.tracks.ids if i.startswith("parked")]
    assert parked, "the fixture's seed must give a parked car, or this test checks nothing"
    loaded = load_argoverse1(write_argoverse1_csv(scene, tmp_path / "p.csv"), scene.lane_map)
    j, k = loaded.tracks.index(parked[0]), scene.tracks.index(parked[0])
    lane_dir = scene.lane_map.direction_at(scene.tracks.states[k, 0, :2])
    assert np.all(angle_diff(loaded.tracks.states[j, :, 4], lane_dir) < 1e-9)
    without = load_argoverse1(tmp_path / "p.csv", allow_empty_map=True)
    assert np.all(without.tracks.states[without.tracks.index(parked[0]), :, 4] == 0.0)


def fake_av1_api(scene):
    """An object shaped like argoverse-api's ArgoverseMap."""
    segments = {}
    for k, lane in enumerate(scene.lane_map.lanes()):
        segments[1000 + k] = SimpleNamespace(centerline=lane.centerline,
                                             turn_direction=["NONE", "LEFT", "RIGHT"][lane.turn_direction],
                                             is_intersection=bool(lane.is_intersection),
                                             has_traffic_control=bool(lane.has_traffic_control))
    return SimpleNamespace(city_lane_centerlines_dict={"PIT": segments, "MIA": {}})


def test_argoverse1_map_adapter(scene, tmp_path):
    path = write_argoverse1_csv(scene, tmp_path / "9.csv")
    av1_map = Argoverse1Map(fake_av1_api(scene))
    loaded = load_argoverse1(path, av1_map)
    assert loaded.lane_map is av1_map("PIT")  # built once per city, cached
    assert np.array_equal(loaded.lane_map.attributes, scene.lane_map.attributes)  # AV1 has all three attributes
    assert loaded.lane_map.ids[0] == "1000"
    with pytest.raises(ValueError, match="no lanes for city 'NYC'"):
        av1_map("NYC")
    with pytest.raises(ValueError, match="no usable lanes"):
        av1_map("MIA")
    with pytest.raises(ValueError, match="city_lane_centerlines_dict"):
        Argoverse1Map(object())


def csv_text(rows):
    return "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize("rows, match", [
    ([f"{0.1 * t:.1f},a,OTHERS,{t},0,PIT" for t in range(30)], "exactly one AGENT track.*found 0"),
    ([f"{0.1 * t:.1f},{k},AGENT,{t},1,PIT" for t in range(30) for k in "ab"], "exactly one AGENT.*found 2"),
    ([f"{0.1 * t:.1f},a,AGENT,{t},0,PIT" for t in range(29)] + ["2.95,a,AGENT,30,0,PIT"], "ms off the 10 Hz grid"),
    ([f"{0.1 * t:.1f},a,AGENT,{t},0,PIT" for t in range(30)] + ["0.0,a,AGENT,9,9,PIT"], "several rows at step 0"),
    ([f"{0.1 * t:.1f},a,AGENT,{t},0,{'PIT' if t else 'MIA'}" for t in range(30)], "one CITY_NAME"),
    ([f"{0.1 * t:.1f},a,{'AGENT' if t else 'OTHERS'},{t},0,PIT" for t in range(30)], "several OBJECT_TYPEs"),
    ([f"{0.1 * t:.1f},a,AGENT,{t},0,PIT" for t in range(30)] + ["0.5,b,CAR,1,1,PIT"], "unknown OBJECT_TYPE"),
    ([f"{0.1 * t:.1f},a,AGENT,x{t},0,PIT" for t in range(30)], "column 'X' has type string; expected a floating-point"),
])
def test_argoverse1_bad_csvs(tmp_path, rows, match):
    path = tmp_path / "bad.csv"
    path.write_text(csv_text(rows))
    with pytest.raises(ValueError, match=match):
        load_argoverse1(path, allow_empty_map=True)


def test_argoverse1_missing_column_and_missing_map(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,CITY_NAME\n0.0,a,AGENT,1,PIT\n")
    with pytest.raises(ValueError, match="missing column\\(s\\) \\['Y'\\]"):
        load_argoverse1(path)
    path.write_text(csv_text([f"{0.1 * t:.1f},a,AGENT,{t},0,PIT" for t in range(50)]))
    with pytest.raises(ValueError, match="no map given; pass allow_empty_map=True"):
        load_argoverse1(path)
    assert load_argoverse1(path, lambda city: LaneSet([Lane("l", np.array([[0, 1], [60, 1]]))])).focal_id == "a"
    with pytest.raises(FileNotFoundError):
        load_argoverse1(tmp_path / "none.csv")

"""The single encoder, checked against brute force on synthetic and hand-built scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_scenes_oracles import angle_diff, check_nearest, check_waypoints, rotate, to_city, to_local

from mmtp.spec import Config, small_config, validate_batch
from mmtp.scenes.encoding import (EncodingOptions, SceneEncoder, encode_sample, encode_scene, stack_samples,
                                  windows_config)
from mmtp.scenes.map_protocol import Lane, LaneSet
from mmtp.scenes.scene import Scene, Tracks
from mmtp.scenes.synthetic import generate_scene

CONFIGS = {"paper": Config(), "small": small_config(), "av2": windows_config("av2")}


def scene_for(config, seed):
    return generate_scene(seed, config.history_steps + config.future_steps + 15, config.history_steps)


def check_sample(scene, sample, config):
    """Every property of one sample, against the scene's raw tracks and lanes."""
    tr = scene.tracks
    i, c = tr.index(sample.target_id), sample.current_step
    origin, heading = tr.states[i, c, :2], tr.states[i, c, 4]
    assert np.array_equal(sample.origin, origin) and sample.heading == heading
    validate_batch(stack_samples([sample]), config, require_future=True)
    # the target's history ends at the origin, heading along +x
    assert sample.agents_mask[0] and sample.agent_ids[0] == sample.target_id
    assert np.all(sample.agents[0, -1, [0, 1, 4]] == 0.0)
    # every present slot: the raw states, transformed (complex-number oracle); zeros where unobserved
    window = np.arange(c - config.history_steps + 1, c + 1)
    for slot, agent_id in enumerate(sample.agent_ids):
        if not agent_id:
            assert not sample.agents_mask[slot] and np.all(sample.agents[slot] == 0)
            continue
        a = tr.index(agent_id)
        seen = np.array([t >= 0 and tr.present[a, t] for t in window])
        rows = tr.states[a, np.clip(window, 0, None)]
        got = sample.agents[slot]
        assert np.all(got[~seen] == 0.0)
        assert np.allclose(got[seen, :2], to_local(rows[seen, :2], origin, heading), atol=1e-9)
        assert np.allclose(got[seen, 2:4], rotate(rows[seen, 2:4], -heading), atol=1e-9)
        assert np.all(angle_diff(got[seen, 4], rows[seen, 4] - heading) < 1e-9)
    # neighbours: brute force over every track observed at step c
    dist = {tr.ids[a]: math.hypot(*(tr.states[a, c, :2] - origin)) for a in range(tr.num_tracks)
            if a != i and tr.present[a, c] and tr.types[a] in EncodingOptions().neighbour_types}
    within = sorted((d, tr.index(k), k) for k, d in dist.items() if d <= config.neighbour_radius)
    want = [k for _, _, k in within[: config.max_neighbours]]
    got_ids = [k for k in sample.agent_ids[1:] if k]
    assert got_ids == want
    assert all(np.hypot(*sample.agents[s, -1, :2]) <= config.neighbour_radius + 1e-9
               for s in range(1, len(sample.agent_ids)) if sample.agents_mask[s])
    # lanes: the L nearest by brute force, their waypoints and attributes
    lanes = {lane.id: lane for lane in scene.lane_map.lanes()}
    check_nearest(sample.lane_ids, origin, {k: v.centerline for k, v in lanes.items()}, config.num_lanes)
    for slot, lane_id in enumerate(sample.lane_ids):
        if not lane_id:
            assert not sample.lanes_mask[slot] and np.all(sample.lanes[slot] == 0)
            assert np.all(sample.lane_attributes[slot] == -1)
            continue
        lane = lanes[lane_id]
        assert sample.lane_attributes[slot].tolist() == list(lane.attributes())
        city = to_city(sample.lanes[slot, :, :2], origin, heading)
        assert np.allclose(city[0], lane.centerline[0], atol=1e-9) and np.allclose(city[-1], lane.centerline[-1],
                                                                                   atol=1e-9)
        check_waypoints(sample.lanes[slot], lane.centerline, origin, heading, atol=1e-9)
    # the future: the raw rows after the inverse transform
    future_city = to_city(sample.future, origin, heading)
    assert np.abs(future_city - tr.states[i, c + 1: c + 1 + config.future_steps, :2]).max() < 1e-9


@pytest.mark.parametrize("name", list(CONFIGS))
def test_synthetic_samples_match_brute_force(name):
    config = CONFIGS[name]
    for seed in range(3):
        scene = scene_for(config, seed)
        samples = encode_scene(scene, config, EncodingOptions(targets="all", steps="all", step_stride=7))
        assert samples
        for sample in samples[::3]:
            check_sample(scene, sample, config)


def test_default_sample_is_the_focal_track_at_the_scenes_current_step():
    config = Config()
    scene = scene_for(config, 4)
    sample = encode_sample(scene, config)
    assert sample.target_id == "focal" and sample.current_step == config.history_steps - 1
    assert [s.target_id for s in encode_scene(scene, config)] == ["focal"]
    check_sample(scene, sample, config)


def test_lane_direction_feature_is_the_tangent_relative_to_the_target():
    config = Config()
    scene = scene_for(config, 5)
    sample = encode_sample(scene, config)
    wp, dirs = scene.lane_map.waypoints(config.waypoints_per_lane)
    for slot, lane_id in enumerate(sample.lane_ids):
        k = scene.lane_map.ids.index(lane_id)
        assert np.all(angle_diff(sample.lanes[slot, :, 2], dirs[k] - sample.heading) < 1e-9)
        # and the tangent is the direction of travel between neighbouring waypoints
        d = np.diff(wp[k], axis=0)
        assert np.all(angle_diff(dirs[k][1:-1], np.arctan2(d[1:, 1] + d[:-1, 1], d[1:, 0] + d[:-1, 0])) < 1e-9)


def hand_scene(num_steps=60, gaps=()):
    """Three cars on a straight road along +y at x = 1000 (so the target frame is rotated by 90 deg)."""
    t = np.arange(num_steps)
    ids, states, present = [], [], []
    for k, (x0, speed) in enumerate([(0.0, 10.0), (3.5, 8.0), (-3.5, 12.0)]):
        y = (0.0, 20.0, 60.0)[k] + speed * 0.1 * t
        states.append(np.stack([1000 + np.full(num_steps, x0), y, np.zeros(num_steps), np.full(num_steps, speed),
                                np.full(num_steps, math.pi / 2)], axis=-1))
        present.append(np.ones(num_steps, bool))
        ids.append(f"car{k}")
    present = np.stack(present)
    for track, steps in gaps:
        present[track, list(steps)] = False
    lanes = [Lane(f"lane{k}", np.array([[1000 + x, -100.0], [1000 + x, 400.0]]), 0, 0, -1)
             for k, x in enumerate([0.0, 3.5, -3.5])]
    return Scene("hand", "test", Tracks(ids, ["vehicle"] * 3, np.stack(states), present), LaneSet(lanes),
                 focal_id="car0", default_current_step=19)


def test_hand_built_scene_by_value():
    config = small_config().replace(history_steps=5, future_steps=4, max_neighbours=3)
    scene = hand_scene()
    s = encode_sample(scene, config, "car1", 10)
    # car1 at step 10: (1003.5, 28); heading +y, so city +y is local +x and city +x is local -y
    assert np.allclose(s.agents[0, :, 0], 0.8 * np.arange(-4, 1)) and np.allclose(s.agents[0, :, 1], 0.0)
    assert np.allclose(s.agents[0, :, 2:5], [8.0, 0.0, 0.0])
    assert s.agent_ids == ("car1", "car0", "", "")  # car2 at (996.5, 72) is 44.6 m away, beyond 30 m
    assert s.agents_mask.tolist() == [True, True, False, False]
    assert np.allclose(s.agents[1, -1], [10.0 - 28.0, 3.5, 10.0, 0.0, 0.0])  # car0 at (1000, 10)
    assert np.allclose(s.future, np.stack([0.8 * np.arange(1, 5), np.zeros(4)], axis=-1))
    assert s.lane_ids[:3] == ("lane1", "lane0", "lane2") and np.allclose(s.lanes[0, :, 1], 0.0)
    assert np.allclose(s.lanes[:3, :, 2], 0.0)  # every lane runs along the target's heading


def test_missing_history_steps_are_zero_rows_and_a_gap_in_the_future_is_refused():
    config = small_config().replace(history_steps=6, future_steps=4, max_neighbours=3)
    scene = hand_scene(gaps=[(1, (8, 9)), (0, (16,))])
    s = encode_sample(scene, config, "car0", 10)
    slot = s.agent_ids.index("car1")
    assert np.all(s.agents[slot, 3:5] == 0.0) and np.all(s.agents[slot, [0, 1, 2, 5], 2] == 8.0)
    with pytest.raises(ValueError, match="track car0 at step 12: the future has missing steps \\[16\\]"):
        encode_sample(scene, config, "car0", 12)
    with pytest.raises(ValueError, match="target_history='full' needs steps 14 .. 19 observed; missing \\[16\\]"):
        encode_sample(scene, config, "car0", 19)
    with pytest.raises(ValueError, match="not observed at the current step"):
        encode_sample(scene, config, "car0", 16)
    s = encode_sample(scene, config, "car1", 10, options=EncodingOptions(target_history="current"))
    assert np.all(s.agents[0, 3:5] == 0.0) and np.all(s.agents[0, -1, [0, 1, 4]] == 0.0)
    # before the scene starts: zero rows too
    s = encode_sample(scene, config, "car0", 2, options=EncodingOptions(target_history="current"))
    assert np.all(s.agents[0, :3] == 0.0) and np.any(s.agents[0, 3:] != 0.0)


def test_ineligible_targets_are_refused_with_the_reason():
    config = Config()
    scene = hand_scene(num_steps=40)
    with pytest.raises(ValueError, match="'nobody' is not among the 3 tracks"):
        encode_sample(scene, config, "nobody", 19)
    with pytest.raises(ValueError, match="a 30-step future needs steps up to 50, the scene ends at 39"):
        encode_sample(scene, config, "car0", 20)
    with pytest.raises(ValueError, match="steps 0 .. 39"):
        encode_sample(scene, config, "car0", 45)
    with pytest.raises(ValueError, match="the focal track cannot be the target at the default step"):
        encode_scene(scene, config.replace(future_steps=25))
    pedestrians = EncodingOptions(target_types=("pedestrian",))
    with pytest.raises(ValueError, match="not a target type"):
        encode_sample(scene, config, "car0", 5, options=pedestrians)
    # a track given by index: in range, or refused (a negative index would pick the last track)
    assert encode_sample(hand_scene(), config, 1, 19).target_id == "car1"
    for bad in (-1, 3):
        with pytest.raises(ValueError, match=f"track index {bad} is outside 0 .. 2"):
            encode_sample(scene, config, bad, 19)


def test_selection_modes():
    config = small_config()
    scene = scene_for(config, 0)
    enc = SceneEncoder(scene, config, EncodingOptions(targets="all", steps="all"))
    pairs = enc.selection()
    eligible = enc.eligible()
    assert sorted(pairs) == sorted(map(tuple, np.argwhere(eligible).tolist()))
    strided = SceneEncoder(scene, config, EncodingOptions(targets="all", steps="all", step_stride=4)).selection()
    assert {c for _, c in strided} == {c for _, c in pairs if (c - config.history_steps + 1) % 4 == 0}
    capped = SceneEncoder(scene, config, EncodingOptions(targets="all", steps="all", max_samples_per_scene=7))
    assert len(capped.selection()) == 7 and set(capped.selection()) <= set(pairs)
    at_default = SceneEncoder(scene, config, EncodingOptions(targets="all")).selection()
    assert {c for _, c in at_default} == {scene.default_current_step} and at_default[0][0] == 0  # focal first
    focal_all = SceneEncoder(scene, config, EncodingOptions(targets="focal", steps="all")).selection()
    assert {a for a, _ in focal_all} == {0} and len(focal_all) == int(eligible[0].sum())
    no_focal = Scene("x", "test", scene.tracks, scene.lane_map)
    with pytest.raises(ValueError, match="no focal track"):
        SceneEncoder(no_focal, config, EncodingOptions(targets="focal")).selection()
    assert SceneEncoder(no_focal, config).selection() == pairs  # default: all targets, all steps


def test_a_scene_takes_any_lane_map():
    class MyMap:
        def lanes(self):
            return hand_scene().lane_map.lanes()

    config = Config()
    own = hand_scene()
    scene = Scene("mine", "test", own.tracks, MyMap(), focal_id="car0", default_current_step=19)
    assert isinstance(scene.lane_map, LaneSet)
    assert np.array_equal(encode_sample(scene, config).lanes, encode_sample(own, config).lanes)
    with pytest.raises(ValueError, match="no map given"):
        Scene("none", "test", own.tracks, None)


def test_an_empty_map_gives_every_lane_masked():
    config = Config()
    scene = hand_scene()
    scene.lane_map = LaneSet([], allow_empty=True)
    s = encode_sample(scene, config)
    assert not s.lanes_mask.any() and np.all(s.lanes == 0) and np.all(s.lane_attributes == -1)
    validate_batch(stack_samples([s]), config, require_future=True)


def test_options_and_config_are_validated():
    with pytest.raises(ValueError, match="targets"):
        EncodingOptions(targets="everyone")
    with pytest.raises(ValueError, match="step_stride"):
        EncodingOptions(step_stride=0)
    with pytest.raises(ValueError, match="unknown types"):
        EncodingOptions(target_types=("car",))
    opts = EncodingOptions(targets="all", target_types=("vehicle",), max_samples_per_scene=3)
    assert EncodingOptions.from_dict(opts.to_dict()) == opts
    with pytest.raises(ValueError, match="waypoint_dim 3"):
        SceneEncoder(hand_scene(), Config(waypoint_dim=4))
    with pytest.raises(ValueError, match="windows"):
        windows_config("long")
    assert (windows_config("av2").history_steps, windows_config("av2").future_steps) == (50, 60)
    with pytest.raises(ValueError, match="no samples"):
        stack_samples([])

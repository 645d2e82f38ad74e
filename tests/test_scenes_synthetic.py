"""The synthetic generator: seeded, road geometry as specified, plausible kinematics, fast samples."""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_scenes_oracles import angle_diff, polyline_distance

from mmtp.spec import Config, small_config, validate_batch
from mmtp.scenes.encoding import EncodingOptions
from mmtp.scenes.lanes import turn_direction
from mmtp.scenes.synthetic import generate_scene, synthetic_batch, synthetic_samples

SEEDS = range(12)


@pytest.fixture(scope="module")
def scenes():
    return [generate_scene(seed) for seed in SEEDS]


def test_same_seed_same_scene_and_different_seeds_differ():
    a, b, c = generate_scene(7), generate_scene(7), generate_scene(8)
    assert a.tracks.ids == b.tracks.ids and np.array_equal(a.tracks.states, b.tracks.states)
    assert np.array_equal(a.tracks.present, b.tracks.present) and a.lane_map.ids == b.lane_map.ids
    assert all(np.array_equal(p, q) for p, q in zip(a.lane_map.centerlines, b.lane_map.centerlines))
    assert a.tracks.states.shape != c.tracks.states.shape or not np.array_equal(a.tracks.states, c.tracks.states)


def test_roads_have_straight_turning_and_branching_lanes_and_intersections(scenes):
    turns = set()
    for scene in scenes:
        lm = scene.lane_map
        turns |= set(lm.attributes[:, 0].tolist())
        assert len(lm) > 40  # more lanes than the encoder keeps, so the choice matters
        assert (lm.attributes[:, 1] == 1).any() and (lm.attributes[:, 1] == 0).any()
        # branching: some lane end is the start of two or more intersection lanes
        starts = [tuple(np.round(p[0], 6)) for p, a in zip(lm.centerlines, lm.attributes) if a[1] == 1]
        assert max(starts.count(s) for s in starts) >= 2
    assert turns == {0, 1, 2}
    assert {int(s.lane_map.attributes[:, 2].max()) for s in scenes} == {0, 1}  # signalised and not


def test_construction_turn_labels_agree_with_the_geometric_derivation(scenes):
    for scene in scenes:
        for lane in scene.lane_map.lanes():
            assert turn_direction(lane.centerline) == lane.turn_direction, lane.id


def test_vehicles_move_plausibly_along_lanes(scenes):
    for scene in scenes:
        tr = scene.tracks
        for a in range(tr.num_tracks):
            if tr.types[a] != "vehicle" or tr.ids[a].startswith("parked"):
                continue
            steps = np.flatnonzero(tr.present[a])
            st = tr.states[a, steps]
            speed = np.hypot(st[:, 2], st[:, 3])
            assert speed.max() <= 16.0 + 1e-9
            run = np.flatnonzero(np.diff(steps) == 1)  # consecutive observations
            accel = np.diff(speed)[run] / 0.1
            assert np.all(np.abs(accel) < 6.0), (scene.scene_id, tr.ids[a], np.abs(accel).max())
            moving = speed > 0.5
            direction = np.arctan2(st[:, 3], st[:, 2])
            assert np.all(angle_diff(direction[moving], st[moving, 4]) < 1e-9)  # velocity along the heading
            disp = np.hypot(*np.diff(st[:, :2], axis=0).T)[run] / 0.1
            assert np.all(np.abs(disp - 0.5 * (speed[run] + speed[run + 1])) < 1.0)
            # on the road: within half a lane (plus wander) of some centreline
            for k in steps[:: max(1, len(steps) // 4)]:
                p = tr.states[a, k, :2]
                near = scene.lane_map.nearest(p, 1)[0][0]
                assert polyline_distance(p, scene.lane_map.centerlines[near]) < 1.0


def test_parked_cars_and_pedestrians(scenes):
    parked = [(s, a) for s in scenes for a, i in enumerate(s.tracks.ids) if i.startswith("parked")]
    walkers = [(s, a) for s in scenes for a, t in enumerate(s.tracks.types) if t == "pedestrian"]
    assert parked and walkers
    for s, a in parked:
        st = s.tracks.states[a]
        assert np.all(st[:, 2:4] == 0.0) and np.ptp(st[:, 4]) == 0.0 and np.ptp(st[:, :2], axis=0).max() < 0.5
    for s, a in walkers:
        speed = np.hypot(*s.tracks.states[a, :, 2:4].T)
        assert np.all((speed >= 0.8) & (speed <= 1.6))


def test_focal_vehicle_is_observed_throughout_and_some_tracks_have_gaps(scenes):
    gaps = 0
    for scene in scenes:
        f = scene.tracks.index(scene.focal_id)
        assert scene.tracks.present[f].all()
        for p in scene.tracks.present:
            idx = np.flatnonzero(p)
            gaps += bool(len(idx) and idx[-1] - idx[0] + 1 != len(idx))
    assert gaps > 0


def test_generate_scene_checks_its_sizes():
    with pytest.raises(ValueError, match="history_steps"):
        generate_scene(0, num_steps=10, history_steps=20)


@pytest.mark.parametrize("config", [Config(), small_config(), Config(history_steps=50, future_steps=60)],
                         ids=["paper", "small", "av2"])
def test_synthetic_samples_are_valid_batches_of_exactly_n(config):
    samples = synthetic_samples(config, 37, seed=3)
    assert len(samples) == 37
    batch = synthetic_batch(config, 37, seed=3)
    validate_batch(batch, config, require_future=True)
    assert batch["agents"].shape == (37, config.num_agents, config.history_steps, 5)
    assert np.array_equal(batch["agents"], np.stack([s.agents for s in samples]))  # deterministic
    assert batch["lanes_mask"].sum(axis=1).min() == config.num_lanes
    assert batch["agents_mask"][:, 1:].any()  # neighbours are there


def test_synthetic_samples_refuse_options_that_select_nothing(monkeypatch):
    from mmtp.scenes import synthetic

    monkeypatch.setattr(synthetic, "MAX_EMPTY_SCENES", 3)
    with pytest.raises(ValueError, match="3 scenes gave no sample"):  # no buses in these scenes: never ends otherwise
        synthetic_samples(small_config(), 5, options=EncodingOptions(targets="all", target_types=("bus",)))


def test_synthetic_samples_are_fast_enough_for_an_embedded_default():
    start = time.perf_counter()
    synthetic_samples(Config(), 500, seed=11)
    assert time.perf_counter() - start < 10.0  # about 0.6 s on this 2-core machine

"""`mmtp.scenes.augment`: a mirrored sample is the encoding of the mirrored scene; a turned sample is
the scene seen in a turned frame (through `Frame`, not through the augmentation's own rotation);
padding stays padding; the draws are the generator's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mmtp.scenes import Frame, Scene, Tracks, encode_scene, generate_scene, stack_samples
from mmtp.scenes.augment import augment_batch, mirror, rotate
from mmtp.scenes.encoding import EncodingOptions
from mmtp.scenes.map_protocol import Lane, LaneSet
from mmtp.scenes.synthetic import synthetic_batch
from mmtp.spec import Config, small_config, validate_batch
from mmtp.torch_impl.training.baselines import constant_velocity, physics_trajectories

CONFIG = Config(num_lanes=12, max_neighbours=6)
LEFT, RIGHT = 1, 2


def _angle_close(a, b, atol=1e-6):
    """Angles equal modulo 2 pi (the encoder wraps to [-pi, pi]; -pi and pi are one heading)."""
    d = np.angle(np.exp(1j * (np.asarray(a, float) - np.asarray(b, float))))
    np.testing.assert_allclose(d, 0.0, atol=atol)


def _reflected(scene: Scene) -> Scene:
    """The scene reflected across the city's x axis: y, v_y and headings negated, and each lane's
    left turn a right turn and back (its centreline reflected too)."""
    states = scene.tracks.states.copy()
    states[..., 1] *= -1
    states[..., 3] *= -1
    states[..., 4] *= -1
    tracks = Tracks(scene.tracks.ids, scene.tracks.types, states, scene.tracks.present, scene.tracks.raw_types)
    swap = {LEFT: RIGHT, RIGHT: LEFT}
    lanes = [Lane(lane.id, lane.centerline * np.array([1.0, -1.0]), swap.get(lane.turn_direction, lane.turn_direction),
                  lane.is_intersection, lane.has_traffic_control, lane.lane_type) for lane in scene.lane_map.lanes()]
    return dataclasses.replace(scene, tracks=tracks, lane_map=LaneSet(lanes, name="reflected"))


def _scenes():
    return [generate_scene(seed, CONFIG.history_steps + CONFIG.future_steps + 5, CONFIG.history_steps)
            for seed in range(6)]


def test_a_mirrored_sample_is_the_encoding_of_the_mirrored_scene():
    options = EncodingOptions(targets="all", steps="all", step_stride=3)
    turns = 0
    for scene in _scenes():
        original, reflected = encode_scene(scene, CONFIG, options), encode_scene(_reflected(scene), CONFIG, options)
        assert [(s.target_id, s.current_step) for s in original] == [(s.target_id, s.current_step) for s in reflected]
        for a, b in zip(original, reflected):
            assert a.agent_ids == b.agent_ids and a.lane_ids == b.lane_ids  # the same neighbours and lanes, in order
        want, got = stack_samples(reflected), mirror(stack_samples(original))
        for key in ("agents_mask", "lanes_mask", "lane_attributes"):
            assert np.array_equal(got[key], want[key]), key
        for key, angle in (("agents", 4), ("lanes", 2)):
            np.testing.assert_allclose(np.delete(got[key], angle, -1), np.delete(want[key], angle, -1), atol=1e-6)
            _angle_close(got[key][..., angle], want[key][..., angle])
        np.testing.assert_allclose(got["future"], want["future"], atol=1e-6)
        turns += int(np.isin(want["lane_attributes"][..., 0], (LEFT, RIGHT)).sum())
    assert turns > 0  # turning lanes were swapped, not only straight ones


def test_a_turned_sample_is_the_scene_in_a_turned_frame():
    scene = _scenes()[1]
    samples = encode_scene(scene, CONFIG, EncodingOptions(targets="all"))
    angles = np.linspace(-0.4, 0.4, len(samples))
    got = rotate(stack_samples(samples), angles)
    for b, (sample, d) in enumerate(zip(samples, angles)):
        here, turned = sample.frame(), Frame(sample.origin, sample.heading - d)  # a heading estimate off by d
        rows = np.any(sample.agents != 0, axis=-1) & sample.agents_mask[:, None]
        states = turned.states_to_local(here.states_to_city(sample.agents[rows]))
        np.testing.assert_allclose(np.delete(got["agents"][b][rows], 4, -1), np.delete(states, 4, -1), atol=1e-6)
        _angle_close(got["agents"][b][rows][:, 4], states[:, 4])
        assert np.array_equal(got["agents"][b][~rows], sample.agents[~rows])  # missing steps stay zero rows
        lanes = sample.lanes[sample.lanes_mask]
        np.testing.assert_allclose(got["lanes"][b][sample.lanes_mask][..., :2],
                                   turned.points_to_local(here.points_to_city(lanes[..., :2])), atol=1e-6)
        _angle_close(got["lanes"][b][sample.lanes_mask][..., 2], turned.angles_to_local(here.angles_to_city(lanes[..., 2])))
        np.testing.assert_allclose(got["future"][b], turned.points_to_local(here.points_to_city(sample.future)), atol=1e-6)


def test_twice_is_once_undone_and_padding_stays_padding():
    batch = validate_batch(synthetic_batch(small_config(), n=8, seed=3), small_config(), require_future=True)
    batch["lanes_mask"][:, -1] = False  # a padded lane slot in every sample
    batch["lanes"][:, -1], batch["lane_attributes"][:, -1] = 0.0, -1
    which = np.arange(8) % 2 == 0
    twice = mirror(mirror(batch, which), which)
    angles = np.linspace(-1.0, 1.0, 8)
    back = rotate(rotate(batch, angles), -angles)
    for key in ("agents", "lanes", "future"):
        np.testing.assert_allclose(twice[key], batch[key], atol=1e-12)
        np.testing.assert_allclose(back[key], batch[key], atol=1e-9)
    once = mirror(batch, which)
    assert np.array_equal(once["agents"][~which], batch["agents"][~which])  # not drawn: untouched
    for out in (once, rotate(batch, angles)):
        assert np.all(out["lanes"][:, -1] == 0) and np.all(out["lane_attributes"][:, -1] == -1)
        padded = ~batch["agents_mask"]
        assert np.all(out["agents"][padded] == batch["agents"][padded])
        assert np.array_equal(out["agents_mask"], batch["agents_mask"])


def test_the_physics_baselines_commute_with_both():
    """Constant velocity and the six physics modes read only the target's state, which both
    augmentations move rigidly: predicting then augmenting equals augmenting then predicting
    (the left and right turn modes trade places under a mirror)."""
    batch = validate_batch(synthetic_batch(CONFIG, n=6, seed=5), CONFIG, require_future=True)
    cv = constant_velocity(batch)[0][:, 0]  # [B, T, 2]
    np.testing.assert_allclose(constant_velocity(mirror(batch))[0][:, 0], cv * [1, -1], atol=1e-9)
    d = np.full(6, 0.3)
    c, s = np.cos(0.3), np.sin(0.3)
    turned = np.stack([c * cv[..., 0] - s * cv[..., 1], s * cv[..., 0] + c * cv[..., 1]], -1)
    np.testing.assert_allclose(constant_velocity(rotate(batch, d))[0][:, 0], turned, atol=1e-9)
    modes = physics_trajectories(batch)
    mirrored = physics_trajectories(mirror(batch))
    np.testing.assert_allclose(mirrored[:, [0, 1, 2, 3, 5, 4]], modes * [1, -1], atol=1e-9)


def test_augment_batch_draws_per_sample_and_checks_its_arguments():
    batch = validate_batch(synthetic_batch(small_config(), n=16, seed=2), small_config(), require_future=True)
    same = augment_batch(batch, np.random.default_rng(0))
    assert all(np.array_equal(same[k], batch[k]) for k in batch)
    assert np.array_equal(augment_batch(batch, np.random.default_rng(0), 1.0)["agents"], mirror(batch)["agents"])
    rng = np.random.default_rng(7)
    which, angles = rng.random(16) < 0.5, rng.normal(0.0, 0.1, 16)
    want = rotate(mirror(batch, which), angles)
    got = augment_batch(batch, np.random.default_rng(7), 0.5, 0.1)
    assert all(np.array_equal(got[k], want[k]) for k in ("agents", "lanes", "lane_attributes", "future"))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="mirror_probability"):
            augment_batch(batch, rng, bad)
    for bad in (-0.1, float("inf")):
        with pytest.raises(ValueError, match="heading_noise"):
            augment_batch(batch, rng, 0.0, bad)

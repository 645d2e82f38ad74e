"""The reference's model parts and whole forward pass against the paper-level loop model."""

import numpy as np
import pytest

from mmtp.conformance.batches import random_batch
from mmtp.spec import Config, init_weights, small_config
from mmtp.reference import forward
from mmtp.reference.model import map_encoder, one_hot_lane_attributes
from mmtp.spec.weights import subtree

import independent as ind

CONFIG = small_config()


def _sample(batch, i):
    return {k: v[i] for k, v in batch.items()}


@pytest.mark.parametrize("num_lanes", [5, 0])
def test_forward_matches_independent_loop_model(num_lanes):
    w = init_weights(CONFIG, seed=3)
    batch = random_batch(CONFIG, batch_size=2, seed=11, num_lanes=num_lanes)
    batch["lanes_mask"][0, :2] = False  # some padding in any case
    out = forward(w, batch, CONFIG)
    for i in range(2):
        expected = ind.forward_one(w, _sample(batch, i), CONFIG)
        for key, value in expected.items():
            np.testing.assert_allclose(out[key][i], value, rtol=1e-10, atol=1e-12, err_msg=key)


def test_output_shapes_for_the_paper_config():
    config = Config()
    out = forward(init_weights(config, 0), random_batch(config, 2, seed=0), config)
    b, m, n, l, w, e = 2, 6, 11, 40, 10, 256
    expected = {"trajectories": (b, m, 30, 2), "probabilities": (b, m), "scores": (b, m),
                "agent_attention": (b, 6, n), "map_attention": (b, m, l, w), "agent_features": (b, n, e),
                "waypoint_features": (b, l, w, e), "interaction": (b, e), "map_heads": (b, m, e),
                "mode_features": (b, m, e), "decoder_input": (b, m, 3 * e)}
    assert {k: v.shape for k, v in out.items()} == expected
    assert all(np.all(np.isfinite(v)) for v in out.values())


def test_padded_slots_change_nothing_even_when_nan_or_inf():
    w = init_weights(CONFIG, 5)
    batch = random_batch(CONFIG, 3, seed=2)
    clean = forward(w, batch, CONFIG)
    dirty = {k: v.copy() for k, v in batch.items()}
    dirty["agents"][~dirty["agents_mask"]] = np.nan
    dirty["lanes"][~dirty["lanes_mask"]] = np.inf
    dirty["lane_attributes"][~dirty["lanes_mask"]] = 99  # out of range, but padded
    assert (~batch["agents_mask"]).any() and (~batch["lanes_mask"]).any()
    out = forward(w, dirty, CONFIG)
    for key in clean:
        np.testing.assert_array_equal(out[key], clean[key], err_msg=key)


def test_masked_keys_get_zero_attention_and_present_keys_sum_to_one():
    w = init_weights(CONFIG, 1)
    batch = random_batch(CONFIG, 4, seed=9)
    batch["lanes_mask"][3] = False  # a sample with no lanes at all
    out = forward(w, batch, CONFIG)
    assert np.all(out["agent_attention"][~np.broadcast_to(batch["agents_mask"][:, None], out["agent_attention"].shape)] == 0)
    np.testing.assert_allclose(out["agent_attention"].sum(-1), 1.0, atol=1e-12)
    lane_totals = out["map_attention"].sum(-1)  # [B, M, L]
    assert np.all(lane_totals[np.broadcast_to(~batch["lanes_mask"][:, None], lane_totals.shape)] == 0)
    np.testing.assert_allclose(out["map_attention"][:3].sum((-1, -2)), 1.0, atol=1e-12)
    np.testing.assert_array_equal(out["map_attention"][3], 0.0)
    np.testing.assert_array_equal(out["map_heads"][3], 0.0)
    np.testing.assert_allclose(out["probabilities"].sum(-1), 1.0, atol=1e-12)


def test_each_sample_is_independent_of_the_rest_of_the_batch():
    w = init_weights(CONFIG, 2)
    batch = random_batch(CONFIG, 4, seed=4)
    full = forward(w, batch, CONFIG)
    for i in range(4):
        alone = forward(w, {k: v[i : i + 1] for k, v in batch.items()}, CONFIG)
        for key in full:
            np.testing.assert_allclose(alone[key][0], full[key][i], rtol=1e-12, atol=1e-13, err_msg=key)


def test_max_pool_is_per_lane_over_its_waypoints():
    rng = np.random.default_rng(0)
    p = {"waypoint.weight": rng.normal(size=(3, 4)), "waypoint.bias": rng.normal(size=4),
         "lane_attributes.weight": rng.normal(size=(7, 2)), "lane_attributes.bias": rng.normal(size=2),
         "fusion.weight": np.eye(10)[:, :10], "fusion.bias": np.zeros(10)}
    lanes = rng.normal(size=(1, 2, 5, 3))
    attrs = np.array([[[1, 0, -1], [2, 1, 1]]])
    out = map_encoder(lanes, attrs, p, (3, 2, 2))
    # with an identity fusion, ELU's inverse recovers [e, g, u]; columns 4..8 are the lane max
    e = ind.elu_loop(lanes[0] @ p["waypoint.weight"] + p["waypoint.bias"])
    for lane in range(2):
        for wp in range(5):
            fused = out[0, lane, wp]
            recovered = np.where(fused > 0, fused, np.log1p(fused))
            np.testing.assert_allclose(recovered[4:8], e[lane].max(axis=0), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(recovered[:4], e[lane, wp], rtol=1e-9, atol=1e-12)


def test_one_hot_lane_attributes_with_unknown():
    attrs = np.array([[0, 1, -1], [2, -1, 0], [-1, -1, -1]])
    got = one_hot_lane_attributes(attrs, (3, 2, 2))
    np.testing.assert_array_equal(got, [
        [1, 0, 0, 0, 1, 0, 0],
        [0, 0, 1, 0, 0, 1, 0],
        [0, 0, 0, 0, 0, 0, 0],
    ])


def test_training_mode_dropout_is_seeded_and_differs_from_inference():
    w = init_weights(CONFIG, 0)
    batch = random_batch(CONFIG, 2, seed=1)
    a = forward(w, batch, CONFIG, rng=np.random.default_rng(7))
    b = forward(w, batch, CONFIG, rng=np.random.default_rng(7))
    c = forward(w, batch, CONFIG)
    np.testing.assert_array_equal(a["trajectories"], b["trajectories"])
    assert not np.allclose(a["trajectories"], c["trajectories"])


@pytest.mark.parametrize("key,change,message", [
    ("agents", lambda b: b["agents"][:, :, :-1], "expected shape"),
    ("agents_mask", lambda b: b["agents_mask"].astype(int), "dtype bool"),
    ("agents_mask", lambda b: np.zeros_like(b["agents_mask"]), "slot 0 is the target"),
    ("lanes", lambda b: np.where(np.arange(3) == 1, np.nan, b["lanes"]), "non-finite"),
    ("lane_attributes", lambda b: b["lane_attributes"] + 5, "outside"),
    ("lane_attributes", lambda b: b["lane_attributes"].astype(float), "integer"),
])
def test_bad_batches_are_refused_with_the_key_named(key, change, message):
    w = init_weights(CONFIG, 0)
    batch = random_batch(CONFIG, 2, seed=0)
    batch["lanes_mask"][:] = True
    batch[key] = change(batch)
    with pytest.raises(ValueError, match=message) as info:
        forward(w, batch, CONFIG)
    assert key in str(info.value)


def test_missing_key_is_named():
    batch = random_batch(CONFIG, 1, seed=0)
    del batch["lanes_mask"]
    with pytest.raises(ValueError, match="'lanes_mask'"):
        forward(init_weights(CONFIG, 0), batch, CONFIG)


def test_subtree_strips_the_prefix():
    w = init_weights(CONFIG, 0)
    sub = subtree(w, "agent_encoder")
    assert set(sub) == {"conv.weight", "conv.bias", "lstm.input_weight", "lstm.recurrent_weight", "lstm.bias"}


def test_config_defaults_to_the_papers_and_mismatched_weights_are_named():
    paper = Config()
    out = forward(init_weights(paper, 0), random_batch(paper, 1, seed=0))
    assert out["trajectories"].shape == (1, 6, 30, 2)
    with pytest.raises(ValueError, match="agent_encoder.conv.weight: expected \\(5, 5, 64\\), got \\(3, 5, 6\\)"):
        forward(init_weights(CONFIG, 0), random_batch(paper, 1, seed=0))


@pytest.mark.parametrize("agents,waypoints", [(1, 4), (4, 1), (1, 1)])
def test_one_agent_and_one_waypoint_match_the_loop_model(agents, waypoints):
    """N = 1 (the target alone: it attends to itself only) and W = 1 (a lane's max-pool is its point)."""
    w = init_weights(CONFIG, seed=6)
    batch = random_batch(CONFIG, batch_size=2, seed=5)
    batch["agents"], batch["agents_mask"] = batch["agents"][:, :agents], batch["agents_mask"][:, :agents]
    batch["lanes"] = batch["lanes"][:, :, :waypoints]
    out = forward(w, batch, CONFIG)
    if agents == 1:
        np.testing.assert_array_equal(out["agent_attention"], 1.0)
    for i in range(2):
        expected = ind.forward_one(w, _sample(batch, i), CONFIG)
        for key, value in expected.items():
            np.testing.assert_allclose(out[key][i], value, rtol=1e-10, atol=1e-12, err_msg=key)


def test_future_is_checked_with_its_name():
    from mmtp.spec import validate_batch
    batch = random_batch(CONFIG, 2, seed=0)
    for bad, message in ((np.float64(1.0), "future: expected shape \\(2, 6, 2\\)"),
                         (batch["future"].astype(str), "future: expected a real numeric array"),
                         (batch["future"].astype(complex), "future: expected a real numeric array"),
                         (batch["future"][:1], "future: expected shape \\(2, 6, 2\\)")):
        with np.errstate(all="raise"):
            with pytest.raises(ValueError, match=message):
                validate_batch(dict(batch, future=bad), CONFIG)


def test_a_config_that_is_not_a_config_is_named():
    with pytest.raises(ValueError, match="config: expected a mmtp.spec.Config, got dict"):
        forward(init_weights(CONFIG, 0), random_batch(CONFIG, 1, seed=0), CONFIG.to_dict())
    with pytest.raises(ValueError, match="weights: expected a mapping of canonical names to arrays, got str"):
        forward("weights", random_batch(CONFIG, 1, seed=0), CONFIG)

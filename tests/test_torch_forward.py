"""The torch model against the NumPy reference: outputs, intermediates, padding, edge sizes.

Agreement is measured per output as a fraction of the output's scale,
    err = max |torch - reference| / max |reference|,
with the tolerances documented in `MultiModalTransformer`: 1e-10 in float64 (what summation
order explains; observed ~2e-15) and 1e-5 in float32 (single-precision rounding through the
LSTM and ~12 layers; observed up to 1.3e-6 over seeds and both configurations).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmtp.conformance.batches import random_batch
from mmtp.spec import INTERMEDIATE_KEYS, OUTPUT_KEYS, Config, init_weights, small_config
from mmtp.reference import forward
from mmtp.spec import INPUT_KEYS as INPUTS  # the model's positional inputs, in order
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

ALL_KEYS = OUTPUT_KEYS + INTERMEDIATE_KEYS
TOLERANCE = {torch.float64: 1e-10, torch.float32: 1e-5}
CONFIGS = {"small": small_config(), "paper": Config()}
BATCH_SIZE = {"small": 6, "paper": 2}  # the paper's configuration is costly in the NumPy reference


def make_model(config, seed=0, dtype=torch.float64, attention="fast"):
    return MultiModalTransformer(config, attention).to(dtype).load_canonical(init_weights(config, seed)).eval()


def run(model, batch, dtype=torch.float64):
    x = batch_to_tensors(batch, dtype=dtype)
    with torch.no_grad():
        return model(*(x[k] for k in INPUTS))


def scaled_error(actual: torch.Tensor, expected: np.ndarray) -> float:
    assert tuple(actual.shape) == expected.shape
    if expected.size == 0:
        return 0.0
    scale = max(float(np.abs(expected).max()), 1e-300)
    return float(np.abs(actual.detach().double().numpy() - expected).max()) / scale


def assert_matches_reference(out, ref, dtype, keys=ALL_KEYS):
    errors = {k: scaled_error(out[k], ref[k]) for k in keys}
    worst = max(errors, key=errors.get)
    assert errors[worst] <= TOLERANCE[dtype], f"{worst}: error {errors[worst]:.2e} > {TOLERANCE[dtype]:.0e}; {errors}"


@pytest.mark.parametrize("attention", ["fast", "literal"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("name", ["small", "paper"])
def test_agrees_with_reference(name, dtype, attention):
    config = CONFIGS[name]
    weights = init_weights(config, seed=3)
    batch = random_batch(config, BATCH_SIZE[name], seed=11)
    assert not batch["lanes_mask"].all() and not batch["agents_mask"].all(), "the batch should have padding"
    model = MultiModalTransformer(config, attention).to(dtype).load_canonical(weights).eval()
    out = run(model, batch, dtype)
    assert set(out) == set(ALL_KEYS)
    for key in ALL_KEYS:
        assert out[key].dtype == dtype, key
    assert_matches_reference(out, forward(weights, batch, config), dtype)


def test_padded_slots_with_nan_and_inf_change_nothing():
    config = small_config()
    model = make_model(config)
    batch = random_batch(config, 6, seed=5)
    dirty = {k: v.copy() for k, v in batch.items()}
    pad_agents, pad_lanes = ~batch["agents_mask"], ~batch["lanes_mask"]
    assert pad_agents.any() and pad_lanes.any()
    dirty["agents"][pad_agents] = np.nan
    dirty["agents"][pad_agents, 0, 0] = np.inf
    dirty["lanes"][pad_lanes] = -np.inf
    dirty["lanes"][pad_lanes, 0, 1] = np.nan
    dirty["lane_attributes"][pad_lanes] = 99  # out of range, but padded
    clean, noisy = run(model, batch), run(model, dirty)
    for key in ALL_KEYS:
        assert torch.isfinite(noisy[key]).all(), key
        assert torch.equal(clean[key], noisy[key]), key
    assert_matches_reference(noisy, forward(init_weights(config, 0), batch, config), torch.float64)


@pytest.mark.parametrize("attention", ["fast", "literal"])
def test_no_lanes_attends_to_nothing(attention):
    config = small_config()
    model = make_model(config, attention=attention)
    batch = random_batch(config, 3, seed=2, num_lanes=0)
    out = run(model, batch)
    b, m, w = 3, config.num_modes, config.waypoints_per_lane
    assert out["map_attention"].shape == (b, m, 0, w)
    assert out["waypoint_features"].shape == (b, 0, w, config.embed_dim)
    assert torch.equal(out["map_heads"], torch.zeros(b, m, config.embed_dim, dtype=torch.float64))
    assert_matches_reference(out, forward(init_weights(config, 0), batch, config), torch.float64)


@pytest.mark.parametrize("attention", ["fast", "literal"])
def test_all_lanes_padded_attends_to_nothing(attention):
    config = small_config()
    model = make_model(config, attention=attention)
    batch = random_batch(config, 3, seed=4)
    batch["lanes_mask"][:] = False
    batch["lanes_mask"][1, 0] = True  # sample 1 keeps one lane: only the others attend to nothing
    batch["lanes"][~batch["lanes_mask"]] = np.nan
    out = run(model, batch)
    for b in (0, 2):
        assert torch.equal(out["map_attention"][b], torch.zeros_like(out["map_attention"][b]))
        assert torch.equal(out["map_heads"][b], torch.zeros_like(out["map_heads"][b]))
    # sample 1: all weight on the one present lane, each mode's weights sum to one
    assert torch.allclose(out["map_attention"][1, :, 0].sum(-1), torch.ones(config.num_modes, dtype=torch.float64))
    assert torch.equal(out["map_attention"][1, :, 1:], torch.zeros_like(out["map_attention"][1, :, 1:]))
    assert_matches_reference(out, forward(init_weights(config, 0), batch, config), torch.float64)


@pytest.mark.parametrize("num_agents, num_lanes, waypoints", [(1, 1, 1), (7, 9, 2), (2, 3, 13)])
def test_any_number_of_agents_lanes_and_waypoints(num_agents, num_lanes, waypoints):
    config = small_config().replace(waypoints_per_lane=waypoints)
    batch = random_batch(config, 3, seed=num_lanes, num_agents=num_agents, num_lanes=num_lanes)
    out = run(make_model(config), batch)
    assert out["agent_attention"].shape == (3, config.num_heads, num_agents)
    assert out["map_attention"].shape == (3, config.num_modes, num_lanes, waypoints)
    assert_matches_reference(out, forward(init_weights(config, 0), batch, config), torch.float64)


def test_attention_weights_are_distributions_over_present_slots():
    config = small_config()
    batch = random_batch(config, 6, seed=8)
    out = run(make_model(config), batch)
    agent_mask = torch.from_numpy(batch["agents_mask"])[:, None, :].expand_as(out["agent_attention"])
    assert torch.equal(out["agent_attention"][~agent_mask], torch.zeros(int((~agent_mask).sum()), dtype=torch.float64))
    assert torch.allclose(out["agent_attention"].sum(-1), torch.ones(6, config.num_heads, dtype=torch.float64))
    lane_mask = torch.from_numpy(batch["lanes_mask"])[:, None, :, None].expand_as(out["map_attention"])
    assert (out["map_attention"][~lane_mask] == 0).all()
    assert torch.allclose(out["map_attention"].sum((-1, -2)), torch.ones(6, config.num_modes, dtype=torch.float64))
    assert torch.allclose(out["probabilities"].sum(-1), torch.ones(6, dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_fast_and_literal_attention_agree(dtype):
    """The folded formulation is an exact rewrite: float64 agrees to rounding, float32 to ~1e-6."""
    config = Config()
    batch = random_batch(config, 3, seed=21)
    fast, literal = (run(make_model(config, 1, dtype, a), batch, dtype) for a in ("fast", "literal"))
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}[dtype]
    for key in ALL_KEYS:
        ref = literal[key].double().numpy()
        assert scaled_error(fast[key], ref) <= tol, key


def test_eval_is_deterministic_and_train_applies_dropout():
    config = small_config()
    model = make_model(config)
    batch = random_batch(config, 4, seed=1)
    first, second = run(model, batch), run(model, batch)
    for key in ALL_KEYS:
        assert torch.equal(first[key], second[key]), key
    model.train()
    torch.manual_seed(0)
    a = run(model, batch)
    b = run(model, batch)
    assert not torch.equal(a["trajectories"], b["trajectories"])
    assert not torch.equal(a["trajectories"], first["trajectories"])
    model.eval()
    assert torch.equal(run(model, batch)["trajectories"], first["trajectories"])
    # without dropout, training mode computes the inference function
    no_dropout = make_model(config.replace(dropout=0.0)).train()
    assert torch.equal(run(no_dropout, batch)["trajectories"], first["trajectories"])


# Inference runs the LSTM fused, gradient runs stepwise (torch_impl/layers/lstm.py): the two
# agree to rounding, within the model's documented agreement with the reference (observed
# 2.6e-6 in float32, on the lone sequence's scores).
GRAD_MODES_AGREE = TOLERANCE


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("attention", ["fast", "literal"])
def test_inference_and_gradient_runs_agree_to_rounding(attention, dtype):
    """The gradient of a run is that of the outputs an inference run gives, to rounding. For a
    lone sequence (B = N = 1) with no lanes the modes tie to rounding, and each run's best
    mode is a minimum of the other run's FDEs to rounding (which one wins a tie decided by
    the last bit may differ between the two runs)."""
    from mmtp.torch_impl import loss

    config = small_config()
    model = make_model(config, dtype=dtype, attention=attention)
    for batch in (random_batch(config, 1, seed=0, num_agents=1, num_lanes=0), random_batch(config, 4, seed=1)):
        x = batch_to_tensors(batch, dtype=dtype)
        with torch.no_grad():
            inference = model(*(x[k] for k in INPUTS))
        with_grad = model(*(x[k] for k in INPUTS))
        for key in ALL_KEYS:
            assert scaled_error(inference[key], with_grad[key].detach().numpy()) <= GRAD_MODES_AGREE[dtype], key
        terms = [loss(out["trajectories"].detach(), out["scores"].detach(), x["future"])
                 for out in (inference, with_grad)]
        fdes = [t["final_displacement_errors"].double() for t in terms]
        for mine, other in ((0, 1), (1, 0)):
            chosen = fdes[other].gather(1, terms[mine]["best_mode"][:, None])[:, 0]
            assert torch.allclose(chosen, fdes[other].min(dim=1).values, rtol=GRAD_MODES_AGREE[dtype], atol=0)


class _KeepAll:
    """A stand-in generator for the reference's dropout: keeps every unit (x / (1 - rate))."""

    def random(self, shape):
        return np.ones(shape)


def test_dropout_sits_exactly_where_the_reference_puts_it():
    """Train mode with every dropout keeping all units scales by 1 / (1 - rate) at each place
    where dropout is applied; the reference does the same with a keep-all generator. The
    outputs agree only if dropout is applied at the same places, the same number of times."""
    config = small_config().replace(dropout=0.5)  # a large rate: each misplaced x2 is visible
    weights = init_weights(config, seed=2)
    batch = random_batch(config, 4, seed=3)
    ref = forward(weights, batch, config, rng=_KeepAll())
    model = MultiModalTransformer(config).double().load_canonical(weights).train()
    hooks = [m.register_forward_hook(lambda mod, inp, out: inp[0] / (1.0 - mod.p))
             for m in model.modules() if isinstance(m, torch.nn.Dropout)]
    out = run(model, batch)
    for h in hooks:
        h.remove()
    assert_matches_reference(out, ref, torch.float64)
    assert scaled_error(run(model.eval(), batch)["trajectories"], ref["trajectories"]) > 1e-3  # it matters


def test_float_inputs_are_cast_to_the_model_dtype():
    config = small_config()
    model = make_model(config, dtype=torch.float32)
    x = batch_to_tensors(random_batch(config, 2, seed=0), dtype=torch.float64)
    with torch.no_grad():
        out = model(*(x[k] for k in INPUTS))
    assert out["trajectories"].dtype == torch.float32


def test_input_errors_name_the_argument():
    config = small_config()
    model = make_model(config)
    x = batch_to_tensors(random_batch(config, 2, seed=0), dtype=torch.float64)
    args = [x[k] for k in INPUTS]
    bad = list(args)
    bad[2] = args[2][..., :2]
    with pytest.raises(ValueError, match=r"batch\[.lanes.\]: expected shape \(2, 5, 4, 3\)"):
        model(*bad)
    bad = list(args)
    bad[4] = args[4].long()
    with pytest.raises(ValueError, match=r"batch\[.lanes_mask.\]: expected dtype bool"):
        model(*bad)
    bad = list(args)
    bad[3] = args[3].double()
    with pytest.raises(ValueError, match=r"batch\[.lane_attributes.\]: expected an integer array"):
        model(*bad)
    bad = list(args)
    bad[0] = args[0].to("meta")
    with pytest.raises(ValueError, match="agents: expected a tensor on the model's device cpu, got meta"):
        model(*bad)
    with pytest.raises(ValueError, match="attention: expected one of"):
        MultiModalTransformer(config, attention="flash")


def test_batch_to_tensors():
    config = small_config()
    batch = random_batch(config, 2, seed=0)
    x = batch_to_tensors(batch, dtype=torch.float64)
    assert set(x) == set(batch)
    assert x["agents_mask"].dtype == torch.bool and x["lane_attributes"].dtype == torch.int64
    assert x["future"].dtype == torch.float64 and np.array_equal(x["agents"].numpy(), batch["agents"])
    with pytest.raises(ValueError, match=r"missing keys \['lanes_mask'\]"):
        batch_to_tensors({k: v for k, v in batch.items() if k != "lanes_mask"})
    with pytest.raises(ValueError, match=r"unknown keys \['lane_mask'\]"):
        batch_to_tensors({**batch, "lane_mask": batch["lanes_mask"]})
    with pytest.raises(ValueError, match=r"batch\['agents_mask'\]: expected dtype bool"):
        batch_to_tensors({**batch, "agents_mask": batch["agents_mask"].astype(int)})
    with pytest.raises(ValueError, match="dtype: expected a floating-point"):
        batch_to_tensors(batch, dtype=torch.int32)
    # with a configuration the reference's validation runs first: NaN in a present slot is refused
    broken = {**batch, "agents": batch["agents"].copy()}
    broken["agents"][0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite value in a present slot"):
        batch_to_tensors(broken, config=config)


def test_forward_batch_is_forward_on_a_dict_of_tensors():
    config = small_config()
    model = make_model(config)
    x = batch_to_tensors(random_batch(config, 3, seed=6), dtype=torch.float64)  # with a "future": ignored
    with torch.no_grad():
        by_dict, by_args = model.forward_batch(x), model(*(x[k] for k in INPUTS))
    for key in ALL_KEYS:
        assert torch.equal(by_dict[key], by_args[key]), key
    with pytest.raises(ValueError, match=r"batch: missing keys \['lanes_mask'\]"):
        model.forward_batch({k: v for k, v in x.items() if k != "lanes_mask"})

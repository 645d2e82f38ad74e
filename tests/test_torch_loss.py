"""The torch loss against the reference's, winner-take-all gradients, and a training step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmtp.conformance.batches import random_batch
from mmtp.spec import init_weights, small_config
from mmtp.reference import loss as reference_loss
from mmtp.spec import INPUT_KEYS as INPUTS  # the model's positional inputs, in order
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, loss

TERMS = ("loss", "score_loss", "trajectory_loss")


def random_predictions(seed, b=5, m=6, t=30):
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)
    trajectories = future[:, None] + rng.normal(0.0, 2.0, (b, m, t, 2)) * np.linspace(0.1, 1.0, t)[:, None]
    scores = rng.normal(0.0, 2.0, (b, m))
    return trajectories, scores, future


@pytest.mark.parametrize("alpha, beta", [(0.5, 1.0), (2.0, 0.3)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_loss_matches_reference(dtype, alpha, beta):
    y, s, f = random_predictions(seed=1)
    ref = reference_loss(y, s, f, alpha=alpha, beta=beta)
    out = loss(torch.tensor(y, dtype=dtype), torch.tensor(s, dtype=dtype), torch.tensor(f, dtype=dtype),
               alpha=alpha, beta=beta)
    assert set(out) == set(ref)
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}[dtype]
    for key in TERMS:
        assert out[key].shape == () and out[key].dtype == dtype
        assert abs(float(out[key]) - float(ref[key])) <= tol * abs(float(ref[key])), key
    assert torch.equal(out["best_mode"], torch.from_numpy(ref["best_mode"]))
    for key in ("soft_targets", "final_displacement_errors"):
        assert np.allclose(out[key].double().numpy(), ref[key], rtol=tol, atol=tol), key


def test_ties_pick_the_first_best_mode_like_the_reference():
    y, s, f = random_predictions(seed=2, b=3, m=4, t=5)
    y[0, 3, -1] = y[0, 1, -1] = f[0, -1] + [0.1, 0.0]  # modes 1 and 3 tie for best in sample 0
    y[0, [0, 2], -1] = f[0, -1] + 5.0
    y[1] = y[1, :1]  # every mode identical in sample 1: mode 0
    ref = reference_loss(y, s, f)
    out = loss(torch.tensor(y), torch.tensor(s), torch.tensor(f))
    assert ref["best_mode"][0] == 1 and ref["best_mode"][1] == 0
    assert torch.equal(out["best_mode"], torch.from_numpy(ref["best_mode"]))
    for key in TERMS:
        assert float(out[key]) == pytest.approx(float(ref[key]), rel=1e-12)


def test_float32_predictions_get_the_reference_best_mode():
    """Two modes one float32 ulp apart can have FDEs that tie in float32 but not in float64;
    the best mode is decided in float64, as the reference decides it on the same numbers."""
    rng = np.random.default_rng(0)
    for _ in range(1000):
        f = rng.normal(0, 1, (1, 3, 2)).astype(np.float32)
        y = np.repeat(rng.normal(0, 1, (1, 1, 3, 2)).astype(np.float32), 2, axis=1)
        toward = np.sign(f[0, -1, 0] - y[0, 0, -1, 0])
        y[0, 1, -1, 0] = np.nextafter(y[0, 0, -1, 0], y[0, 0, -1, 0] + toward, dtype=np.float32)
        fde32 = torch.linalg.vector_norm(torch.from_numpy(y[:, :, -1] - f[:, None, -1]), dim=-1)
        if fde32[0, 0] == fde32[0, 1]:
            break
    else:
        pytest.fail("no float32 tie found")
    ref = reference_loss(y, np.zeros((1, 2)), f)
    assert ref["best_mode"].tolist() == [1]  # closer in exact arithmetic
    out = loss(torch.from_numpy(y), torch.zeros(1, 2), torch.from_numpy(f))
    assert out["best_mode"].tolist() == [1]


def test_loss_gradients_winner_takes_all_and_soft_targets_are_labels():
    y, s, f = random_predictions(seed=3)
    y_t = torch.tensor(y, requires_grad=True)
    s_t = torch.tensor(s, requires_grad=True)
    out = loss(y_t, s_t, torch.tensor(f))
    b, m, t, _ = y.shape
    j = out["best_mode"]
    (d_traj,) = torch.autograd.grad(out["trajectory_loss"], y_t, retain_graph=True)
    others = torch.ones(b, m, dtype=torch.bool)
    others[torch.arange(b), j] = False
    assert torch.equal(d_traj[others], torch.zeros_like(d_traj[others]))
    # smooth-L1's derivative over B T 2 elements, at the best mode
    diff = y[np.arange(b), j.numpy()] - f
    expected = np.where(np.abs(diff) < 1.0, diff, np.sign(diff)) / (b * t * 2)
    assert np.allclose(d_traj[torch.arange(b), j].numpy(), expected, rtol=1e-12, atol=0)
    # the score loss reaches the trajectories only through the soft targets, which are labels
    d_score_traj, d_score_scores = torch.autograd.grad(out["score_loss"], (y_t, s_t), allow_unused=True,
                                                       retain_graph=True)
    assert d_score_traj is None or torch.equal(d_score_traj, torch.zeros_like(d_score_traj))
    # d L_score / d s = (softmax(s) - p_gt) / B
    expected = (torch.softmax(s_t.detach(), 1) - out["soft_targets"]) / b
    assert torch.allclose(d_score_scores, expected, rtol=1e-12, atol=1e-15)
    assert not out["soft_targets"].requires_grad and not out["final_displacement_errors"].requires_grad


def test_loss_errors_name_the_argument():
    y, s, f = (torch.tensor(a) for a in random_predictions(seed=0, b=2, m=3, t=4))
    with pytest.raises(ValueError, match=r"trajectories: expected shape \(B, M, T, 2\)"):
        loss(y[..., 0], s, f)
    with pytest.raises(ValueError, match=r"future: expected shape \(2, 4, 2\)"):
        loss(y, s, f[:, :3])
    with pytest.raises(ValueError, match=r"scores: expected shape \(2, 3\)"):
        loss(y, s[:, :2], f)
    y_nan = y.clone()
    y_nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="trajectories: expected finite values"):
        loss(y_nan, s, f)
    s_inf = s.clone()
    s_inf[1, 2] = float("inf")
    with pytest.raises(ValueError, match="scores: expected finite values"):
        loss(y, s_inf, f)
    assert torch.isnan(loss(y_nan, s, f, validate=False)["loss"])
    with pytest.raises(ValueError, match=r"trajectories: expected shape \(B, M, T, 2\) with B, M, T >= 1, got \(0, 3, 4, 2\)"):
        loss(y[:0], s[:0], f[:0])  # an empty batch: a mean over nothing, not a NaN loss
    with pytest.raises(ValueError, match=r"trajectories: expected shape \(B, M, T, 2\) with B, M, T >= 1, got \(2, 0, 4, 2\)"):
        loss(y[:, :0], s[:, :0], f)


def _model_loss(model, batch):
    x = batch_to_tensors(batch, dtype=torch.float64)
    out = model(*(x[k] for k in INPUTS))
    for key in ("map_heads", "mode_features", "decoder_input"):
        out[key].retain_grad()
    return out, loss(out["trajectories"], out["scores"], x["future"])


@pytest.mark.parametrize("mode", ["eval", "train"])
@pytest.mark.parametrize("attention", ["fast", "literal"])
def test_trajectory_loss_reaches_only_the_best_modes_path(attention, mode):
    """Winner takes all: d L_traj / d (map_heads, decoder_input) of every other mode is exactly 0."""
    config = small_config().replace(num_modes=4)
    model = MultiModalTransformer(config, attention).double().load_canonical(init_weights(config, 5))
    model.train(mode == "train")
    torch.manual_seed(0)
    batch = random_batch(config, 6, seed=9)
    out, terms = _model_loss(model, batch)
    terms["trajectory_loss"].backward()
    best = terms["best_mode"]
    assert len(set(best.tolist())) > 1, "the batch should have different best modes"
    rows = torch.arange(6)
    for key in ("map_heads", "mode_features", "decoder_input"):
        grad = out[key].grad
        others = torch.ones(grad.shape[:2], dtype=torch.bool)
        others[rows, best] = False
        assert torch.equal(grad[others], torch.zeros_like(grad[others])), key
        assert (grad[rows, best].abs().sum(-1) > 0).all(), f"{key}: the best mode must get gradient"


def test_score_loss_reaches_every_mode():
    config = small_config()
    model = MultiModalTransformer(config).double().load_canonical(init_weights(config, 5)).eval()
    out, terms = _model_loss(model, random_batch(config, 4, seed=9))
    terms["score_loss"].backward()
    assert (out["map_heads"].grad.abs().sum(-1) > 0).all()


def test_fast_and_literal_give_the_same_parameter_gradients():
    config = small_config()
    batch = random_batch(config, 5, seed=4)
    grads = {}
    for attention in ("fast", "literal"):
        model = MultiModalTransformer(config, attention).double().load_canonical(init_weights(config, 8)).eval()
        _, terms = _model_loss(model, batch)
        terms["loss"].backward()
        grads[attention] = {n: p.grad.clone() for n, p in model.named_parameters()}
    scale = max(float(g.abs().max()) for g in grads["literal"].values())
    for name, g in grads["literal"].items():
        assert float((grads["fast"][name] - g).abs().max()) <= 1e-10 * scale, name


def test_training_steps_reduce_the_loss_with_finite_gradients():
    config = small_config()
    torch.manual_seed(0)
    model = MultiModalTransformer(config).train()
    batch = batch_to_tensors(random_batch(config, 8, seed=6), dtype=torch.float32)
    optimizer = torch.optim.NAdam(model.parameters(), lr=1e-2)  # the paper's optimiser, a larger rate
    losses = []
    for step in range(15):
        out = model(*(batch[k] for k in INPUTS))
        terms = loss(out["trajectories"], out["scores"], batch["future"], alpha=config.loss_alpha)
        optimizer.zero_grad()
        terms["loss"].backward()
        for name, p in model.named_parameters():
            assert p.grad is not None and torch.isfinite(p.grad).all(), name
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.gradient_clip_norm)
        optimizer.step()
        losses.append(float(terms["loss"].detach()))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-3:]) < 0.9 * np.mean(losses[:3]), losses  # observed ~0.8

"""Training's step and schedule against formulations written here from the paper and PyTorch's docs.

One optimiser step of `train` is recomputed by hand from the same initial weights and batch:
the loss with the run's alpha and beta, its gradient, the global-norm clip
g * min(1, c / (||g|| + 1e-6)), then NAdam's update written out (betas 0.9, 0.999, eps 1e-8,
momentum decay 0.004: PyTorch's `torch.optim.NAdam` algorithm). A trainer that swaps NAdam's
betas, skips the clip, ignores alpha or beta, or halves the learning rate at the wrong epoch
ends the step elsewhere. Fast: a handful of tiny scenes, float64.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mmtp.spec import init_weights  # noqa: E402
from mmtp.spec.schema import LOSS  # noqa: E402
from mmtp.torch_impl import MultiModalTransformer, loss  # noqa: E402
from mmtp.torch_impl.training import TrainSettings, train  # noqa: E402
from training_scenes import junction_config, junction_samples  # noqa: E402

CONFIG = junction_config(embed_dim=8, ffn_dim=8, head_dim=4, conv_channels=4, waypoint_hidden=4,
                         decoder_hidden=(8, 8, 8), num_modes=3)
SAMPLES = [sample for _, sample in junction_samples(CONFIG, speeds=(6.0, 9.0))]


STEPS, BATCH = 2, len(SAMPLES) // 2
TOLERANCE = 1e-5  # of the learning rate, per weight


def _batches():
    """The run's batches as the trainer's data path makes them (in order), float64."""
    from mmtp.torch_impl.training.data import as_dataset, batch_loader, epoch_order, model_inputs, step_batches

    data = as_dataset(SAMPLES, CONFIG)
    batches = step_batches(epoch_order(data.group_sizes, 0, 0, "none"), BATCH)[:STEPS]
    return [model_inputs(b, torch.device("cpu"), torch.float64) for b in batch_loader(data, batches)]


class _NAdam:
    """NAdam as PyTorch documents it (`torch.optim.NAdam`, no weight decay), written out."""

    def __init__(self, lr, beta1=0.9, beta2=0.999, eps=1e-8, psi=0.004):
        self.lr, self.beta1, self.beta2, self.eps, self.psi = lr, beta1, beta2, eps, psi
        self.t, self.mu_product, self.m, self.v = 0, 1.0, {}, {}

    def step(self, params: dict, grads: dict) -> dict:
        self.t += 1
        t, b1, b2 = self.t, self.beta1, self.beta2
        mu = b1 * (1 - 0.5 * 0.96 ** (t * self.psi))
        mu_next = b1 * (1 - 0.5 * 0.96 ** ((t + 1) * self.psi))
        self.mu_product *= mu
        out = {}
        for name, p in params.items():
            g = grads[name]
            self.m[name] = b1 * self.m.get(name, 0.0) + (1 - b1) * g
            self.v[name] = b2 * self.v.get(name, 0.0) + (1 - b2) * g * g
            denom = np.sqrt(self.v[name] / (1 - b2 ** t)) + self.eps
            out[name] = (p - self.lr * (1 - mu) / (1 - self.mu_product) * g / denom
                         - self.lr * mu_next / (1 - self.mu_product * mu_next) * self.m[name] / denom)
        return out


def _by_hand(alpha, beta, clip, lr):
    """The weights after the run's steps, recomputed here; and the gradient norms."""
    model = MultiModalTransformer(CONFIG).to(torch.float64)
    # TrainState.fresh loads the canonical weights into a float32 model, then casts it: a float64
    # run starts from them rounded to float32
    start = {k: v.astype(np.float32).astype(np.float64) for k, v in init_weights(CONFIG, 0).items()}
    model.load_canonical(start)
    optimiser, norms = _NAdam(lr), []
    for inputs, future in _batches():
        out = model(*inputs)
        terms = loss(out["trajectories"], out["scores"], future, alpha, beta)
        params = dict(model.named_parameters())
        grads = torch.autograd.grad(terms[LOSS], list(params.values()))
        grads = {n: g.detach().numpy() for n, g in zip(params, grads)}
        total = math.sqrt(sum(float((g * g).sum()) for g in grads.values()))
        norms.append(total)
        factor = min(1.0, clip / (total + 1e-6)) if clip > 0 else 1.0
        stepped = optimiser.step({n: p.detach().numpy() for n, p in params.items()},
                                 {n: g * factor for n, g in grads.items()})
        with torch.no_grad():
            for name, p in params.items():
                p.copy_(torch.from_numpy(stepped[name]))
    return {n: p.detach().numpy().copy() for n, p in model.named_parameters()}, norms


def _trained(**recipe):
    settings = TrainSettings(epochs=1, batch_size=BATCH, max_steps=STEPS, shuffle="none", dtype="float64",
                             threads=1, seed=0, **recipe)
    result = train(CONFIG, settings, SAMPLES, progress=False)
    return {n: p.detach().numpy() for n, p in result.model.named_parameters()}


@pytest.mark.parametrize("alpha, beta, clip", [(2.5, 0.3, 0.05), (0.0, 3.0, 0.0), (0.5, 1.0, 1e6)])
def test_one_step_is_the_loss_gradient_clipped_then_nadam(alpha, beta, clip):
    lr = 1e-2
    want, norms = _by_hand(alpha, beta, clip, lr)
    if clip == 0.05:
        assert min(norms) > 10 * clip and abs(norms[0] - norms[1]) > 0.1 * norms[0]  # the clip acts, unevenly
    got = _trained(learning_rate=lr, loss_alpha=alpha, smooth_l1_beta=beta, gradient_clip_norm=clip)
    assert set(got) == set(want)
    for name in want:  # NAdam divides by |g| + eps: a tiny gradient's rounding shows at ~1e-6 of lr
        np.testing.assert_allclose(got[name], want[name], rtol=0, atol=TOLERANCE * lr, err_msg=name)


def test_nadams_betas_and_the_clip_move_the_steps_beyond_that_tolerance():
    """Betas swapped, or the clip skipped, in the hand-written steps: far outside the tolerance above."""
    lr = 1e-2
    want, _ = _by_hand(2.5, 0.3, 0.05, lr)
    unclipped, _ = _by_hand(2.5, 0.3, 0.0, lr)
    assert max(float(np.abs(unclipped[n] - want[n]).max()) for n in want) > 100 * TOLERANCE * lr
    swapped = _NAdam(lr, beta1=0.999, beta2=0.9)
    plain = _NAdam(lr)
    p, g = {"w": np.zeros(3)}, {"w": np.array([1.0, -2.0, 0.5])}
    assert np.abs(swapped.step(p, g)["w"] - plain.step(p, g)["w"]).max() > 100 * TOLERANCE * lr


def test_the_step_depends_on_each_recipe_field():
    """The same step with alpha, beta, the clip or the learning rate changed ends elsewhere (so the
    comparison above can tell a trainer that ignores one of them)."""
    base = dict(learning_rate=1e-2, loss_alpha=2.5, smooth_l1_beta=0.3, gradient_clip_norm=0.05)
    reference = _trained(**base)
    for change in (dict(loss_alpha=0.5), dict(smooth_l1_beta=1.0), dict(gradient_clip_norm=0.0),
                   dict(learning_rate=2e-2)):
        other = _trained(**{**base, **change})
        assert max(float(np.abs(other[n] - reference[n]).max()) for n in reference) > 1e-8, change


def test_the_learning_rate_halves_every_lr_halving_epochs():
    settings = TrainSettings(learning_rate=0.08, lr_halving_epochs=3).resolve(CONFIG)
    assert [settings.learning_rate_at(e) for e in range(8)] == [0.08, 0.08, 0.08, 0.04, 0.04, 0.04, 0.02, 0.02]

"""One training step of the production float32 model, as the trainer takes it (train mode,
dropout at the recipe's places, `loss(..., validate=False)`, `backward`), gives the NumPy
reference's gradients within the suite's float32 tolerances.

The reference has no autograd: its gradients are central differences of the float64
reference (step 1e-5) along random unit directions, the soft targets held fixed (they are
labels), as the conformance check `gradients.parameters` takes them. Dropout keeps every unit
in both (a hook scales each torch Dropout's input by 1 / (1 - p), the reference gets a
keep-all generator), so the train-mode arithmetic, scaling included, is compared.

The tolerance is the suite's ("finite_difference", float32) entry of conformance/tolerances.py:
|torch - reference| <= atol + rtol |reference| for each directional derivative. A speed change
to the model, the loss or the training path that changes a gradient beyond float32 rounding
fails here.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

from mmtp.conformance.batches import random_batch
from mmtp.conformance.tolerances import tolerance
from mmtp.reference import forward as reference_forward
from mmtp.reference import loss as reference_loss
from mmtp.spec import INPUT_KEYS, Config, init_weights, small_config
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, loss
from mmtp.torch_impl.bridge import state_dict_to_canonical

STEP = 1e-5
TERMS = ("loss", "score_loss", "trajectory_loss")


class _KeepAll:
    """The reference's dropout generator, keeping every unit (x / (1 - rate))."""

    def random(self, shape):
        return np.ones(shape)


def _reference_terms(weights, batch, config, soft_targets) -> dict[str, float]:
    """The reference's loss terms in train mode (keep-all dropout), the soft targets held fixed."""
    out = reference_forward(weights, batch, config, rng=_KeepAll())
    s = out["scores"]
    shifted = s - s.max(axis=1, keepdims=True)
    log_p = shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))  # [B, M]
    score = float(np.mean(-np.sum(soft_targets * log_p, axis=1)))
    trajectory = float(reference_loss(out["trajectories"], s, batch["future"], config.loss_alpha,
                                      config.smooth_l1_beta)["trajectory_loss"])
    return {"loss": score + config.loss_alpha * trajectory, "score_loss": score, "trajectory_loss": trajectory}


def _training_step_gradients(config, weights, batch) -> dict[str, dict[str, np.ndarray]]:
    """{term: {canonical name: d term / d weight}} from one training step's forward and backward."""
    model = MultiModalTransformer(config).to(torch.float32).load_canonical(weights).train()
    hooks = [m.register_forward_hook(lambda mod, inp, out: inp[0] / (1.0 - mod.p))
             for m in model.modules() if isinstance(m, torch.nn.Dropout)]
    x = batch_to_tensors(batch, dtype=torch.float32)
    grads = {}
    for term in TERMS:
        model.zero_grad(set_to_none=True)
        out = model(*(x[k] for k in INPUT_KEYS))
        terms = loss(out["trajectories"], out["scores"], x["future"], config.loss_alpha, config.smooth_l1_beta,
                     validate=False)
        terms[term].backward()
        grads[term] = state_dict_to_canonical({n: torch.zeros_like(p) if p.grad is None else p.grad
                                               for n, p in model.named_parameters()}, config)  # None: not used
    for h in hooks:
        h.remove()
    return grads


def _directions(weights, rng, groups):
    """Unit directions: one per weight tensor (small configuration), or per layer group."""
    names = list(weights)
    if groups is None:
        subsets = [[n] for n in names]
    else:
        subsets = [[n for n in names if n.startswith(g + ".")] for g in groups]
    for subset in subsets:
        v = {n: rng.normal(0.0, 1.0, weights[n].shape) for n in subset}
        norm = np.sqrt(sum(float(np.sum(a * a)) for a in v.values()))
        yield {n: a / norm for n, a in v.items()}


GROUPS = ("agent_encoder.conv", "agent_encoder.lstm", "map_encoder", "agent_agent", "agent_map", "trajectory_decoder",
          "score_decoder")


# The paper's layer widths (E = 256, 6 heads of 256, the decoders' 768-512-128) on fewer lanes
# and agents: the reference's float64 forward of the full paper configuration takes seconds.
PAPER_WIDTHS = Config().replace(num_lanes=4, waypoints_per_lane=5, max_neighbours=3)


@pytest.fixture
def one_thread():
    """One BLAS and torch thread, as the suite runs (small products spin on a shared machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", ["small", "paper"])
def test_one_training_step_has_the_reference_gradients(name, one_thread):
    config = {"small": small_config(), "paper": PAPER_WIDTHS}[name]
    weights = init_weights(config, seed=3)
    batch = random_batch(config, {"small": 4, "paper": 2}[name], seed={"small": 5, "paper": 2}[name])
    ref_out = reference_forward(weights, batch, config, rng=_KeepAll())
    fdes = np.sort(np.hypot(*np.moveaxis(ref_out["trajectories"][:, :, -1] - batch["future"][:, None, -1], -1, 0)),
                   axis=1)
    assert np.all(fdes[:, 1] - fdes[:, 0] > 1e-3 * (1 + fdes[:, 0])), "a near tie: pick another seed"
    soft = reference_loss(ref_out["trajectories"], ref_out["scores"], batch["future"], config.loss_alpha,
                          config.smooth_l1_beta)["soft_targets"]
    got = _training_step_gradients(config, weights, batch)
    rng = np.random.default_rng(0)
    checked = 0
    for direction in _directions(weights, rng, None if name == "small" else GROUPS):
        plus = _reference_terms({**weights, **{n: weights[n] + STEP * v for n, v in direction.items()}}, batch,
                                config, soft)
        minus = _reference_terms({**weights, **{n: weights[n] - STEP * v for n, v in direction.items()}}, batch,
                                 config, soft)
        for term in TERMS:
            expected = (plus[term] - minus[term]) / (2 * STEP)
            actual = sum(float(np.sum(got[term][n].astype(np.float64) * v)) for n, v in direction.items())
            tol = tolerance("finite_difference", np.float32, f"d {term} / d weights")
            assert abs(actual - expected) <= tol.atol + tol.rtol * abs(expected), (
                f"d {term} / d {sorted(direction)[:3]}...: torch {actual:.6e}, reference {expected:.6e}, "
                f"tolerance {tol.atol} + {tol.rtol} |ref|")
            checked += 1
    assert checked == len(TERMS) * (len(weights) if name == "small" else len(GROUPS))

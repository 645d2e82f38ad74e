"""Deliberately broken implementations: each carries one classic porting bug.

The suite must catch every one with at least one named check (tests/test_conformance_broken.py
asserts exactly which). Forward-pass bugs are built from the reference's own layers, re-wired
in `broken_forward` below (the reference itself is never patched: it is the oracle); the
loss and metric bugs wrap the reference's; the soft-target bug needs autograd and wraps the
torch adapter.

    mask_ignored            attention over padded agents and lanes (the masks are not passed on)
    softmax_wrong_axis      the multi-modal attention normalises over the modes, not the keys
    heads_averaged          the multi-modal heads are averaged into one feature for every mode
    mean_pool               the map encoder mean-pools a lane's waypoints instead of max-pooling
    miss_threshold_ge       a miss is minFDE >= 2.0 m instead of > 2.0 m
    best_mode_by_ade        the best mode (loss, gradients and metrics) is the one with the smallest ADE
    soft_targets_with_gradient  p_gt = softmax(-FDE) is not detached: the score loss pulls the trajectories
    sample_leak             each sample's decoder reads the previous sample's target feature (np.roll)
    padding_not_cleared     (one more) padded slots are masked in attention but not zeroed first:
                            NaN there reaches the outputs through 0 * NaN

Each is usable as `--impl broken_adapters:<name>` with tests/ on the path.
"""

from __future__ import annotations

import numpy as np

from mmtp.conformance.adapters.reference import ReferenceAdapter
from mmtp.reference import evaluate
from mmtp.spec import validate_batch
from mmtp.reference.layers import elu, linear, masked_softmax, softmax, transformer_encoder_block
from mmtp.reference.layers.attention import split_heads
from mmtp.reference.loss import log_softmax, smooth_l1
from mmtp.reference.model import agent_agent_encoder, agent_encoder, one_hot_lane_attributes, score_decoder, trajectory_decoder
from mmtp.spec.weights import subtree


# ---- the forward pass, re-wired from the reference's layers with switchable bugs -------------------

def _map_encoder(lanes, attributes, p, classes, pool):
    e = elu(linear(lanes, p["waypoint.weight"], p["waypoint.bias"]))  # [B, L, W, P]
    g = pool(e, axis=-2, keepdims=True)  # [B, L, 1, P]
    u = elu(linear(one_hot_lane_attributes(attributes, classes), p["lane_attributes.weight"], p["lane_attributes.bias"]))
    w = e.shape[-2]
    fused = np.concatenate([e, np.repeat(g, w, axis=-2), np.repeat(u[..., None, :], w, axis=-2)], axis=-1)
    return elu(linear(fused, p["fusion.weight"], p["fusion.bias"]))  # [B, L, W, E]


def _multi_modal_attention(query, keys, key_mask, p, modes, softmax_over_modes, average_heads):
    q = split_heads(linear(query[:, None, :], p["query.weight"], p["query.bias"]), modes)  # [B, M, 1, d]
    k = split_heads(linear(keys, p["key.weight"], p["key.bias"]), modes)  # [B, M, K, d]
    v = split_heads(linear(keys, p["value.weight"], p["value.bias"]), modes)  # [B, M, K, d]
    scores = q @ np.swapaxes(k, -1, -2) / np.sqrt(q.shape[-1])  # [B, M, 1, K]
    present = key_mask[:, None, None, :]
    if softmax_over_modes:  # BUG: normalised over the modes (axis 1) instead of the keys
        weights = np.where(present, softmax(scores, axis=1), 0.0)
    else:
        weights = masked_softmax(scores, present)
    heads = (weights @ v)[:, :, 0, :]  # [B, M, d]
    if average_heads:  # BUG: the heads are averaged, every mode gets the same feature
        heads = np.repeat(heads.mean(axis=1, keepdims=True), modes, axis=1)
    return heads, weights[:, :, 0, :]


def broken_forward(weights, batch, config, *, ignore_masks=False, softmax_over_modes=False, average_heads=False,
                   pool=np.max, leak=False, clear_padding=True):
    """The reference's forward pass (mmtp.reference.model.forward), with the named bugs switchable."""
    x = validate_batch(batch, config)
    if not clear_padding:  # BUG: the padded slots keep what they hold (only the attention masks them)
        x["agents"] = np.asarray(batch["agents"], dtype=np.float64)
        x["lanes"] = np.asarray(batch["lanes"], dtype=np.float64)
    w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
    agents_mask, lanes_mask = x["agents_mask"], x["lanes_mask"]
    if ignore_masks:  # BUG: every slot is attended to
        agents_mask, lanes_mask = np.ones_like(agents_mask), np.ones_like(lanes_mask)
    a = agent_encoder(x["agents"], subtree(w, "agent_encoder"))  # [B, N, E]
    m = _map_encoder(x["lanes"], x["lane_attributes"], subtree(w, "map_encoder"), config.lane_attribute_classes, pool)
    h, agent_attention = agent_agent_encoder(a, agents_mask, subtree(w, "agent_agent"), config.num_heads,
                                             config.layer_norm_eps)
    b, l, n_w, e = m.shape
    pm = subtree(w, "agent_map")
    heads, map_weights = _multi_modal_attention(h, m.reshape(b, l * n_w, e), np.repeat(lanes_mask, n_w, axis=1),
                                                subtree(pm, "attention"), config.num_modes, softmax_over_modes,
                                                average_heads)
    block = {k: v for k, v in pm.items() if not k.startswith("attention.")}
    z = transformer_encoder_block(h[:, None, :], heads, block, config.layer_norm_eps)  # [B, M, E]
    target = a[:, 0, :]
    if leak:  # BUG: an off-by-one across the batch: sample b reads sample b - 1's target feature
        target = np.roll(target, 1, axis=0)
    k = config.num_modes
    decoder_input = np.concatenate([np.repeat(target[:, None], k, 1), np.repeat(h[:, None], k, 1), z], axis=-1)
    scores = score_decoder(decoder_input, subtree(w, "score_decoder"))
    return {
        "trajectories": trajectory_decoder(decoder_input, subtree(w, "trajectory_decoder"), config.future_steps),
        "probabilities": softmax(scores, axis=-1), "scores": scores, "agent_attention": agent_attention,
        "map_attention": map_weights.reshape(b, k, l, n_w), "agent_features": a, "waypoint_features": m,
        "interaction": h, "map_heads": heads, "mode_features": z, "decoder_input": decoder_input,
    }


class BrokenForward(ReferenceAdapter):
    def __init__(self, config, label: str, **bug):
        super().__init__(config)
        self.name = f"broken: {label}"
        self.bug = bug

    def forward(self, batch):
        with np.errstate(all="ignore"):  # NaN through the layers is the point of some bugs
            return broken_forward(self.weights, batch, self.config, **self.bug)


def mask_ignored(config):
    return BrokenForward(config, "mask ignored", ignore_masks=True)


def softmax_wrong_axis(config):
    return BrokenForward(config, "softmax over the wrong axis", softmax_over_modes=True)


def heads_averaged(config):
    return BrokenForward(config, "heads averaged", average_heads=True)


def mean_pool(config):
    return BrokenForward(config, "mean-pool instead of max-pool", pool=np.mean)


def sample_leak(config):
    return BrokenForward(config, "a sample leaks into its neighbour", leak=True)


def padding_not_cleared(config):
    return BrokenForward(config, "padded slots not cleared", clear_padding=False)


# ---- loss and metric bugs -----------------------------------------------------------------------------

class MissThresholdGE(ReferenceAdapter):
    name = "broken: miss threshold with >="

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0):
        out = evaluate(trajectories, future, probabilities, k=k, miss_threshold=miss_threshold)
        out["miss"] = out["min_fde"] >= miss_threshold  # BUG: >= instead of >
        out["MR"] = float(np.mean(out["miss"]))
        return out


def miss_threshold_ge(config):
    return MissThresholdGE(config)


def _errors(trajectories, future):
    y, g = np.asarray(trajectories, float), np.asarray(future, float)
    d = np.linalg.norm(y - g[:, None], axis=-1)  # [B, M, T]
    return d, d[:, :, -1], d.mean(axis=-1)  # displacement, FDE, ADE


class BestModeByADE(ReferenceAdapter):
    name = "broken: best mode chosen by ADE"

    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        y, g, s = np.asarray(trajectories, float), np.asarray(future, float), np.asarray(scores, float)
        _, fde, ade = _errors(y, g)
        j = np.argmin(ade, axis=1)  # BUG: ADE instead of FDE
        trajectory_loss = np.mean(smooth_l1(y[np.arange(len(y)), j] - g, beta))
        soft = softmax(-fde, axis=1)
        score_loss = np.mean(-np.sum(soft * log_softmax(s, axis=1), axis=1))
        return {"loss": score_loss + alpha * trajectory_loss, "score_loss": score_loss,
                "trajectory_loss": trajectory_loss, "best_mode": j, "soft_targets": soft,
                "final_displacement_errors": fde}

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0):
        y, g = np.asarray(trajectories, float), np.asarray(future, float)
        b, m = y.shape[:2]
        kept = min(k, m)
        order = (np.argsort(-np.asarray(probabilities), axis=1, kind="stable")[:, :kept] if probabilities is not None
                 else np.broadcast_to(np.arange(kept), (b, kept)))
        rows = np.arange(b)
        _, fde, ade = _errors(y[rows[:, None], order], g)
        pos = np.argmin(ade, axis=1)  # BUG: ADE instead of FDE
        min_fde, min_ade = fde[rows, pos], ade[rows, pos]
        out = {"min_ade": min_ade, "min_fde": min_fde, "miss": min_fde > miss_threshold, "best_mode": order[rows, pos],
               "minADE": float(min_ade.mean()), "minFDE": float(min_fde.mean()),
               "MR": float(np.mean(min_fde > miss_threshold))}
        if probabilities is not None:
            p = np.asarray(probabilities, float)[rows[:, None], order]
            best_p = (p / p.sum(axis=1, keepdims=True))[rows, pos]
            out.update(best_probability=best_p, brier_min_fde=min_fde + (1 - best_p) ** 2,
                       **{"brier-minFDE": float(np.mean(min_fde + (1 - best_p) ** 2))})
        return out


def best_mode_by_ade(config):
    return BestModeByADE(config)


# ---- a gradient bug: needs autograd ---------------------------------------------------------------

def soft_targets_with_gradient(config):
    import torch
    import torch.nn.functional as F

    from mmtp.conformance.adapters.pytorch import TorchAdapter

    def leaky_loss(trajectories, scores, future, alpha=0.5, beta=1.0):
        future = future.to(trajectories.dtype)
        fde = torch.linalg.vector_norm(trajectories[:, :, -1] - future[:, None, -1], dim=-1)  # [B, M]
        best = torch.argmin(fde.detach(), dim=1)
        rows = torch.arange(trajectories.shape[0])
        trajectory_loss = F.smooth_l1_loss(trajectories[rows, best], future, beta=beta)
        soft = torch.softmax(-fde, dim=1)  # BUG: not detached, the label carries gradient
        score_loss = torch.mean(-torch.sum(soft * torch.log_softmax(scores, dim=1), dim=1))
        return {"loss": score_loss + alpha * trajectory_loss, "score_loss": score_loss,
                "trajectory_loss": trajectory_loss, "best_mode": best, "soft_targets": soft.detach(),
                "final_displacement_errors": fde.detach()}

    adapter = TorchAdapter(config, torch.float64)
    adapter.name = "broken: soft targets that carry gradient"
    adapter.loss_fn = leaky_loss
    return adapter


BROKEN = {
    "mask_ignored": mask_ignored,
    "softmax_wrong_axis": softmax_wrong_axis,
    "heads_averaged": heads_averaged,
    "mean_pool": mean_pool,
    "miss_threshold_ge": miss_threshold_ge,
    "best_mode_by_ade": best_mode_by_ade,
    "soft_targets_with_gradient": soft_targets_with_gradient,
    "sample_leak": sample_leak,
    "padding_not_cleared": padding_not_cleared,
}

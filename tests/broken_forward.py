"""The reference's forward pass re-wired from its own layers, with one switchable porting bug.

`broken_forward(weights, batch, config, bug=None, dtype=np.float64)` is `mmtp.reference.forward`
written again from `mmtp.reference.layers` (the reference itself is never patched: it is the
oracle); `bug` names one of FORWARD_BUGS, each a mistake a port of the paper's model could
plausibly make. With `bug=None` it equals the reference (tests/test_conformance_broken.py
checks that, so that a bug's witness is the bug's and not the re-wiring's). `dtype=np.float32`
runs the same arithmetic in single precision (a float32 NumPy port).
"""

from __future__ import annotations

import numpy as np

from mmtp.reference.layers import conv1d, elu, layer_norm, linear, masked_softmax, softmax
from mmtp.reference.layers.activations import sigmoid
from mmtp.reference.layers.attention import split_heads
from mmtp.reference.model import one_hot_lane_attributes
from mmtp.spec import validate_batch
from mmtp.spec.weights import subtree

FORWARD_BUGS = {
    # layers
    "relu": "ReLU where the paper has ELU (every dense layer)",
    "ffn_relu": "ReLU in the Transformer blocks' feed-forward networks only (Vaswani's default)",
    "conv_flipped": "a true convolution (kernel reversed in time) where frameworks cross-correlate",
    "lstm_gate_order": "LSTM gates read in ONNX's order [i | o | f | c] from [i | f | g | o] weights",
    "lstm_forget_bias": "LSTM forget-gate bias +1 added on import (Keras' unit_forget_bias)",
    "lstm_first_output": "the agent feature is the LSTM's first output, not its last",
    "ln_eps": "layer norm with PyTorch's eps 1e-5 instead of the configuration's",
    "ln_unbiased": "layer norm with the unbiased (1 / (d - 1)) variance",
    "ln_no_affine": "layer norm without its learned scale and shift",
    "scale_model_width": "attention logits divided by sqrt(E) of the model instead of sqrt(d) per head",
    "no_scale": "attention logits not divided by sqrt(d)",
    "heads_interleaved": "heads split by interleaved columns (h::H) instead of contiguous blocks",
    "residual_dropped": "the Transformer block without the residual around the attention",
    "mean_pool": "the map encoder mean-pools a lane's waypoints instead of max-pooling",
    "softmax_wrong_axis": "the multi-modal attention normalises over the modes, not the keys",
    "heads_averaged": "the multi-modal heads are averaged: every mode gets the same feature",
    # masking
    "mask_ignored": "attention over padded agents and lanes (the masks are not passed on)",
    "padding_not_cleared": "padded slots masked in attention but not zeroed first (NaN reaches the outputs)",
    "mask_additive": "masking by adding -1e4 to padded logits: a query with no keys attends uniformly",
    "self_loop_dropped": "the target is left out of its own agent attention's keys",
    "keys_waypoint_major": "map keys flattened waypoint-major while the key mask is lane-major",
    "onehot_negative_index": "one-hot by indexing np.eye(C)[a]: an unknown attribute (-1) becomes the last class",
    # model semantics
    "sample_leak": "each sample's decoder reads the previous sample's target feature (np.roll)",
    "decoder_input_order": "decoder input concatenated [h, a_0, z] instead of [a_0, h, z]",
    "trajectory_reshape": "trajectories reshaped (2, T) then transposed, not (T, 2) interleaved",
    "trajectory_cumsum": "decoder outputs read as steps and integrated (cumsum) into positions",
    "probabilities_batch_axis": "the probabilities' softmax taken over the batch axis",
    "mode_axis_by_size": "the mode axis found by its size: when B == K the batch axis is normalised",
    "waypoints_of_config": "lanes cut to the configuration's waypoints per lane (W drawn larger is ignored)",
    "slots_of_paper": "agents cut to the paper's 11 slots and lanes to its 40",
    "recentred": "positions re-centred on the target's current position (the frame assumed, not given)",
    # precision
    "softmax_no_shift": "float32 softmax without the max-shift: overflows once a logit passes 88.7",
    "probabilities_no_shift": "float32 probabilities exp(s) / sum exp(s) without the max-shift (attention's softmax right)",
    "float16_inputs": "float32 port that stores its input tensors in float16",
    "float64_in_float32": "declared float64, computes in float32",
    # the domain: forms and values of the inputs the contract admits
    "gaps_forward_filled": "missing history steps after the first recorded one filled with the last recorded state",
    "history_packed": "an agent's recorded steps packed to the end of the window (a packed sequence)",
    "strides_ignored": "arrays read from their data pointer as C-contiguous (a binding that ignores strides)",
    "positions_as_float64": "agents' and lanes' buffers read as float64 whatever their dtype",
    "attributes_as_int64": "lane attributes' buffer read as int64 whatever its dtype",
    "unsigned_attributes_refused": "padded lanes' attributes cleared to -1 in the input's own dtype: unsigned "
                                   "arrays wrap it to their maximum, and the range check refuses them",
    "heading_wrapped": "headings and lane directions wrapped to [-pi, pi] before the model",
    "inputs_zeroed_in_place": "padded slots zeroed in the caller's arrays (astype(copy=False) keeps float32 "
                              "inputs as they are)",
    # the configuration: a field hard-coded where the configuration gives it
    "ln_eps_keras": "layer norm with Keras' eps 1e-3 whatever the configuration says",
    "state_of_paper": "the agent state read as its first five features (x, y, v_x, v_y, heading); more are zeroed",
    "waypoint_of_paper": "waypoints read as their first three features (x, y, direction); more are zeroed",
    "attribute_classes_of_paper": "lane attributes one-hot encoded with the paper's classes (3, 2, 2)",
    "decoder_depth_of_paper": "decoders of four layers whatever the configuration's depth",
}

INPUT_BUGS = ("gaps_forward_filled", "history_packed", "strides_ignored", "positions_as_float64",
              "attributes_as_int64", "unsigned_attributes_refused", "heading_wrapped")


def _as_read_by(a: np.ndarray, dtype) -> np.ndarray:
    """`a`'s bytes (in C order) read as `dtype`, the buffer's bytes repeated past its end where
    `dtype` is wider (what a binding that assumes the dtype reads)."""
    if a.dtype == dtype or a.size == 0:
        return a
    data = np.ascontiguousarray(a).tobytes()
    need = a.size * np.dtype(dtype).itemsize
    data = (data * (need // len(data) + 1))[:need]
    return np.frombuffer(data, dtype=dtype).reshape(a.shape)


def _strides_ignored(a: np.ndarray) -> np.ndarray:
    """`a` read from its data pointer with C strides: an F-ordered array's memory read in C order,
    a strided view's first elements; negative strides refused (as torch.from_numpy does)."""
    if a.ndim == 0 or a.size == 0 or a.flags.c_contiguous:
        return a
    if a.flags.f_contiguous:
        return np.frombuffer(a.tobytes(order="F"), dtype=a.dtype).reshape(a.shape)
    if any(s < 0 for s in a.strides):
        raise ValueError("At least one stride in the given numpy array is negative")
    return np.lib.stride_tricks.as_strided(a, a.shape, np.empty(a.shape, a.dtype).strides).copy()


def _recorded(agents: np.ndarray) -> np.ndarray:
    return np.any(agents != 0, axis=-1)  # [B, N, T]: a step with any nonzero feature


def _forward_filled(agents: np.ndarray) -> np.ndarray:
    out = np.array(agents, dtype=np.float64)
    recorded = _recorded(out)
    seen = recorded[..., 0].copy()
    for t in range(1, out.shape[2]):
        hole = ~recorded[..., t] & seen
        out[:, :, t][hole] = out[:, :, t - 1][hole]
        seen |= recorded[..., t]
    return out


def _packed(agents: np.ndarray) -> np.ndarray:
    a = np.array(agents, dtype=np.float64)
    out = np.zeros_like(a)
    recorded = _recorded(a)
    for i, j in np.ndindex(a.shape[:2]):
        steps = np.flatnonzero(recorded[i, j])
        if steps.size:
            out[i, j, a.shape[2] - steps.size:] = a[i, j, steps]
    return out


def _read_inputs(batch, bug):
    """The batch as a port with an input bug `bug` (INPUT_BUGS) reads it."""
    out = dict(batch)
    if bug == "strides_ignored":
        return {k: _strides_ignored(np.asarray(v)) for k, v in batch.items()}
    if bug == "positions_as_float64":
        out.update({k: _as_read_by(np.asarray(batch[k]), np.float64) for k in ("agents", "lanes")})
    elif bug == "attributes_as_int64":
        out["lane_attributes"] = _as_read_by(np.asarray(batch["lane_attributes"]), np.int64)
    elif bug == "unsigned_attributes_refused":
        raw = np.asarray(batch["lane_attributes"])
        cleaned = np.where(np.asarray(batch["lanes_mask"])[..., None], raw, np.array(-1).astype(raw.dtype))
        if np.any(cleaned > 99):
            raise ValueError(f"batch['lane_attributes']: value {cleaned.max()} is outside [-1, classes - 1]")
    elif bug == "heading_wrapped":
        for key, index in (("agents", 4), ("lanes", 2)):
            a = np.array(batch[key], dtype=np.float64)
            if a.shape[-1] > index:
                a[..., index] = np.arctan2(np.sin(a[..., index]), np.cos(a[..., index]))
            out[key] = a
    elif bug == "gaps_forward_filled":
        out["agents"] = _forward_filled(np.asarray(batch["agents"]))
    elif bug == "history_packed":
        out["agents"] = _packed(np.asarray(batch["agents"]))
    return out


def _relu(x):
    return np.maximum(x, 0.0)


def _lstm(x, w_in, w_rec, bias, bug):
    hidden = w_rec.shape[0]
    if bug == "lstm_forget_bias":
        bias = bias.copy()
        bias[hidden:2 * hidden] += 1.0
    inputs = x @ w_in + bias  # [..., T, 4H]
    h = np.zeros(x.shape[:-2] + (hidden,), dtype=inputs.dtype)
    c = np.zeros_like(h)
    outputs = []
    for t in range(x.shape[-2]):
        z = inputs[..., t, :] + h @ w_rec
        part = [z[..., j * hidden:(j + 1) * hidden] for j in range(4)]
        if bug == "lstm_gate_order":  # the columns read as [i | o | f | c]
            i, o, f, g = sigmoid(part[0]), sigmoid(part[1]), sigmoid(part[2]), np.tanh(part[3])
        else:
            i, f, g, o = sigmoid(part[0]), sigmoid(part[1]), np.tanh(part[2]), sigmoid(part[3])
        c = f * c + i * g
        h = o * np.tanh(c)
        outputs.append(h)
    return outputs[0] if bug == "lstm_first_output" else h


def _layer_norm(x, gamma, beta, eps, bug):
    if bug == "ln_eps":
        eps = 1e-5
    if bug == "ln_eps_keras":
        eps = 1e-3
    if bug == "ln_no_affine":
        gamma, beta = np.ones_like(gamma), np.zeros_like(beta)
    if bug == "ln_unbiased":
        mu = np.mean(x, axis=-1, keepdims=True)
        var = np.sum((x - mu) ** 2, axis=-1, keepdims=True) / (x.shape[-1] - 1)
        return gamma * (x - mu) / np.sqrt(var + eps) + beta
    return layer_norm(x, gamma, beta, eps)


def _softmax_masked(scores, present, bug):
    present = np.broadcast_to(present, scores.shape)
    if bug == "mask_ignored":
        present = np.ones_like(present)
    if bug == "mask_additive":
        if scores.shape[-1] == 0:
            return np.zeros(scores.shape)
        return softmax(np.where(present, scores, scores - 1e4), axis=-1)
    if bug == "softmax_no_shift":
        e = np.where(present, np.exp(np.where(present, scores, 0.0)), 0.0)
        total = e.sum(axis=-1, keepdims=True)
        return e / np.where(total > 0, total, 1.0)
    return masked_softmax(scores, present)


def _split(x, heads, bug):
    if bug == "heads_interleaved":
        *lead, steps, width = x.shape
        x = x.reshape(*lead, steps, width // heads, heads)  # [..., S, d, H]: head h owns columns h::H
        return np.moveaxis(x, -1, -3)  # [..., H, S, d]
    return split_heads(x, heads)


def _attention(query, keys, key_mask, p, heads, bug):
    """Multi-head attention of the agent-agent encoder, with the layer bugs."""
    q = _split(linear(query, p["query.weight"], p["query.bias"]), heads, bug)  # [B, H, 1, d]
    k = _split(linear(keys, p["key.weight"], p["key.bias"]), heads, bug)  # [B, H, N, d]
    v = _split(linear(keys, p["value.weight"], p["value.bias"]), heads, bug)
    scale = float({"scale_model_width": np.sqrt(query.shape[-1]), "no_scale": 1.0}.get(bug, np.sqrt(q.shape[-1])))
    scores = q @ np.swapaxes(k, -1, -2) / scale  # [B, H, 1, N]
    weights = _softmax_masked(scores, key_mask[:, None, None, :], bug)
    out = np.swapaxes(weights @ v, -2, -3)  # [B, 1, H, d]
    if bug == "heads_interleaved":
        out = np.swapaxes(out, -1, -2)  # back to the interleaved column order
    concat = out.reshape(*out.shape[:-2], -1)
    return linear(concat, p["output.weight"], p["output.bias"]), weights


def _multi_modal(query, keys, key_mask, p, modes, bug):
    q = _split(linear(query[:, None, :], p["query.weight"], p["query.bias"]), modes, bug)  # [B, M, 1, d]
    k = _split(linear(keys, p["key.weight"], p["key.bias"]), modes, bug)  # [B, M, K, d]
    v = _split(linear(keys, p["value.weight"], p["value.bias"]), modes, bug)
    scale = float({"scale_model_width": np.sqrt(query.shape[-1]), "no_scale": 1.0}.get(bug, np.sqrt(q.shape[-1])))
    scores = q @ np.swapaxes(k, -1, -2) / scale  # [B, M, 1, K]
    present = key_mask[:, None, None, :]
    if bug == "softmax_wrong_axis":
        weights = np.where(present, softmax(scores, axis=1), 0.0)
    else:
        weights = _softmax_masked(scores, present, bug)
    heads = (weights @ v)[:, :, 0, :]  # [B, M, d]
    if bug == "heads_averaged":
        heads = np.repeat(heads.mean(axis=1, keepdims=True), modes, axis=1)
    return heads, weights[:, :, 0, :]


def _block(query, attended, p, eps, bug):
    act = _relu if bug in ("relu", "ffn_relu") else elu
    x = attended if bug == "residual_dropped" else query + attended
    x = _layer_norm(x, p["norm1.weight"], p["norm1.bias"], eps, bug)
    h = act(linear(x, p["ffn.hidden.weight"], p["ffn.hidden.bias"]))
    ffn = linear(h, p["ffn.output.weight"], p["ffn.output.bias"])
    return _layer_norm(x + ffn, p["norm2.weight"], p["norm2.bias"], eps, bug)


def _mlp(x, p, act, bug=None):
    n = 4 if bug == "decoder_depth_of_paper" else len([k for k in p if k.endswith(".weight")])
    for i in range(n):
        x = linear(x, p[f"layers.{i}.weight"], p[f"layers.{i}.bias"])
        if i < n - 1:
            x = act(x)
    return x


def broken_forward(weights, batch, config, bug: str | None = None, dtype=np.float64) -> dict[str, np.ndarray]:
    """The reference's forward pass with the porting bug `bug` (a key of FORWARD_BUGS, or None)."""
    if bug is not None and bug not in FORWARD_BUGS:
        raise ValueError(f"bug: expected one of {sorted(FORWARD_BUGS)}, got {bug!r}")
    if bug in INPUT_BUGS:
        batch = _read_inputs(batch, bug)
    x = validate_batch(batch, config)
    if bug == "state_of_paper":
        x["agents"][..., 5:] = 0.0
    if bug == "waypoint_of_paper":
        x["lanes"][..., 3:] = 0.0
    if bug == "padding_not_cleared":
        x["agents"] = np.asarray(batch["agents"], dtype=np.float64)
        x["lanes"] = np.asarray(batch["lanes"], dtype=np.float64)
    dtype = np.float32 if bug in ("float64_in_float32",) else dtype
    w = {k: np.asarray(v, dtype=dtype) for k, v in weights.items()}
    agents, lanes = x["agents"].astype(dtype), x["lanes"].astype(dtype)
    if bug == "float16_inputs":
        agents, lanes = agents.astype(np.float16).astype(dtype), lanes.astype(np.float16).astype(dtype)
    agents_mask, lanes_mask, attributes = x["agents_mask"], x["lanes_mask"], x["lane_attributes"]
    if bug == "recentred":
        origin = agents[:, :1, -1:, :2].copy()  # [B, 1, 1, 2] the target's current position
        agents = agents.copy()
        agents[..., :2] = np.where(agents_mask[:, :, None, None] & np.any(agents != 0, -1, keepdims=True),
                                   agents[..., :2] - origin, agents[..., :2])
        lanes = lanes.copy()
        lanes[..., :2] = np.where(lanes_mask[:, :, None, None], lanes[..., :2] - origin, lanes[..., :2])
    if bug == "slots_of_paper":
        agents, agents_mask = agents[:, :11], agents_mask[:, :11]
        lanes, lanes_mask, attributes = lanes[:, :40], lanes_mask[:, :40], attributes[:, :40]
    if bug == "waypoints_of_config":
        lanes = lanes[:, :, :config.waypoints_per_lane]
    act = _relu if bug == "relu" else elu

    # agent encoder: a_n = LSTM(ELU(Conv1d(s_n)))_T
    pa = subtree(w, "agent_encoder")
    kernel = pa["conv.weight"][::-1] if bug == "conv_flipped" else pa["conv.weight"]
    a = _lstm(act(conv1d(agents, kernel, pa["conv.bias"])), pa["lstm.input_weight"], pa["lstm.recurrent_weight"],
              pa["lstm.bias"], bug)  # [B, N, E]

    # map encoder
    pm = subtree(w, "map_encoder")
    e = act(linear(lanes, pm["waypoint.weight"], pm["waypoint.bias"]))  # [B, L, W, P]
    g = (np.mean if bug == "mean_pool" else np.max)(e, axis=-2, keepdims=True)  # [B, L, 1, P]
    if bug == "attribute_classes_of_paper":
        onehot = one_hot_lane_attributes(attributes[..., :3], (3, 2, 2))
    elif bug == "onehot_negative_index":
        onehot = np.concatenate([np.eye(c)[attributes[..., i]] for i, c in enumerate(config.lane_attribute_classes)], -1)
    else:
        onehot = one_hot_lane_attributes(attributes, config.lane_attribute_classes)
    u = act(linear(onehot.astype(dtype), pm["lane_attributes.weight"], pm["lane_attributes.bias"]))
    n_w = e.shape[-2]
    fused = np.concatenate([e, np.repeat(g, n_w, axis=-2), np.repeat(u[..., None, :], n_w, axis=-2)], axis=-1)
    m = act(linear(fused, pm["fusion.weight"], pm["fusion.bias"]))  # [B, L, W, E]

    # agent-agent encoder: h = Block(a_0, MultiHead(a_0, a))
    paa = subtree(w, "agent_agent")
    key_mask = agents_mask.copy()
    if bug == "self_loop_dropped":
        key_mask[:, 0] = False
    attended, agent_weights = _attention(a[:, :1], a, key_mask, subtree(paa, "attention"), config.num_heads, bug)
    h = _block(a[:, :1], attended, paa, config.layer_norm_eps, bug)[:, 0]  # [B, E]

    # agent-map encoder
    b, l, _, width = m.shape
    if bug == "keys_waypoint_major":
        keys = np.swapaxes(m, 1, 2).reshape(b, l * n_w, width)  # waypoint-major ...
    else:
        keys = m.reshape(b, l * n_w, width)
    lane_keys = np.repeat(lanes_mask, n_w, axis=1)  # ... against a lane-major mask
    pam = subtree(w, "agent_map")
    heads, map_weights = _multi_modal(h, keys, lane_keys, subtree(pam, "attention"), config.num_modes, bug)
    z = _block(h[:, None, :], heads, pam, config.layer_norm_eps, bug)  # [B, M, E]

    # decoders
    k = config.num_modes
    target = a[:, 0]
    if bug == "sample_leak":
        target = np.roll(target, 1, axis=0)
    parts = [np.repeat(target[:, None], k, 1), np.repeat(h[:, None], k, 1), z]
    if bug == "decoder_input_order":
        parts = [parts[1], parts[0], parts[2]]
    decoder_input = np.concatenate(parts, axis=-1)  # [B, M, 3E]
    y = _mlp(decoder_input, subtree(w, "trajectory_decoder"), act, bug)  # [B, M, 2 T_f]
    if bug == "trajectory_reshape":
        trajectories = np.swapaxes(y.reshape(b, k, 2, config.future_steps), -1, -2)
    else:
        trajectories = y.reshape(b, k, config.future_steps, 2)
    if bug == "trajectory_cumsum":
        trajectories = np.cumsum(trajectories, axis=2)
    scores = _mlp(decoder_input, subtree(w, "score_decoder"), act, bug)[..., 0]  # [B, M]
    if bug == "probabilities_batch_axis":
        probabilities = softmax(scores, axis=0)
    elif bug == "mode_axis_by_size":
        axis = [i for i, size in enumerate(scores.shape) if size == k][0]  # the first axis of size K
        probabilities = softmax(scores, axis=axis)
    elif bug in ("softmax_no_shift", "probabilities_no_shift"):
        e_s = np.exp(scores)
        probabilities = e_s / e_s.sum(axis=-1, keepdims=True)
    else:
        probabilities = softmax(scores, axis=-1)
    if bug == "waypoints_of_config" and map_weights.shape[-1] != l * x["lanes"].shape[2]:
        full = np.zeros((b, k, l, x["lanes"].shape[2]), dtype=map_weights.dtype)  # attention on the cut waypoints
        full[..., :n_w] = map_weights.reshape(b, k, l, n_w)
        map_weights, n_w = full, x["lanes"].shape[2]
        m = np.concatenate([m, np.zeros((b, l, n_w - m.shape[2], width), m.dtype)], axis=2)
    if bug == "slots_of_paper":  # the cut slots reported as padding
        n_full, l_full = x["agents"].shape[1], x["lanes"].shape[1]
        agent_weights = np.concatenate([agent_weights, np.zeros(agent_weights.shape[:-1] + (n_full - agent_weights.shape[-1],))], -1)
        a = np.concatenate([a, np.zeros((b, n_full - a.shape[1], a.shape[2]))], 1)
        mw = map_weights.reshape(b, k, l, n_w)
        map_weights = np.concatenate([mw, np.zeros((b, k, l_full - l, n_w))], 2)
        m = np.concatenate([m, np.zeros((b, l_full - l, n_w, width))], 1)
        l = l_full
    return {
        "trajectories": trajectories, "probabilities": probabilities, "scores": scores,
        "agent_attention": agent_weights[:, :, 0, :], "map_attention": map_weights.reshape(b, k, l, n_w),
        "agent_features": a, "waypoint_features": m, "interaction": h, "map_heads": heads, "mode_features": z,
        "decoder_input": decoder_input,
    }


__all__ = ["FORWARD_BUGS", "INPUT_BUGS", "broken_forward"]

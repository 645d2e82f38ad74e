"""Independent, deliberately naive formulations of every layer, for testing the reference.

Each is written differently from `mmtp.reference.layers`: scalar Python loops over explicit
indices and the `math` module, one sample at a time, no broadcasting tricks. They are slow
and only run on small sizes. `forward_one` composes them into the whole model for a single
sample, straight from the paper's description.
"""

from __future__ import annotations

import math

import numpy as np


def linear_loop(x, weight, bias):
    """y_j = b_j + sum_i x_i W_ij, for a 1-D x."""
    d_in, d_out = weight.shape
    return np.array([bias[j] + sum(x[i] * weight[i, j] for i in range(d_in)) for j in range(d_out)])


def elu_scalar(v, alpha=1.0):
    return v if v > 0 else alpha * (math.exp(v) - 1.0)


def elu_loop(x):
    return np.vectorize(elu_scalar, otypes=[float])(x)


def sigmoid_scalar(v):
    return 1.0 / (1.0 + math.exp(-v)) if v >= 0 else math.exp(v) / (1.0 + math.exp(v))


def layer_norm_loop(x, gamma, beta, eps):
    d = len(x)
    mu = sum(x) / d
    var = sum((v - mu) ** 2 for v in x) / d
    return np.array([gamma[i] * (x[i] - mu) / math.sqrt(var + eps) + beta[i] for i in range(d)])


def conv1d_loop(x, weight, bias):
    """x (T, c_in), weight (k, c_in, c_out): y[t, o] = b_o + sum_j sum_c x[t + j, c] W[j, c, o]."""
    k, c_in, c_out = weight.shape
    steps = x.shape[0] - k + 1
    y = np.zeros((steps, c_out))
    for t in range(steps):
        for o in range(c_out):
            y[t, o] = bias[o] + sum(x[t + j, c] * weight[j, c, o] for j in range(k) for c in range(c_in))
    return y


def lstm_loop(x, input_weight, recurrent_weight, bias):
    """One unit at a time, gates [i | f | g | o]; returns the last hidden state."""
    hidden = recurrent_weight.shape[0]
    h = [0.0] * hidden
    c = [0.0] * hidden
    for t in range(x.shape[0]):
        z = [bias[g] + sum(x[t, i] * input_weight[i, g] for i in range(x.shape[1]))
             + sum(h[u] * recurrent_weight[u, g] for u in range(hidden)) for g in range(4 * hidden)]
        new_h, new_c = [], []
        for u in range(hidden):
            i_gate = sigmoid_scalar(z[u])
            f_gate = sigmoid_scalar(z[hidden + u])
            g_gate = math.tanh(z[2 * hidden + u])
            o_gate = sigmoid_scalar(z[3 * hidden + u])
            cell = f_gate * c[u] + i_gate * g_gate
            new_c.append(cell)
            new_h.append(o_gate * math.tanh(cell))
        h, c = new_h, new_c
    return np.array(h)


def attention_loop(q, keys, values, mask):
    """One query q (d,), keys (K, d), values (K, d_v), mask (K,): explicit double loop.

    All keys masked -> weights all 0 and output 0.
    """
    d = len(q)
    scores = [sum(q[i] * keys[j, i] for i in range(d)) / math.sqrt(d) for j in range(len(keys))]
    present = [j for j in range(len(keys)) if mask[j]]
    weights = [0.0] * len(keys)
    if present:
        top = max(scores[j] for j in present)
        total = sum(math.exp(scores[j] - top) for j in present)
        for j in present:
            weights[j] = math.exp(scores[j] - top) / total
    out = [sum(weights[j] * values[j, i] for j in range(len(keys))) for i in range(values.shape[1])]
    return np.array(out), np.array(weights)


def heads_loop(query, items, mask, p, num_heads):
    """Per-head attention of one query over items, each head with its own column block."""
    width = p["query.weight"].shape[1] // num_heads
    q_all = linear_loop(query, p["query.weight"], p["query.bias"])
    total = p["key.weight"].shape[1]
    k_all = np.array([linear_loop(x, p["key.weight"], p["key.bias"]) for x in items]).reshape(len(items), total)
    v_all = np.array([linear_loop(x, p["value.weight"], p["value.bias"]) for x in items]).reshape(len(items), total)
    outs, weights = [], []
    for h in range(num_heads):
        cols = slice(h * width, (h + 1) * width)
        o, a = attention_loop(q_all[cols], k_all[:, cols], v_all[:, cols], mask)
        outs.append(o)
        weights.append(a)
    return outs, weights


def block_loop(query, attended, p, eps):
    x = layer_norm_loop(query + attended, p["norm1.weight"], p["norm1.bias"], eps)
    hidden = elu_loop(linear_loop(x, p["ffn.hidden.weight"], p["ffn.hidden.bias"]))
    ffn = linear_loop(hidden, p["ffn.output.weight"], p["ffn.output.bias"])
    return layer_norm_loop(x + ffn, p["norm2.weight"], p["norm2.bias"], eps)


def mlp_loop(x, p, prefix):
    i = 0
    while f"{prefix}.layers.{i}.weight" in p:
        x = linear_loop(x, p[f"{prefix}.layers.{i}.weight"], p[f"{prefix}.layers.{i}.bias"])
        if f"{prefix}.layers.{i + 1}.weight" in p:
            x = elu_loop(x)
        i += 1
    return x


def forward_one(w, sample, config):
    """The whole model for one sample (no batch axis), from the paper's description."""
    eps = config.layer_norm_eps
    agents, agents_mask = sample["agents"], sample["agents_mask"]
    lanes, attrs, lanes_mask = sample["lanes"], sample["lane_attributes"], sample["lanes_mask"]
    n, l, wp = agents.shape[0], lanes.shape[0], lanes.shape[1]

    # agent encoder: Conv1d -> ELU -> LSTM (padded agents are zeros)
    feats = []
    for a in range(n):
        hist = agents[a] if agents_mask[a] else np.zeros_like(agents[a])
        x = elu_loop(conv1d_loop(hist, w["agent_encoder.conv.weight"], w["agent_encoder.conv.bias"]))
        feats.append(lstm_loop(x, w["agent_encoder.lstm.input_weight"], w["agent_encoder.lstm.recurrent_weight"],
                               w["agent_encoder.lstm.bias"]))
    feats = np.array(feats)

    # map encoder
    waypoint_feats = np.zeros((l, wp, config.embed_dim))
    for lane in range(l):
        pts = lanes[lane] if lanes_mask[lane] else np.zeros_like(lanes[lane])
        e = np.array([elu_loop(linear_loop(pt, w["map_encoder.waypoint.weight"], w["map_encoder.waypoint.bias"]))
                      for pt in pts])
        g = np.array([max(e[i, j] for i in range(wp)) for j in range(e.shape[1])])
        onehot = []
        for a, classes in enumerate(config.lane_attribute_classes):
            value = attrs[lane, a] if lanes_mask[lane] else -1
            onehot += [1.0 if value == c else 0.0 for c in range(classes)]
        u = elu_loop(linear_loop(np.array(onehot), w["map_encoder.lane_attributes.weight"],
                                 w["map_encoder.lane_attributes.bias"]))
        for i in range(wp):
            fused = np.concatenate([e[i], g, u])
            waypoint_feats[lane, i] = elu_loop(linear_loop(fused, w["map_encoder.fusion.weight"],
                                                           w["map_encoder.fusion.bias"]))

    # agent-agent encoder
    aa = {k[len("agent_agent."):]: v for k, v in w.items() if k.startswith("agent_agent.")}
    att = {k[len("attention."):]: v for k, v in aa.items() if k.startswith("attention.")}
    outs, agent_weights = heads_loop(feats[0], feats, agents_mask, att, config.num_heads)
    mha = linear_loop(np.concatenate(outs), att["output.weight"], att["output.bias"])
    interaction = block_loop(feats[0], mha, aa, eps)

    # agent-map encoder: heads kept apart, one per mode
    am = {k[len("agent_map."):]: v for k, v in w.items() if k.startswith("agent_map.")}
    att = {k[len("attention."):]: v for k, v in am.items() if k.startswith("attention.")}
    keys = waypoint_feats.reshape(l * wp, config.embed_dim)
    key_mask = [bool(lanes_mask[i // wp]) for i in range(l * wp)]
    heads, map_weights = heads_loop(interaction, keys, key_mask, att, config.num_modes)
    modes = [block_loop(interaction, h, am, eps) for h in heads]

    # decoders
    trajectories, scores = [], []
    for z in modes:
        x = np.concatenate([feats[0], interaction, z])
        trajectories.append(mlp_loop(x, w, "trajectory_decoder").reshape(config.future_steps, 2))
        scores.append(mlp_loop(x, w, "score_decoder")[0])
    top = max(scores)
    e = [math.exp(s - top) for s in scores]
    return {
        "trajectories": np.array(trajectories),
        "scores": np.array(scores),
        "probabilities": np.array(e) / sum(e),
        "agent_attention": np.array(agent_weights),
        "map_attention": np.array(map_weights).reshape(config.num_modes, l, wp),
        "interaction": interaction,
        "mode_features": np.array(modes),
    }

"""The model in Keras 3, written as the paper's authors would have in TensorFlow/Keras.

Keras' own layers with their default arguments wherever the configuration allows:

    agent encoder        Conv1D(C, k, activation="elu") -> LSTM(E)        shared by all agents
    map encoder          Dense(P, "elu") per waypoint, max over the lane's waypoints,
                         Dense(Q, "elu") on the one-hot lane attributes, Dense(E, "elu") fusion
    agent-agent encoder  MultiHeadAttention(num_heads=6, key_dim=256), the target querying all
                         agents, then LayerNormalization / Dense(F, "elu") / Dense(E) / LayerNormalization
    agent-map encoder    MultiModalAttention (below, the one custom layer), then the same block
    decoders             Dense(768, "elu") -> Dense(512, "elu") -> Dense(128, "elu") -> Dense(out)

Dropout(config.dropout) follows every fully connected layer where the reference puts it
(training only). Keras' defaults are the configuration's: `LayerNormalization()` has epsilon
1e-3 (`Config.layer_norm_eps`), `LSTM` one bias vector, `MultiHeadAttention` biases on its
query, key, value and output projections; `model.count_params()` is 6,328,125 for the
paper's configuration (tests/ports_keras_checks.py).

Padded slots may hold anything: they are replaced by zeros (lane attributes by -1) before
any layer, as in the reference. Runs on any Keras backend; mmtp uses JAX (`KERAS_BACKEND`
defaults to "jax" here when unset). Canonical weights load through `ports.keras_weights`.
"""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("KERAS_BACKEND", "jax")

import keras  # noqa: E402
from keras import layers, ops  # noqa: E402

from mmtp.spec import Config  # noqa: E402


def masked_softmax(scores, mask):
    """a_i = m_i exp(s_i - s_max) / sum_j m_j exp(s_j - s_max) over the last axis; an all-masked
    row is all zeros (a query with no keys attends to nothing), never NaN. `mask` True = present."""
    neg = ops.full_like(scores, -3.0e38)
    s_max = ops.max(ops.where(mask, scores, neg), axis=-1, keepdims=True)  # [..., 1]
    e = ops.where(mask, ops.exp(ops.where(mask, scores - s_max, 0.0)), 0.0)  # masked -> exactly 0
    total = ops.sum(e, axis=-1, keepdims=True)  # [..., 1]
    return e / ops.where(total > 0, total, ops.ones_like(total))


class MultiModalAttention(layers.Layer):
    """The paper's multi-modal attention: M heads, one per mode, kept apart.

        head_m = softmax_masked((q W_Q^m + b_Q^m)(X W_K^m + b_K^m)^T / sqrt(d)) (X W_V^m + b_V^m)

    No concatenation and no output projection: each head's (B, d) output is one mode's map
    feature. Kernels are laid out as MultiHeadAttention's: (E, M, d), biases (M, d).

    call(query (B, E), keys (B, K, E), key_mask (B, K) bool) -> heads (B, M, d), weights (B, M, K)
    """

    def __init__(self, num_modes: int, head_dim: int, **kwargs):
        super().__init__(**kwargs)
        self.num_modes = num_modes
        self.head_dim = head_dim

    def build(self, query_shape, keys_shape=None, key_mask_shape=None):
        e = query_shape[-1]
        shape, bias = (e, self.num_modes, self.head_dim), (self.num_modes, self.head_dim)
        for name in ("query", "key", "value"):
            setattr(self, f"{name}_kernel", self.add_weight(shape=shape, initializer="glorot_uniform",
                                                            name=f"{name}_kernel"))
            setattr(self, f"{name}_bias", self.add_weight(shape=bias, initializer="zeros", name=f"{name}_bias"))

    def call(self, query, keys, key_mask):
        if keys.shape[1] == 0:  # no key at all (L = 0): every weight 0, every head the zero vector
            b = ops.shape(query)[0]
            return (ops.zeros((b, self.num_modes, self.head_dim), query.dtype),
                    ops.zeros((b, self.num_modes, 0), query.dtype))
        q = ops.einsum("be,emd->bmd", query, self.query_kernel) + self.query_bias  # [B, E] -> [B, M, d]
        k = ops.einsum("bke,emd->bkmd", keys, self.key_kernel) + self.key_bias  # [B, K, E] -> [B, K, M, d]
        v = ops.einsum("bke,emd->bkmd", keys, self.value_kernel) + self.value_bias  # [B, K, M, d]
        scores = ops.einsum("bmd,bkmd->bmk", q, k) / ops.sqrt(float(self.head_dim))  # [B, M, K]
        weights = masked_softmax(scores, key_mask[:, None, :])  # [B, M, K]
        heads = ops.einsum("bmk,bkmd->bmd", weights, v)  # [B, M, d]
        return heads, weights

    def get_config(self):
        return {**super().get_config(), "num_modes": self.num_modes, "head_dim": self.head_dim}


class EncoderBlock(layers.Layer):
    """Post-norm residual block: x = LN_1(query + Dropout(attended)); y = LN_2(x + FFN(x)),
    FFN(x) = Dropout(Dense(E)(Dropout(Dense(F, "elu")(x)))). LayerNormalization with Keras' defaults."""

    def __init__(self, embed_dim: int, ffn_dim: int, dropout: float, **kwargs):
        super().__init__(**kwargs)
        self.norm1 = layers.LayerNormalization(name="norm1")
        self.hidden = layers.Dense(ffn_dim, activation="elu", name="ffn_hidden")
        self.output_dense = layers.Dense(embed_dim, name="ffn_output")
        self.norm2 = layers.LayerNormalization(name="norm2")
        self.dropout = layers.Dropout(dropout)

    def call(self, query, attended, training=False):
        x = self.norm1(query + self.dropout(attended, training=training))  # [..., E]
        ffn = self.dropout(self.output_dense(self.dropout(self.hidden(x), training=training)), training=training)
        return self.norm2(x + ffn)  # [..., E]


class MultiModalTransformerKeras(keras.Model):
    """Huang, Mo and Lv (ICRA 2022), Fig. 1, in Keras. `call(inputs)` takes the dict of
    `mmtp.spec.INPUT_KEYS` (agents (B, N, T_h, S) float, agents_mask (B, N) bool, lanes
    (B, L, W, D) float, lane_attributes (B, L, A) int, lanes_mask (B, L) bool; any N >= 1,
    L >= 0, W) and returns every name of `OUTPUT_KEYS` and `INTERMEDIATE_KEYS`."""

    def __init__(self, config: Config | None = None, **kwargs):
        super().__init__(**kwargs)
        c = self.config = Config() if config is None else config
        if not isinstance(c, Config):
            raise ValueError(f"config: expected a mmtp.spec.Config, got {type(c).__name__}")
        if c.layer_norm_eps != layers.LayerNormalization().epsilon:
            raise ValueError(f"config.layer_norm_eps: the Keras port uses LayerNormalization's default epsilon "
                             f"{layers.LayerNormalization().epsilon}, got {c.layer_norm_eps}")
        e = c.embed_dim
        self.conv = layers.Conv1D(c.conv_channels, c.conv_kernel, activation="elu", name="agent_encoder_conv")
        self.lstm = layers.LSTM(e, name="agent_encoder_lstm")
        self.waypoint = layers.Dense(c.waypoint_hidden, activation="elu", name="map_encoder_waypoint")
        self.lane_attributes = layers.Dense(c.lane_attribute_hidden, activation="elu",
                                            name="map_encoder_lane_attributes")
        self.fusion = layers.Dense(e, activation="elu", name="map_encoder_fusion")
        self.agent_attention = layers.MultiHeadAttention(num_heads=c.num_heads, key_dim=c.head_dim,
                                                         name="agent_agent_attention")
        self.agent_block = EncoderBlock(e, c.ffn_dim, c.dropout, name="agent_agent")
        self.map_attention = MultiModalAttention(c.num_modes, e, name="agent_map_attention")
        self.map_block = EncoderBlock(e, c.ffn_dim, c.dropout, name="agent_map")
        self.trajectory_decoder = self._decoder(2 * c.future_steps, "trajectory_decoder")
        self.score_decoder = self._decoder(1, "score_decoder")
        self.dropout = layers.Dropout(c.dropout)

    def _decoder(self, out: int, name: str) -> list:
        hidden = [layers.Dense(width, activation="elu", name=f"{name}_{i}")
                  for i, width in enumerate(self.config.decoder_hidden)]
        return hidden + [layers.Dense(out, name=f"{name}_{len(hidden)}")]

    def _mlp(self, stack: list, x, training):
        for layer in stack[:-1]:
            x = self.dropout(layer(x), training=training)  # [..., d_i] -> [..., d_{i+1}]
        return stack[-1](x)  # the last layer: linear, no dropout

    def one_hot(self, attributes):
        """[onehot(a_1, C_1), ..., onehot(a_A, C_A)]; -1 (unknown) and out-of-range give zeros."""
        groups = [ops.cast(ops.equal(attributes[..., a, None], ops.arange(n)), self.compute_dtype)
                  for a, n in enumerate(self.config.lane_attribute_classes)]  # each [B, L, C_a]
        return ops.concatenate(groups, axis=-1)  # [B, L, sum C_a]

    def call(self, inputs, training=False):
        c = self.config
        agents_mask = ops.cast(inputs["agents_mask"], "bool")
        lanes_mask = ops.cast(inputs["lanes_mask"], "bool")
        agents = ops.where(agents_mask[:, :, None, None], inputs["agents"], 0.0)  # padded agents -> 0
        lanes = ops.where(lanes_mask[:, :, None, None], inputs["lanes"], 0.0)  # padded lanes -> 0
        attributes = ops.where(lanes_mask[:, :, None], inputs["lane_attributes"], -1)
        b, n, t_h, s = ops.shape(agents)
        _, l, w, d = ops.shape(lanes)
        e = c.embed_dim

        # agent encoder: a_n = LSTM(ELU(Conv1D(s_n)))_T
        x = self.conv(ops.reshape(agents, (b * n, t_h, s)))  # [B N, T_h, S] -> [B N, T_h - k + 1, C]
        agent_features = ops.reshape(self.lstm(x), (b, n, e))  # [B N, E] -> [B, N, E]

        # map encoder
        waypoints = self.dropout(self.waypoint(lanes), training=training)  # [B, L, W, P]
        pooled = ops.max(waypoints, axis=2, keepdims=True)  # [B, L, 1, P], max-pool over the lane's waypoints
        lane = self.dropout(self.lane_attributes(self.one_hot(attributes)), training=training)  # [B, L, Q]
        fused = ops.concatenate([waypoints, ops.repeat(pooled, w, axis=2),
                                 ops.repeat(lane[:, :, None, :], w, axis=2)], axis=-1)  # [B, L, W, 2P + Q]
        waypoint_features = self.dropout(self.fusion(fused), training=training)  # [B, L, W, E]

        # agent-agent encoder: the target (slot 0) queries every present agent
        target = agent_features[:, :1, :]  # [B, 1, E]
        attended, scores = self.agent_attention(target, agent_features, attention_mask=agents_mask[:, None, :],
                                                return_attention_scores=True, training=training)  # [B, 1, E], [B, H, 1, N]
        interaction = self.agent_block(target, attended, training=training)[:, 0, :]  # [B, E]

        # agent-map encoder: one multi-modal head per mode over all L W waypoints
        keys = ops.reshape(waypoint_features, (b, l * w, e))  # [B, L W, E], lane-major
        key_mask = ops.repeat(lanes_mask, w, axis=1)  # [B, L] -> [B, L W]
        map_heads, map_weights = self.map_attention(interaction, keys, key_mask)  # [B, M, E], [B, M, L W]
        mode_features = self.map_block(interaction[:, None, :], map_heads, training=training)  # [B, M, E]

        m = c.num_modes
        decoder_input = ops.concatenate([
            ops.repeat(agent_features[:, None, 0, :], m, axis=1),  # [B, M, E] target feature
            ops.repeat(interaction[:, None, :], m, axis=1),  # [B, M, E] interaction feature
            mode_features,  # [B, M, E]
        ], axis=-1)  # [B, M, 3E]
        trajectories = ops.reshape(self._mlp(self.trajectory_decoder, decoder_input, training),
                                   (b, m, c.future_steps, 2))  # [B, M, 2 T_f] -> [B, M, T_f, 2]
        scores_m = self._mlp(self.score_decoder, decoder_input, training)[..., 0]  # [B, M, 1] -> [B, M]
        out = {
            "trajectories": trajectories,
            "probabilities": _softmax_over_modes(scores_m),
            "scores": scores_m,
            "agent_attention": scores[:, :, 0, :],  # [B, H, N]
            "map_attention": ops.reshape(map_weights, (b, m, l, w)),  # [B, M, L, W]
            "agent_features": agent_features,
            "waypoint_features": waypoint_features,
            "interaction": interaction,
            "map_heads": map_heads,
            "mode_features": mode_features,
            "decoder_input": decoder_input,
        }
        return out


def _softmax_over_modes(scores):
    """p_m = softmax_m(s_m); with one mode (K = 1) exactly 1, which Keras warns about: intended here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="You are using a softmax over axis")
        return ops.softmax(scores, axis=-1)  # [B, M]


def dummy_inputs(config: Config, batch_size: int = 1, num_agents: int = 2, num_lanes: int = 1,
                 waypoints: int = 2) -> dict:
    """A valid all-zero batch (NumPy), enough to build every layer's weights."""
    import numpy as np

    c = config
    return {
        "agents": np.zeros((batch_size, num_agents, c.history_steps, c.agent_state_dim), np.float32),
        "agents_mask": np.ones((batch_size, num_agents), bool),
        "lanes": np.zeros((batch_size, num_lanes, waypoints, c.waypoint_dim), np.float32),
        "lane_attributes": np.zeros((batch_size, num_lanes, len(c.lane_attribute_classes)), np.int32),
        "lanes_mask": np.ones((batch_size, num_lanes), bool),
    }


def build_model(config: Config | None = None, initialize: bool = True) -> MultiModalTransformerKeras:
    """The Keras model for `config` (the paper's by default) with every weight created. Each
    layer is built from its input shape, as a functional model would build it, without a
    forward pass.

    `initialize=True` runs Keras' initialisers. `initialize=False` creates the variables in
    a `keras.StatelessScope(initialize_variables=False)`, so no initialiser runs (on JAX each
    one compiles an XLA program per shape: 60 of them take ~30 s on a loaded 2-core machine);
    their values are then set by `ports.keras_weights.load_canonical`, and the model must not
    be called before that. Shapes, names and `count_params()` are the same either way.
    """
    model = MultiModalTransformerKeras(config)
    if not initialize:
        with keras.StatelessScope(initialize_variables=False):
            _build(model)
        _forget_deferred(model.weights)
        return model
    return _build(model)


def _forget_deferred(variables) -> None:
    """Take these variables off Keras' global list of deferred ones (Keras internals: the list
    is `global_state`'s "uninitialized_variables"), so that no later Keras call runs their
    initialisers; `keras_weights.load_canonical` gives them their values."""
    from keras.src.backend.common import global_state

    ours = {id(v) for v in variables}
    pending = global_state.get_global_attribute("uninitialized_variables") or []
    global_state.set_global_attribute("uninitialized_variables", [v for v in pending if id(v) not in ours])


def _build(model: MultiModalTransformerKeras) -> MultiModalTransformerKeras:
    c, e = model.config, model.config.embed_dim
    model.conv.build((None, c.history_steps, c.agent_state_dim))
    model.lstm.build((None, c.conv_steps, c.conv_channels))
    model.waypoint.build((None, None, None, c.waypoint_dim))
    model.lane_attributes.build((None, None, c.lane_attribute_dim))
    model.fusion.build((None, None, None, 2 * c.waypoint_hidden + c.lane_attribute_hidden))
    model.agent_attention.build((None, 1, e), (None, None, e))
    model.map_attention.build((None, e), (None, None, e), (None, None))
    for block in (model.agent_block, model.map_block):
        block.norm1.build((None, None, e))  # called on (B, 1, E) and (B, M, E): axis -1 of 3
        block.hidden.build((None, None, e))
        block.output_dense.build((None, None, c.ffn_dim))
        block.norm2.build((None, None, e))
        block.built = True
    for stack in (model.trajectory_decoder, model.score_decoder):
        width = c.decoder_input_dim
        for layer in stack:
            layer.build((None, width))
            width = layer.units
    model.built = True
    return model


__all__ = ["EncoderBlock", "MultiModalAttention", "MultiModalTransformerKeras", "build_model", "dummy_inputs",
           "masked_softmax"]

"""The whole model as one `nn.Module`: inputs -> trajectories, probabilities and attention maps."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from mmtp.spec import INPUT_KEYS, Config, check_layout, load_weights, save_weights

from .._checks import torch_kind

from ..layers import FORMULATIONS
from .agent_agent_encoder import AgentAgentEncoder
from .agent_encoder import AgentEncoder
from .agent_map_encoder import AgentMapEncoder
from .decoders import ScoreDecoder, TrajectoryDecoder
from .map_encoder import MapEncoder


def _check_inputs(config: Config, device: torch.device, inputs: dict[str, Tensor]) -> None:
    """The contract's layout check (`mmtp.spec.check_layout`) on tensor shapes and dtypes, plus
    the device: static properties only, so `forward` stays compile/export friendly.

    Value checks (finite present slots, attribute ranges, a present target) need the data;
    `batch_to_tensors(config=...)` runs the contract's `validate_batch` before conversion.
    """
    for name, t in inputs.items():
        if not isinstance(t, Tensor):
            raise ValueError(f"{name}: expected a torch.Tensor (see mmtp.torch_impl.batch_to_tensors), "
                             f"got {type(t).__name__}")
        if t.device != device:
            raise ValueError(f"{name}: expected a tensor on the model's device {device}, got {t.device}")
    check_layout({k: tuple(t.shape) for k, t in inputs.items()}, {k: torch_kind(t.dtype) for k, t in inputs.items()},
                 config)


class MultiModalTransformer(nn.Module):
    """The motion predictor of Huang, Mo and Lv (ICRA 2022), paper Fig. 1:

        a   = AgentEncoder(agents)                          (B, N, E)
        m   = MapEncoder(lanes, lane_attributes)            (B, L, W, E)
        h   = AgentAgent(a_0; a, agents_mask)               (B, E)
        z   = AgentMap(h; m, lanes_mask)                    (B, M, E)
        x_m = [a_0, h, z_m]                                 (B, M, 3E)
        Y   = TrajectoryDecoder(x)                          (B, M, T_f, 2)
        p   = softmax_m(ScoreDecoder(x))                    (B, M)

    The same function as `mmtp.reference.forward`, batched, masked, and for any dtype and
    device (`model.to(torch.float64)`, `model.cuda()`). Dropout (rate `config.dropout`) is
    active in `train()` mode after every layer where the reference puts it; `eval()` is
    deterministic. `forward` branches only on shapes and settings, never on tensor values,
    so `torch.compile` and `torch.export` trace it whole.

    Args:
        config: the sizes (`mmtp.spec.Config`; the paper's by default).
        attention: "fast" (default) or "literal" -- how both attentions are computed. "literal"
            projects every key and value; "fast" folds the key projection into the query and
            applies the value projection after the weighted sum (exact rewrites; see
            `mmtp.torch_impl.layers.attention`). Same parameters, same outputs up to rounding.

    Weights: `load_canonical` / `canonical_weights` speak the canonical format of
    `mmtp.spec.weights`; `state_dict` is the torch one (see `mmtp.torch_impl.bridge`).

    Agreement with the reference on the same canonical weights, per output, measured as
    max |torch - reference| / max |reference| (tests/test_torch_forward.py):
        float64: <= 1e-10 (observed ~2e-15: summation order only)
        float32: <= 1e-5  (observed <= 1.3e-6 over seeds, both configurations, both
                           formulations; largest on scores and probabilities)
    """

    def __init__(self, config: Config | None = None, attention: str = "fast"):
        super().__init__()
        if config is None:
            config = Config()
        if not isinstance(config, Config):
            raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
        if attention not in FORMULATIONS:
            raise ValueError(f"attention: expected one of {FORMULATIONS}, got {attention!r}")
        c = self.config = config
        self.attention = attention
        e = c.embed_dim
        self.agent_encoder = AgentEncoder(c.agent_state_dim, c.conv_channels, c.conv_kernel, e)
        self.map_encoder = MapEncoder(c.waypoint_dim, c.waypoint_hidden, c.lane_attribute_classes,
                                      c.lane_attribute_hidden, e, c.dropout)
        self.agent_agent = AgentAgentEncoder(e, c.num_heads, c.head_dim, c.ffn_dim, c.dropout, c.layer_norm_eps,
                                             attention)
        self.agent_map = AgentMapEncoder(e, c.num_modes, c.ffn_dim, c.dropout, c.layer_norm_eps, attention)
        self.trajectory_decoder = TrajectoryDecoder(c.decoder_input_dim, c.decoder_hidden, c.future_steps, c.dropout)
        self.score_decoder = ScoreDecoder(c.decoder_input_dim, c.decoder_hidden, c.dropout)

    def forward(self, agents: Tensor, agents_mask: Tensor, lanes: Tensor, lane_attributes: Tensor,
                lanes_mask: Tensor) -> dict[str, Tensor]:
        """Run the model. Inputs as in `mmtp.spec.batch` (any N, L >= 0, W):

            agents (B, N, T_h, S) float, agents_mask (B, N) bool, lanes (B, L, W, D) float,
            lane_attributes (B, L, A) int (-1 unknown), lanes_mask (B, L) bool.

        Padded slots may hold anything (NaN, inf): they are replaced by zeros (attributes by
        -1) before any layer, so they change nothing. Floats are cast to the model's dtype.

        Returns:
            every key of `mmtp.spec.OUTPUT_KEYS` and `INTERMEDIATE_KEYS`, same shapes and
            meanings as the reference: trajectories (B, M, T_f, 2), probabilities (B, M), scores
            (B, M), agent_attention (B, H, N), map_attention (B, M, L, W), agent_features (B, N, E),
            waypoint_features (B, L, W, E), interaction (B, E), map_heads (B, M, E),
            mode_features (B, M, E), decoder_input (B, M, 3E). All are in the autograd graph.
        """
        reference_parameter = self.trajectory_decoder.layers[0].weight
        _check_inputs(self.config, reference_parameter.device, dict(zip(INPUT_KEYS, (
            agents, agents_mask, lanes, lane_attributes, lanes_mask))))
        dtype = reference_parameter.dtype
        zero = torch.zeros((), dtype=dtype, device=agents.device)
        agents = torch.where(agents_mask[:, :, None, None], agents.to(dtype), zero)  # padded agents -> 0
        lanes = torch.where(lanes_mask[:, :, None, None], lanes.to(dtype), zero)  # padded lanes -> 0
        lane_attributes = torch.where(lanes_mask[:, :, None], lane_attributes.long(),
                                      torch.full((), -1, dtype=torch.long, device=lanes.device))

        agent_features = self.agent_encoder(agents)  # [B, N, E]
        waypoint_features = self.map_encoder(lanes, lane_attributes)  # [B, L, W, E]
        interaction, agent_attention = self.agent_agent(agent_features, agents_mask)  # [B, E], [B, H, N]
        mode_features, map_attention, map_heads = self.agent_map(
            interaction, waypoint_features, lanes_mask)  # [B, M, E], [B, M, L, W], [B, M, E]

        b, m, e = mode_features.shape
        decoder_input = torch.cat([
            agent_features[:, None, 0, :].expand(b, m, e),  # [B, M, E] target feature
            interaction[:, None, :].expand(b, m, e),  # [B, M, E] interaction feature
            mode_features,  # [B, M, E]
        ], dim=-1)  # [B, M, 3E]
        trajectories = self.trajectory_decoder(decoder_input)  # [B, M, T_f, 2]
        scores = self.score_decoder(decoder_input)  # [B, M]
        return {
            "trajectories": trajectories,
            "probabilities": torch.softmax(scores, dim=-1),
            "scores": scores,
            "agent_attention": agent_attention,
            "map_attention": map_attention,
            "agent_features": agent_features,
            "waypoint_features": waypoint_features,
            "interaction": interaction,
            "map_heads": map_heads,
            "mode_features": mode_features,
            "decoder_input": decoder_input,
        }

    def forward_batch(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """`forward` on a dict of tensors (as `batch_to_tensors` gives); extra keys such as "future" are ignored."""
        missing = [k for k in INPUT_KEYS if k not in batch]
        if missing:
            raise ValueError(f"batch: missing keys {missing}")
        return self(*(batch[k] for k in INPUT_KEYS))

    # ---- canonical weights (see mmtp.torch_impl.bridge) ------------------------------------
    def load_canonical(self, weights: Mapping[str, np.ndarray]) -> "MultiModalTransformer":
        """Load canonical weights (names and layouts of `mmtp.spec.weights`), cast to the
        model's dtype and device. Raises ValueError naming every missing, unexpected or
        wrongly shaped entry (and non-finite ones). Returns the model."""
        from ..bridge import canonical_to_state_dict

        state = canonical_to_state_dict(weights, self.config)
        dtype = self.trajectory_decoder.layers[0].weight.dtype
        overflow = [n for n, t in state.items() if not bool(torch.isfinite(t.to(dtype)).all())]
        if overflow:  # finite in the file, inf once cast (1e39 in float32)
            raise ValueError(f"weights: values too large for the model's dtype {dtype} in {overflow}")
        self.load_state_dict(state, strict=True)  # copies, casting
        return self

    def canonical_weights(self) -> dict[str, np.ndarray]:
        """The model's parameters as canonical NumPy arrays (the model's dtype), in canonical order."""
        from ..bridge import state_dict_to_canonical

        return state_dict_to_canonical(self.state_dict(), self.config)

    @classmethod
    def from_weights_file(cls, path, config: Config | None = None, attention: str = "fast",
                          dtype: torch.dtype = torch.float32, device="cpu") -> "MultiModalTransformer":
        """A model built from an `.npz` canonical weight file (read by `mmtp.spec.load_weights`,
        no pickle), with the configuration the file carries (or `config`, which must equal it)."""
        weights, stored = load_weights(path, config)
        return cls(stored, attention).to(dtype=dtype, device=device).load_canonical(weights)

    def save_weights(self, path) -> None:
        """Write the model's canonical weights and configuration (`mmtp.spec.save_weights`)."""
        save_weights(path, self.canonical_weights(), self.config)

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per canonical layer, counted from this module's own parameters, keyed and
        ordered as `mmtp.spec.count_by_layer(parameter_shapes(config))`."""
        from ..bridge import parameter_counts

        return parameter_counts(self)


__all__ = ["MultiModalTransformer"]

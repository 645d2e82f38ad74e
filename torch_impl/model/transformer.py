"""The whole model as one `nn.Module`: inputs -> trajectories, probabilities and attention maps."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from mmtp.reference.batch import INPUT_KEYS
from mmtp.reference.config import Config
from mmtp.reference.model.forward import INTERMEDIATE_KEYS, OUTPUT_KEYS

from ..layers import FORMULATIONS
from .agent_agent_encoder import AgentAgentEncoder
from .agent_encoder import AgentEncoder
from .agent_map_encoder import AgentMapEncoder
from .decoders import ScoreDecoder, TrajectoryDecoder
from .map_encoder import MapEncoder


def _check_inputs(config: Config, device: torch.device, agents: Tensor, agents_mask: Tensor, lanes: Tensor,
                  lane_attributes: Tensor, lanes_mask: Tensor) -> None:
    """Shape and dtype checks only: static properties, so `forward` stays compile/export friendly.

    Value checks (finite present slots, attribute ranges, a present target) need the data;
    `mmtp.reference.validate_batch` does them on NumPy batches before conversion.
    """
    def fail(name: str, want: str, got) -> None:
        raise ValueError(f"{name}: expected {want}, got {got}")

    for name, t, ndim, layout in (("agents", agents, 4, "(B, N, T_h, S)"), ("agents_mask", agents_mask, 2, "(B, N)"),
                                  ("lanes", lanes, 4, "(B, L, W, D)"), ("lane_attributes", lane_attributes, 3, "(B, L, A)"),
                                  ("lanes_mask", lanes_mask, 2, "(B, L)")):
        if not isinstance(t, Tensor):
            fail(name, "a torch.Tensor (see mmtp.torch_impl.batch_to_tensors)", type(t).__name__)
        if t.dim() != ndim:
            fail(name, f"shape {layout}", tuple(t.shape))
        if t.device != device:
            fail(name, f"a tensor on the model's device {device}", t.device)
    b, n = agents.shape[0], agents.shape[1]
    l, w = lanes.shape[1], lanes.shape[2]
    want = {
        "agents": (b, n, config.history_steps, config.agent_state_dim),
        "agents_mask": (b, n),
        "lanes": (b, l, w, config.waypoint_dim),
        "lane_attributes": (b, l, len(config.lane_attribute_classes)),
        "lanes_mask": (b, l),
    }
    for name, t in (("agents", agents), ("agents_mask", agents_mask), ("lanes", lanes),
                    ("lane_attributes", lane_attributes), ("lanes_mask", lanes_mask)):
        if tuple(t.shape) != want[name]:
            fail(name, f"shape {want[name]} (B = {b}, N = {n}, L = {l}, W = {w} from agents and lanes)", tuple(t.shape))
    if b < 1 or n < 1 or w < 1:
        fail("agents/lanes", "B >= 1, N >= 1 and W >= 1", f"B = {b}, N = {n}, W = {w}")
    for name, t in (("agents_mask", agents_mask), ("lanes_mask", lanes_mask)):
        if t.dtype != torch.bool:
            fail(name, "dtype torch.bool", t.dtype)
    for name, t in (("agents", agents), ("lanes", lanes)):
        if not t.dtype.is_floating_point:
            fail(name, "a floating-point dtype", t.dtype)
    if lane_attributes.dtype.is_floating_point or lane_attributes.dtype.is_complex or lane_attributes.dtype == torch.bool:
        fail("lane_attributes", "an integer dtype", lane_attributes.dtype)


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
        config: the sizes (`mmtp.reference.Config`; the paper's by default).
        attention: "fast" (default) or "literal" -- how both attentions are computed. "literal"
            projects every key and value; "fast" folds the key projection into the query and
            applies the value projection after the weighted sum (exact rewrites; see
            `mmtp.torch_impl.layers.attention`). Same parameters, same outputs up to rounding.

    Weights: `load_canonical` / `canonical_weights` speak the canonical format of
    `mmtp.reference.weights`; `state_dict` is the torch one (see `mmtp.torch_impl.bridge`).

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
            raise TypeError(f"config: expected mmtp.reference.Config, got {type(config).__name__}")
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
        """Run the model. Inputs as in `mmtp.reference.batch` (any N, L >= 0, W):

            agents (B, N, T_h, S) float, agents_mask (B, N) bool, lanes (B, L, W, D) float,
            lane_attributes (B, L, A) int (-1 unknown), lanes_mask (B, L) bool.

        Padded slots may hold anything (NaN, inf): they are replaced by zeros (attributes by
        -1) before any layer, so they change nothing. Floats are cast to the model's dtype.

        Returns:
            every key of `mmtp.reference.OUTPUT_KEYS` and `INTERMEDIATE_KEYS`, same shapes and
            meanings as the reference: trajectories (B, M, T_f, 2), probabilities (B, M), scores
            (B, M), agent_attention (B, H, N), map_attention (B, M, L, W), agent_features (B, N, E),
            waypoint_features (B, L, W, E), interaction (B, E), map_heads (B, M, E),
            mode_features (B, M, E), decoder_input (B, M, 3E). All are in the autograd graph.
        """
        reference_parameter = self.trajectory_decoder.layers[0].weight
        _check_inputs(self.config, reference_parameter.device, agents, agents_mask, lanes, lane_attributes, lanes_mask)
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
        """Load canonical weights (names and layouts of `mmtp.reference.weights`), cast to the
        model's dtype and device. Raises ValueError naming every missing, unexpected or
        wrongly shaped entry (and non-finite ones). Returns the model."""
        from ..bridge import canonical_to_state_dict

        self.load_state_dict(canonical_to_state_dict(weights, self.config), strict=True)  # copies, casting
        return self

    def canonical_weights(self) -> dict[str, np.ndarray]:
        """The model's parameters as canonical NumPy arrays (the model's dtype), in canonical order."""
        from ..bridge import state_dict_to_canonical

        return state_dict_to_canonical(self.state_dict(), self.config)

    @classmethod
    def from_weights_file(cls, path, config: Config | None = None, attention: str = "fast",
                          dtype: torch.dtype = torch.float32, device="cpu") -> "MultiModalTransformer":
        """A model built from an `.npz` canonical weight file (read by `mmtp.reference.load_weights`,
        no pickle), with the configuration the file carries (or `config`, which must equal it)."""
        import os
        import zipfile

        from mmtp.reference.weights import load_weights

        try:
            weights, stored = load_weights(path, config)
        except (zipfile.BadZipFile, EOFError) as exc:  # load_weights lets these through: an empty file, a corrupt entry
            raise ValueError(f"weights file {os.fspath(path)!r} is not a readable .npz file ({exc})") from exc
        return cls(stored, attention).to(dtype=dtype, device=device).load_canonical(weights)

    def save_weights(self, path) -> None:
        """Write the model's canonical weights and configuration (`mmtp.reference.save_weights`)."""
        from mmtp.reference.weights import save_weights

        save_weights(path, self.canonical_weights(), self.config)

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per canonical layer, counted from this module's own parameters, keyed and
        ordered as `mmtp.reference.count_by_layer(parameter_shapes(config))`."""
        from ..bridge import parameter_counts

        return parameter_counts(self)


__all__ = ["INTERMEDIATE_KEYS", "MultiModalTransformer", "OUTPUT_KEYS"]

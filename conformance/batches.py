"""Seeded random valid batches, in NumPy, for tests and benchmarks (no hypothesis needed).

`random_batch(config, batch_size, seed)` draws a batch that `validate_batch` accepts: a
present target in slot 0, a random number of present neighbours and lanes, padding in
random slots (never the target's), partial histories (leading steps zero), realistic
coordinates (metres in the target frame), random lane attributes including unknown (-1),
and a ground-truth future. The hypothesis strategies in `mmtp.conformance.strategies`
build on the same layout.
"""

from __future__ import annotations

import numpy as np

from mmtp.reference.config import Config


def random_batch(config: Config, batch_size: int = 4, seed: int = 0, *, num_agents: int | None = None,
                 num_lanes: int | None = None, scale: float = 20.0, pad_fraction: float = 0.3) -> dict[str, np.ndarray]:
    """A random valid batch. `num_agents` / `num_lanes` default to the configuration's N and L."""
    rng = np.random.default_rng(seed)
    n = config.num_agents if num_agents is None else num_agents
    l = config.num_lanes if num_lanes is None else num_lanes
    t_h, w = config.history_steps, config.waypoints_per_lane
    agents = rng.normal(0.0, scale / 4, (batch_size, n, t_h, config.agent_state_dim))
    agents[..., :2] = np.cumsum(rng.normal(0.0, 1.0, (batch_size, n, t_h, 2)), axis=2) + rng.uniform(
        -scale, scale, (batch_size, n, 1, 2))
    agents[:, 0, -1, :2] = 0.0  # the target's current position is the origin
    first_step = rng.integers(0, t_h, (batch_size, n))  # partial histories: steps before are missing
    agents[np.arange(t_h)[None, None, :] < first_step[..., None]] = 0.0
    agents_mask = rng.random((batch_size, n)) >= pad_fraction
    agents_mask[:, 0] = True
    lanes = rng.uniform(-scale, scale, (batch_size, l, 1, config.waypoint_dim)) + np.cumsum(
        rng.normal(0.0, 1.0, (batch_size, l, w, config.waypoint_dim)), axis=2)
    lanes_mask = rng.random((batch_size, l)) >= pad_fraction
    attributes = np.stack(
        [rng.integers(-1, c, (batch_size, l)) for c in config.lane_attribute_classes], axis=-1
    ).astype(np.int64)
    future = np.cumsum(rng.normal(0.5, 1.0, (batch_size, config.future_steps, 2)), axis=1)
    return {"agents": agents, "agents_mask": agents_mask, "lanes": lanes, "lane_attributes": attributes,
            "lanes_mask": lanes_mask, "future": future}

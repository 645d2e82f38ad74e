"""A hand-made three-way junction for the training tests (no generator randomness).

The target drives along +x at one of a few speeds and, from the same history and the same
lanes, its future goes straight, left or right (a constant turn rate of +-TURN rad/s), so
no input tells the branches apart: a model that fits them must spread its modes over them.
Lanes: the approach (along -x) and the three branches, as waypoints (x, y, direction).
"""

from __future__ import annotations

import numpy as np

from mmtp.scenes import Sample
from mmtp.spec import Config

DT = 0.1
TURN = 1.0  # rad/s
BRANCHES = {"straight": 0.0, "left": TURN, "right": -TURN}


def junction_config(**changes) -> Config:
    base = dict(history_steps=6, future_steps=10, num_modes=6, max_neighbours=1, num_lanes=4, waypoints_per_lane=5,
                embed_dim=32, ffn_dim=64, num_heads=2, head_dim=8, conv_channels=8, conv_kernel=3, waypoint_hidden=16,
                lane_attribute_hidden=4, decoder_hidden=(64, 32, 16), dropout=0.0, layer_norm_eps=1e-3,
                smooth_l1_beta=1.0, loss_alpha=0.5)  # pinned: a change of the defaults must not move these tests
    base.update(changes)
    return Config(**base)


def _path(speed: float, yaw_rate: float, steps: int) -> np.ndarray:
    """(steps, 2) positions at t = 1..steps of a constant-turn-rate drive from the origin along +x."""
    t = DT * np.arange(1, steps + 1)
    if yaw_rate == 0.0:
        return np.stack([speed * t, np.zeros_like(t)], axis=-1)
    return np.stack([speed / yaw_rate * np.sin(yaw_rate * t), speed / yaw_rate * (1 - np.cos(yaw_rate * t))], axis=-1)


def _lanes(config: Config) -> np.ndarray:
    w = config.waypoints_per_lane
    lanes = np.zeros((config.num_lanes, w, 3))
    s = np.linspace(0.0, 30.0, w)
    lanes[0, :, 0] = s - 30.0  # the approach
    for k, yaw in enumerate(BRANCHES.values(), start=1):
        if k >= config.num_lanes:
            break
        p = _path(10.0, yaw, 30)[np.linspace(0, 29, w).astype(int)]
        lanes[k, :, :2] = p
        lanes[k, :, 2] = yaw * np.linspace(0, 3.0, w)
    return lanes


def junction_samples(config: Config, speeds=(6.0, 8.0, 10.0, 12.0)) -> list[tuple[str, Sample]]:
    """(branch name, Sample) for every speed and branch."""
    out = []
    t_h, n, l = config.history_steps, config.num_agents, config.num_lanes
    lanes = _lanes(config)
    for v in speeds:
        agents = np.zeros((n, t_h, 5))
        agents[0, :, 0] = -v * DT * np.arange(t_h - 1, -1, -1)  # along +x, at the origin now
        agents[0, :, 2] = v
        mask = np.zeros(n, bool)
        mask[0] = True
        for name, yaw in BRANCHES.items():
            out.append((name, Sample(
                agents=agents.copy(), agents_mask=mask.copy(), lanes=lanes.copy(),
                lane_attributes=np.array([[0, 0, 0]] + [[0, 1, 0], [1, 1, 0], [2, 1, 0]][:l - 1], np.int64),
                lanes_mask=np.ones(l, bool), future=_path(v, yaw, config.future_steps),
                scene_id=f"junction-{v}", source="test", target_id=name, current_step=t_h - 1,
                origin=np.zeros(2), heading=0.0, agent_ids=("target",) + ("",) * (n - 1),
                lane_ids=tuple(f"lane{k}" for k in range(l)))))
    return out

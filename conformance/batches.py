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

from mmtp.spec import Config
from mmtp.spec.domains import (ANGLE_CONVENTIONS, ATTRIBUTE_VALUES, BATCH_SCALES, FRAMES, HISTORY_GAPS, SLOT_PATTERNS, missing_steps,
                               present_slots, represent_angles)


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


# ---- scenes with a documented structure, for the hypothesis strategies -------------------------

SCALES, FRAMES = BATCH_SCALES, FRAMES  # declared in the contract (mmtp.spec.domains)
"""Frames of `build_batch`: `centred` (the target at the origin, heading 0, as the data's
encoder writes it) or `moved` (the whole scene, future included, turned by a random angle
and shifted by up to 50 m: the model takes any frame, and every implementation must agree
there too; the batch contract does not require a centred frame)."""
SLOTS = ("anywhere", "high")
"""Where present slots sit: `anywhere` (each slot padded at random) or `high` (every
neighbour and lane slot padded except the last ones: present slots only at high indices)."""
"""Coordinate regimes of `build_batch`:

    realistic   metres in the target frame: neighbours within 30 m at the current step,
                speeds up to ~30 m/s, lanes within ~80 m, headings and directions in [-pi, pi]
    tiny        the realistic scene times 1e-4 (everything within centimetres of the target)
    zero        every present value exactly 0 (a parked target, degenerate lanes): ties everywhere
    far         positions and speeds times 100 (kilometres: a frame that was never centred)
"""

_SCALE_FACTOR = {"realistic": 1.0, "tiny": 1e-4, "zero": 0.0, "far": 100.0}


def build_batch(config: Config, *, batch_size: int, num_agents: int, num_lanes: int, waypoints: int | None = None,
                agent_padding: float = 0.3, lane_padding: float = 0.3, scale: str = "realistic",
                partial_histories: bool = True, seed: int = 0, future: bool = True, frame: str = "centred",
                slots: str = "anywhere", gaps: str = "leading", agent_pattern: str = "random",
                lane_pattern: str = "random", headings: str = "wrapped", directions: str = "wrapped",
                attributes: str = "any") -> dict[str, np.ndarray]:
    """A valid batch of `batch_size` scenes with `num_agents` agent slots (slot 0 the target,
    always present) and `num_lanes` lane slots of `waypoints` waypoints (default: the config's).

    Each neighbour slot is padded with probability `agent_padding`, each lane slot with
    `lane_padding` (1.0 pads every neighbour / every lane). Padded slots hold zeros (the
    masking checks overwrite them). With `partial_histories`, each present agent's history
    starts at a random step (earlier steps zero, as the data encodes missing steps); the
    target's current step is always present and at the origin with heading 0.
    Everything is drawn from `numpy.random.default_rng(seed)`, so the arguments reproduce
    the batch exactly.

    The other dimensions of the contract's domain (`mmtp.spec.domains`), each at its default
    as before: `gaps` (which steps of a present agent's history are missing when
    `partial_histories`: HISTORY_GAPS, each agent drawn apart, about half of them gapped),
    `agent_pattern` / `lane_pattern` (which slots are present: SLOT_PATTERNS; "random" pads each
    with the given probability), `headings` / `directions` (ANGLE_CONVENTIONS), `attributes`
    (ATTRIBUTE_VALUES). Non-default values draw from a second stream, so the defaults rebuild the
    batches they always built.
    """
    if scale not in _SCALE_FACTOR:
        raise ValueError(f"scale: expected one of {SCALES}, got {scale!r}")
    if frame not in FRAMES:
        raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")
    if slots not in SLOTS:
        raise ValueError(f"slots: expected one of {SLOTS}, got {slots!r}")
    if num_agents < 1 or batch_size < 1 or num_lanes < 0:
        raise ValueError(f"expected batch_size >= 1, num_agents >= 1, num_lanes >= 0, got "
                         f"{batch_size}, {num_agents}, {num_lanes}")
    for name, value, known in (("gaps", gaps, HISTORY_GAPS), ("agent_pattern", agent_pattern, SLOT_PATTERNS),
                               ("lane_pattern", lane_pattern, SLOT_PATTERNS), ("headings", headings, ANGLE_CONVENTIONS),
                               ("directions", directions, ANGLE_CONVENTIONS), ("attributes", attributes, ATTRIBUTE_VALUES)):
        if value not in known:
            raise ValueError(f"{name}: expected one of {known}, got {value!r}")
    attributes_choice, heading_convention, direction_convention = attributes, headings, directions
    rng = np.random.default_rng(seed)
    b, n, l = batch_size, num_agents, num_lanes
    w = config.waypoints_per_lane if waypoints is None else waypoints
    t_h, s, d = config.history_steps, config.agent_state_dim, config.waypoint_dim
    dt = 0.1
    factor = _SCALE_FACTOR[scale]

    # agents: constant-velocity tracks with noise, ending at their current positions
    current = rng.uniform(-1.0, 1.0, (b, n, 2)) * 30.0 / np.sqrt(2.0)  # inside the 30 m radius
    current[:, 0] = 0.0
    speed = rng.uniform(0.0, 30.0, (b, n))
    heading = rng.uniform(-np.pi, np.pi, (b, n))
    heading[:, 0] = 0.0  # the target's current heading is +x
    velocity = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # [B, N, 2]
    back = (np.arange(t_h) - (t_h - 1)) * dt  # [T_h], <= 0
    positions = current[:, :, None, :] + back[None, None, :, None] * velocity[:, :, None, :]
    positions = positions + rng.normal(0.0, 0.05, positions.shape) * (back[None, None, :, None] != 0)
    velocities = velocity[:, :, None, :] + rng.normal(0.0, 0.3, (b, n, t_h, 2))
    headings = heading[:, :, None] + rng.normal(0.0, 0.02, (b, n, t_h))
    headings[:, 0, -1] = 0.0
    agents = np.zeros((b, n, t_h, s))
    agents[..., 0:2] = positions * factor
    v_dims = max(0, min(2, s - 2))  # (v_x, v_y) where the state has room for them
    agents[..., 2:2 + v_dims] = velocities[..., :v_dims] * factor
    if s > 4:
        agents[..., 4] = np.where(factor == 0.0, 0.0, np.arctan2(np.sin(headings), np.cos(headings)))
    if s > 5:
        agents[..., 5:] = rng.normal(0.0, 1.0, (b, n, t_h, s - 5)) * factor
    extra = np.random.default_rng([seed, 7])  # the stream of the non-default dimensions
    if partial_histories and gaps == "leading":
        first = rng.integers(0, t_h, (b, n))  # first present step
        agents[np.arange(t_h)[None, None, :] < first[..., None]] = 0.0
    elif partial_histories:
        for i, j in np.ndindex(b, n):
            if extra.random() < 0.5 or gaps == "all":
                agents[i, j, missing_steps(gaps, t_h, extra)] = 0.0
    agents_mask = rng.random((b, n)) >= agent_padding
    if slots == "high":  # only the last neighbour slots present
        agents_mask = np.arange(n)[None, :] >= n - 1 - rng.integers(0, 2, (b, 1))
    if agent_pattern != "random":
        agents_mask[:, 1:] = np.stack([present_slots(agent_pattern, n - 1, extra) for _ in range(b)])
    agents_mask[:, 0] = True
    agents[~agents_mask] = 0.0

    # lanes: gently curving polylines, waypoint features (x, y, direction of travel)
    start = rng.uniform(-60.0, 60.0, (b, l, 1, 2))
    theta0 = rng.uniform(-np.pi, np.pi, (b, l, 1))
    theta = theta0 + np.cumsum(rng.normal(0.0, 0.05, (b, l, w)), axis=-1)  # [B, L, W]
    step = rng.uniform(1.0, 5.0, (b, l, 1, 1))
    offsets = np.cumsum(np.stack([np.cos(theta), np.sin(theta)], axis=-1) * step, axis=-2)  # [B, L, W, 2]
    lanes = np.zeros((b, l, w, d))
    lanes[..., 0:2] = (start + offsets) * factor
    if d > 2:
        lanes[..., 2] = np.where(factor == 0.0, 0.0, np.arctan2(np.sin(theta), np.cos(theta)))
    if d > 3:
        lanes[..., 3:] = rng.normal(0.0, 1.0, (b, l, w, d - 3)) * factor
    lanes_mask = rng.random((b, l)) >= lane_padding
    if slots == "high":  # only the last one or two lane slots present
        lanes_mask = np.arange(l)[None, :] >= l - 1 - rng.integers(0, 2, (b, 1))
    if lane_pattern != "random":
        lanes_mask = np.stack([present_slots(lane_pattern, l, extra) for _ in range(b)]).reshape(b, l)
    attributes = np.stack([rng.integers(-1, c, (b, l)) for c in config.lane_attribute_classes], axis=-1)
    attributes = attributes.reshape(b, l, len(config.lane_attribute_classes)).astype(np.int64)
    if attributes_choice == "unknown":
        attributes[...] = -1
    elif attributes_choice == "top_class":
        attributes[...] = np.asarray(config.lane_attribute_classes) - 1
    attributes[~lanes_mask] = -1

    lanes[~lanes_mask] = 0.0  # after the padding (and `slots`) is decided

    out = {"agents": agents, "agents_mask": agents_mask, "lanes": lanes, "lane_attributes": attributes,
           "lanes_mask": lanes_mask}
    if future:
        ahead = np.arange(1, config.future_steps + 1) * dt  # [T_f]
        turn = rng.normal(0.0, 0.3, (b, 1))
        path = np.stack([np.cos(turn * ahead), np.sin(turn * ahead)], axis=-1)  # [B, T_f, 2]
        out["future"] = (speed[:, :1, None] * ahead[None, :, None] * path
                         + rng.normal(0.0, 0.1, (b, config.future_steps, 2))) * factor
    if frame == "moved":
        move_frame(out, rng.uniform(-np.pi, np.pi, b), rng.uniform(-50.0, 50.0, (b, 2)) * factor)
    if heading_convention != "wrapped" and s > 4 and factor != 0.0:
        recorded = agents_mask[:, :, None] & np.any(agents != 0.0, axis=-1)  # [B, N, T_h]
        agents[..., 4] = np.where(recorded, represent_angles(agents[..., 4], heading_convention, extra), agents[..., 4])
    if direction_convention != "wrapped" and d > 2 and factor != 0.0:
        lane_present = np.broadcast_to(lanes_mask[:, :, None], lanes.shape[:3])
        lanes[..., 2] = np.where(lane_present, represent_angles(lanes[..., 2], direction_convention, extra), lanes[..., 2])
    return out


def move_frame(batch: dict[str, np.ndarray], angle: np.ndarray, shift: np.ndarray) -> None:
    """Turn every sample's scene by `angle` (B,) and shift it by `shift` (B, 2), in place:
    positions p -> R p + t, velocities v -> R v, headings and lane directions + angle
    (wrapped to [-pi, pi]); padded slots stay zero and missing history steps stay zero."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # [B, 2, 2]

    def turn(xy, where, with_shift):  # xy [B, ..., 2], where [B, ...] bool
        r = rot.reshape(rot.shape[:1] + (1,) * (xy.ndim - 2) + (2, 2))
        moved = np.einsum("...ij,...j->...i", r, xy)  # [B, ..., 2]
        if with_shift:
            moved = moved + shift.reshape(shift.shape[:1] + (1,) * (xy.ndim - 2) + (2,))
        return np.where(where[..., None], moved, xy)

    def wrap(a):
        return np.arctan2(np.sin(a), np.cos(a))

    agents = batch["agents"]
    present = batch["agents_mask"][:, :, None] & np.any(agents != 0.0, axis=-1)  # [B, N, T_h] recorded steps
    agents[..., 0:2] = turn(agents[..., 0:2], present, True)
    if agents.shape[-1] >= 4:
        agents[..., 2:4] = turn(agents[..., 2:4], present, False)
    if agents.shape[-1] >= 5:
        agents[..., 4] = np.where(present, wrap(agents[..., 4] + angle[:, None, None]), agents[..., 4])
    lanes = batch["lanes"]
    lane_present = np.broadcast_to(batch["lanes_mask"][:, :, None], lanes.shape[:3])  # [B, L, W]
    lanes[..., 0:2] = turn(lanes[..., 0:2], lane_present, True)
    if lanes.shape[-1] >= 3:
        lanes[..., 2] = np.where(lane_present, wrap(lanes[..., 2] + angle[:, None, None]), lanes[..., 2])
    if "future" in batch:
        batch["future"][...] = turn(batch["future"], np.ones(batch["future"].shape[:2], bool), True)

"""Augmentations of encoded samples that stay valid samples of the paper's encoding.

Both act on a batch in the layout of `mmtp.spec.batch` (NumPy arrays with a leading B; the
five inputs and `future`) and return a new batch; padding stays padding.

**Mirroring** across the target's heading (the x axis of the target frame), M(x, y) = (x, -y):

    agents          (x, y, v_x, v_y, h)  ->  (x, -y, v_x, -v_y, wrap(-h))
    lanes           (x, y, direction)    ->  (x, -y, wrap(-direction))
    lane_attributes turn direction left (1) <-> right (2); none, unknown and the others unchanged
    future          (x, y)               ->  (x, -y)

It is exactly the encoding of the mirrored scene: reflecting the city frame (y -> -y, headings
negated, left and right turns swapped) and encoding it gives these arrays, because the encoder's
choices (the nearest neighbours and lanes, their order, the frame's origin and heading) commute
with a reflection (tests/test_augment.py encodes mirrored scenes to check it). What it does not
keep is the side of the road: a right-hand-traffic scene mirrors into a left-hand-traffic one.

**Heading noise**: the scene seen in a frame whose heading is off by d (a heading estimate in
error by d), i.e. the rotation R(d) about the target:

    agents          (x, y, v_x, v_y, h)  ->  (R(d)(x, y), R(d)(v_x, v_y), wrap(h + d))
    lanes           (x, y, direction)    ->  (R(d)(x, y), wrap(direction + d))
    future          (x, y)               ->  R(d)(x, y)

The encoding writes a missing step as an all-zero row (the paper's zero padding, no step mask),
so rows that are all zero are left as they are: a present row that happens to be all zero (a
target standing still at the origin, heading 0) keeps heading 0 instead of d. Padded agent and
lane slots (mask False) are left as they are.

`augment_batch(batch, rng, mirror_probability, heading_noise)` draws both per sample.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .frame import wrap_angle

TURN_LEFT, TURN_RIGHT = 1, 2  # lane_attributes[..., 0]: 0 none, 1 left, 2 right, -1 unknown
AUGMENTED_KEYS = ("agents", "lanes", "lane_attributes", "future")  # what an augmentation changes


def _present_rows(agents: np.ndarray, agents_mask: np.ndarray) -> np.ndarray:
    """(B, N, T) bool: rows of a present agent that are not all zero (a missing step is all zero)."""
    return np.any(agents != 0, axis=-1) & np.asarray(agents_mask, bool)[:, :, None]


def mirror(batch: Mapping[str, np.ndarray], which: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The batch with samples `which` ((B,) bool; all if None) mirrored across the target's heading."""
    out = dict(batch)
    agents = np.asarray(batch["agents"])
    b = agents.shape[0]
    which = np.ones(b, bool) if which is None else np.asarray(which, bool).reshape(b)
    rows = _present_rows(agents, batch["agents_mask"]) & which[:, None, None]  # [B, N, T]
    a = agents.copy()
    a[..., 1] = np.where(rows, -agents[..., 1], agents[..., 1])
    a[..., 3] = np.where(rows, -agents[..., 3], agents[..., 3])
    a[..., 4] = np.where(rows, wrap_angle(-agents[..., 4]), agents[..., 4])
    out["agents"] = a.astype(agents.dtype)

    lanes = np.asarray(batch["lanes"])
    present = np.asarray(batch["lanes_mask"], bool) & which[:, None]  # [B, L]
    ln = lanes.copy()
    ln[..., 1] = np.where(present[..., None], -lanes[..., 1], lanes[..., 1])
    ln[..., 2] = np.where(present[..., None], wrap_angle(-lanes[..., 2]), lanes[..., 2])
    out["lanes"] = ln.astype(lanes.dtype)

    attributes = np.asarray(batch["lane_attributes"])
    turn = attributes[..., 0]
    swapped = np.where(turn == TURN_LEFT, TURN_RIGHT, np.where(turn == TURN_RIGHT, TURN_LEFT, turn))
    at = attributes.copy()
    at[..., 0] = np.where(present, swapped, turn)
    out["lane_attributes"] = at

    if "future" in batch:
        future = np.asarray(batch["future"])
        f = future.copy()
        f[..., 1] = np.where(which[:, None], -future[..., 1], future[..., 1])
        out["future"] = f
    return out


def _rotate(xy: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """R(d) applied to the last axis (x, y); c, s broadcast against xy[..., 0]."""
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def rotate(batch: Mapping[str, np.ndarray], angles: np.ndarray) -> dict[str, np.ndarray]:
    """The batch seen in frames turned by -angles ((B,) radians): everything rotated by R(angle) about the target."""
    out = dict(batch)
    agents = np.asarray(batch["agents"])
    d = np.asarray(angles, dtype=np.float64).reshape(agents.shape[0])
    c, s = np.cos(d), np.sin(d)
    rows = _present_rows(agents, batch["agents_mask"])  # [B, N, T]
    a = agents.astype(np.float64)
    c4, s4 = c[:, None, None], s[:, None, None]
    turned = np.concatenate([_rotate(a[..., 0:2], c4, s4), _rotate(a[..., 2:4], c4, s4),
                             wrap_angle(a[..., 4:5] + d[:, None, None, None]), a[..., 5:]], axis=-1)
    out["agents"] = np.where(rows[..., None], turned, a).astype(agents.dtype)

    lanes = np.asarray(batch["lanes"])
    present = np.asarray(batch["lanes_mask"], bool)  # [B, L]
    ln = lanes.astype(np.float64)
    turned = np.concatenate([_rotate(ln[..., 0:2], c4, s4), wrap_angle(ln[..., 2:3] + d[:, None, None, None]),
                             ln[..., 3:]], axis=-1)
    out["lanes"] = np.where(present[:, :, None, None], turned, ln).astype(lanes.dtype)

    if "future" in batch:
        future = np.asarray(batch["future"])
        out["future"] = _rotate(future.astype(np.float64), c[:, None], s[:, None]).astype(future.dtype)
    return out


def augment_batch(batch: Mapping[str, np.ndarray], rng: np.random.Generator, mirror_probability: float = 0.0,
                  heading_noise: float = 0.0) -> dict[str, np.ndarray]:
    """Each sample mirrored with probability `mirror_probability`, then turned by an angle drawn
    from N(0, heading_noise^2) (radians). Both 0: the batch unchanged. The draws, in this order:
    rng.random(B) < p (only if p > 0), rng.normal(0, sigma, B) (only if sigma > 0)."""
    if not (0.0 <= float(mirror_probability) <= 1.0):
        raise ValueError(f"mirror_probability: expected a probability in [0, 1], got {mirror_probability!r}")
    if not (np.isfinite(heading_noise) and heading_noise >= 0):
        raise ValueError(f"heading_noise: expected a finite standard deviation >= 0 (radians), got {heading_noise!r}")
    out = dict(batch)
    b = np.shape(batch["agents"])[0]
    if mirror_probability > 0:
        out = mirror(out, rng.random(b) < mirror_probability)
    if heading_noise > 0:
        out = rotate(out, rng.normal(0.0, heading_noise, b))
    return out


__all__ = ["AUGMENTED_KEYS", "augment_batch", "mirror", "rotate"]

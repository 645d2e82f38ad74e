"""The target-centred frame: the paper's coordinate system, and its inverse.

The frame of a sample has its origin at the target's position at the current step and its
x axis along the target's heading at that step (paper, Sec. III-A). With o the origin and
theta the heading, both in the city frame, and R(a) the counter-clockwise rotation by a:

    p_local = R(-theta) (p_city - o)        positions
    v_local = R(-theta) v_city              velocities (and any other free vector)
    h_local = wrap(h_city - theta)          headings and lane directions

and the inverse p_city = R(theta) p_local + o, v_city = R(theta) v_local,
h_city = wrap(h_local + theta). Written out,

    x' =  cos(theta) dx + sin(theta) dy
    y' = -sin(theta) dx + cos(theta) dy

Angles are wrapped to [-pi, pi] by atan2(sin a, cos a). The target's own current state
maps to (0, 0, |v| cos, |v| sin, 0): it sits at the origin heading along +x, exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles (radians) to [-pi, pi]."""
    a = np.asarray(a, dtype=np.float64)
    return np.arctan2(np.sin(a), np.cos(a))


def rotation(theta: float) -> np.ndarray:
    """R(theta): the 2x2 counter-clockwise rotation. (2, 2)"""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Frame:
    """A target-centred frame: `origin` (2,) and `heading` (rad), both in the city frame."""

    origin: tuple[float, float]
    heading: float

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in np.asarray(self.origin, dtype=np.float64).reshape(-1))
        if len(origin) != 2 or not all(np.isfinite(origin)) or not np.isfinite(self.heading):
            raise ValueError(f"Frame: expected a finite 2-d origin and heading, got {self.origin!r}, "
                             f"{self.heading!r}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "heading", float(self.heading))

    @property
    def _cs(self) -> tuple[float, float]:
        return float(np.cos(self.heading)), float(np.sin(self.heading))

    # ---- city -> local ----------------------------------------------------------------
    def points_to_local(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) city positions -> (..., 2) positions in this frame."""
        p = np.asarray(points, dtype=np.float64)
        dx, dy = p[..., 0] - self.origin[0], p[..., 1] - self.origin[1]
        c, s = self._cs
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    def vectors_to_local(self, vectors: np.ndarray) -> np.ndarray:
        """(..., 2) city vectors (velocities) -> (..., 2) rotated into this frame."""
        v = np.asarray(vectors, dtype=np.float64)
        c, s = self._cs
        return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)

    def angles_to_local(self, angles: np.ndarray) -> np.ndarray:
        """City headings -> headings relative to this frame's x axis, wrapped to [-pi, pi]."""
        return wrap_angle(np.asarray(angles, dtype=np.float64) - self.heading)

    def states_to_local(self, states: np.ndarray) -> np.ndarray:
        """(..., 5) city states (x, y, v_x, v_y, heading) -> (..., 5) in this frame."""
        s = np.asarray(states, dtype=np.float64)
        return np.concatenate([self.points_to_local(s[..., 0:2]), self.vectors_to_local(s[..., 2:4]),
                               self.angles_to_local(s[..., 4])[..., None]], axis=-1)

    # ---- local -> city ----------------------------------------------------------------
    def points_to_city(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) positions in this frame -> (..., 2) city positions (the inverse)."""
        p = np.asarray(points, dtype=np.float64)
        c, s = self._cs
        return np.stack([c * p[..., 0] - s * p[..., 1] + self.origin[0],
                         s * p[..., 0] + c * p[..., 1] + self.origin[1]], axis=-1)

    def vectors_to_city(self, vectors: np.ndarray) -> np.ndarray:
        v = np.asarray(vectors, dtype=np.float64)
        c, s = self._cs
        return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)

    def angles_to_city(self, angles: np.ndarray) -> np.ndarray:
        return wrap_angle(np.asarray(angles, dtype=np.float64) + self.heading)

    def states_to_city(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        return np.concatenate([self.points_to_city(s[..., 0:2]), self.vectors_to_city(s[..., 2:4]),
                               self.angles_to_city(s[..., 4])[..., None]], axis=-1)


def points_to_city(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Inverse transform of a sample's local points, from its stored `origin` and `heading`."""
    return Frame(tuple(np.asarray(origin, dtype=np.float64)), float(heading)).points_to_city(points)


__all__ = ["Frame", "points_to_city", "rotation", "wrap_angle"]

"""The small map protocol: lane centrelines and their attributes, from any map source.

A map is anything with a `lanes()` method returning `Lane`s (the `LaneMap` protocol). Every
source plugs in through it: the Argoverse 2 map JSON (`argoverse2.load_av2_map`), the sensor
logs' maps (centrelines derived from boundaries), the Argoverse 1 map API through
`argoverse1.Argoverse1Map`, the synthetic generator, or your own object:

    class MyMap:
        def lanes(self):
            return [Lane(id="17", centerline=np.array([[0, 0], [30, 0]]),
                         turn_direction=0, is_intersection=0, has_traffic_control=-1)]

A `Lane` holds:
    id                   str, unique within the map
    centerline           (P, 2) city coordinates in metres (a third column, z, is dropped),
                         ordered in the direction of travel, P >= 2 with positive length
    turn_direction       0 none, 1 left, 2 right, -1 unknown
    is_intersection      0 / 1, -1 unknown
    has_traffic_control  0 / 1, -1 unknown
    lane_type            free text (Argoverse 2: VEHICLE, BIKE, BUS), informational

The encoder turns a map into a `LaneSet` once per scene: validated lanes, their resampled
waypoints and directions, and the segment arrays that make the nearest-lane query exact and
fast (a bounding-box bound prunes lanes that cannot be among the k nearest).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .lanes import as_polyline, lane_waypoints, point_segment_distances

ATTRIBUTE_RANGES = {"turn_direction": (-1, 2), "is_intersection": (-1, 1), "has_traffic_control": (-1, 1)}


@dataclass(frozen=True)
class Lane:
    """One lane segment of a map. See the module docstring for the fields."""

    id: str
    centerline: np.ndarray
    turn_direction: int = -1
    is_intersection: int = -1
    has_traffic_control: int = -1
    lane_type: str = ""

    def attributes(self) -> tuple[int, int, int]:
        return (int(self.turn_direction), int(self.is_intersection), int(self.has_traffic_control))


@runtime_checkable
class LaneMap(Protocol):
    """What the encoder needs from a map: its lanes."""

    def lanes(self) -> Sequence[Lane]: ...


class LaneSet:
    """A validated, query-ready set of lanes (itself a `LaneMap`).

    `on_bad_lane`: "error" (default) raises ValueError naming the lane; "skip" drops it with a
    warning and records (id, reason) in `skipped`. `allow_empty`: a map with no lanes is an
    error unless this is True, in which case every sample gets all lanes masked.
    """

    def __init__(self, lanes: Iterable[Lane], name: str = "map", *, on_bad_lane: str = "error",
                 allow_empty: bool = False) -> None:
        if on_bad_lane not in ("error", "skip"):
            raise ValueError(f"LaneSet.on_bad_lane: expected 'error' or 'skip', got {on_bad_lane!r}")
        self.name = name
        self.skipped: list[tuple[str, str]] = []
        kept: list[Lane] = []
        polylines: list[np.ndarray] = []
        seen: set[str] = set()
        for lane in lanes:
            lane_id = str(lane.id)
            try:
                if lane_id in seen:
                    raise ValueError(f"{name}: lane {lane_id} appears twice")
                polyline = as_polyline(lane.centerline, f"{name}: lane {lane_id} centreline")
                for attr, (lo, hi) in ATTRIBUTE_RANGES.items():
                    value = getattr(lane, attr)
                    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not lo <= value <= hi:
                        raise ValueError(f"{name}: lane {lane_id} {attr} = {value!r}; expected an int "
                                         f"in [{lo}, {hi}] (-1 = unknown)")
            except ValueError as exc:
                if on_bad_lane == "error":
                    raise
                warnings.warn(f"skipping a bad lane: {exc}", stacklevel=2)
                self.skipped.append((lane_id, str(exc)))
                continue
            seen.add(lane_id)
            kept.append(lane)
            polylines.append(polyline)
        if not kept and not allow_empty:
            raise ValueError(f"{name}: the map has no usable lanes (skipped {len(self.skipped)}); pass "
                             f"allow_empty_map=True to encode samples with every lane masked")
        self._lanes = kept
        self.ids = tuple(str(lane.id) for lane in kept)
        self.attributes = np.array([lane.attributes() for lane in kept], dtype=np.int64).reshape(-1, 3)
        self.centerlines = polylines
        counts = np.array([len(p) - 1 for p in polylines], dtype=np.int64)
        self._seg_lane = np.repeat(np.arange(len(kept)), counts)
        if kept:
            self._seg_start = np.concatenate([p[:-1] for p in polylines])
            self._seg_vec = np.concatenate([np.diff(p, axis=0) for p in polylines])
            self._seg_inv = 1.0 / np.einsum("sd,sd->s", self._seg_vec, self._seg_vec)
            self._lo = np.array([p.min(axis=0) for p in polylines])
            self._hi = np.array([p.max(axis=0) for p in polylines])
            self._first = np.array([p[0] for p in polylines])
        else:
            self._seg_start = self._seg_vec = np.zeros((0, 2))
            self._seg_inv = np.zeros(0)
            self._lo = self._hi = self._first = np.zeros((0, 2))
        self._waypoints: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __repr__(self) -> str:
        return f"LaneSet({self.name!r}, {len(self)} lanes, {len(self.skipped)} skipped)"

    def __len__(self) -> int:
        return len(self._lanes)

    def lanes(self) -> list[Lane]:
        return list(self._lanes)

    def waypoints(self, num_waypoints: int, lanes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Resampled waypoints (M, W, 2) and directions (M, W) of every lane, city frame.

        Computed lazily, lane by lane, and cached: `lanes` (indices) asks only for those lanes
        to be ready; the arrays returned always cover the whole map.
        """
        if num_waypoints not in self._waypoints:
            self._waypoints[num_waypoints] = (np.zeros((len(self), num_waypoints, 2)),
                                              np.zeros((len(self), num_waypoints)), np.zeros(len(self), dtype=bool))
        wp, dirs, done = self._waypoints[num_waypoints]
        wanted = range(len(self)) if lanes is None else lanes
        for i in wanted:
            if not done[i]:
                wp[i], dirs[i] = lane_waypoints(self.centerlines[i], num_waypoints, validated=True)
                done[i] = True
        return wp, dirs

    def distances(self, point) -> np.ndarray:
        """Exact distance from `point` to every lane's centreline polyline. (M,)"""
        return self._exact(np.asarray(point, dtype=np.float64)[:2], np.ones(len(self), dtype=bool))

    def _exact(self, point: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Per-lane minimum over its segments of the point-segment distance (inf if not a candidate)."""
        out = np.full(len(self), np.inf)
        if candidates.all():
            start, vec, inv, lane_of = self._seg_start, self._seg_vec, self._seg_inv, self._seg_lane
        else:
            seg = candidates[self._seg_lane]
            if not np.any(seg):
                return out
            start, vec, inv, lane_of = self._seg_start[seg], self._seg_vec[seg], self._seg_inv[seg], self._seg_lane[seg]
        rx, ry = point[0] - start[:, 0], point[1] - start[:, 1]
        t = np.clip((rx * vec[:, 0] + ry * vec[:, 1]) * inv, 0.0, 1.0)
        dx, dy = rx - t * vec[:, 0], ry - t * vec[:, 1]
        d2 = dx * dx + dy * dy
        starts = np.flatnonzero(np.r_[True, lane_of[1:] != lane_of[:-1]])
        out[lane_of[starts]] = np.sqrt(np.minimum.reduceat(d2, starts))
        return out

    def direction_at(self, point) -> float | None:
        """Direction (rad, city) of the nearest lane's segment closest to `point`; None for an empty map."""
        if len(self) == 0:
            return None
        point = np.asarray(point, dtype=np.float64)[:2]
        lane = int(self.nearest(point, 1)[0][0])
        p = self.centerlines[lane]
        d = point_segment_distances(point, p[:-1], np.diff(p, axis=0))
        v = p[int(np.argmin(d)) + 1] - p[int(np.argmin(d))]
        return float(np.arctan2(v[1], v[0]))

    def nearest(self, point, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest lanes to `point`: indices and distances, nearest first.

        Ties are broken by the lane's position in the map. Exact: a lane is pruned only when
        the distance to its bounding box exceeds the k-th smallest distance to a lane's first
        point, an upper bound that k lanes are known to meet.
        """
        point = np.asarray(point, dtype=np.float64)[:2]
        m = len(self)
        if m == 0 or k <= 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        if m <= k:
            candidates = np.ones(m, dtype=bool)
        else:
            gap = np.maximum(np.maximum(self._lo - point, point - self._hi), 0.0)
            lower = np.hypot(gap[:, 0], gap[:, 1])
            upper = np.hypot(*(self._first - point).T)
            tau = np.partition(upper, k - 1)[k - 1]
            candidates = lower <= tau
        dist = self._exact(point, candidates)
        order = np.lexsort((np.arange(m), dist))[: min(k, m)]
        return order.astype(np.int64), dist[order]

    def nearest_many(self, points, k: int, chunk_elements: int = 65_536) -> list[np.ndarray]:
        """`nearest(point, k)[0]` for each of many points (Q, 2): the same indices, computed in
        vectorised chunks of (points x segments) when the map is small enough, else one by one."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        m, s = len(self), len(self._seg_lane)
        if m == 0 or k <= 0:
            return [np.zeros(0, dtype=np.int64) for _ in points]
        if s > 50_000:
            return [self.nearest(p, k)[0] for p in points]
        starts = np.flatnonzero(np.r_[True, self._seg_lane[1:] != self._seg_lane[:-1]])
        kk = min(k, m)
        out: list[np.ndarray] = []
        step = max(1, chunk_elements // max(s, 1))
        for q0 in range(0, len(points), step):
            p = points[q0: q0 + step]  # (q, 2)
            rx = p[:, 0:1] - self._seg_start[None, :, 0]  # (q, S)
            ry = p[:, 1:2] - self._seg_start[None, :, 1]
            t = np.clip((rx * self._seg_vec[:, 0] + ry * self._seg_vec[:, 1]) * self._seg_inv, 0.0, 1.0)
            dx, dy = rx - t * self._seg_vec[:, 0], ry - t * self._seg_vec[:, 1]
            dist = np.sqrt(np.minimum.reduceat(dx * dx + dy * dy, starts, axis=1))  # (q, M)
            lane_index = np.broadcast_to(np.arange(m), dist.shape)
            order = np.lexsort((lane_index, dist), axis=-1)[:, :kk]  # by distance, then map order
            out.extend(order.astype(np.int64))
        return out


def as_lane_set(lane_map, name: str = "map", *, on_bad_lane: str = "error", allow_empty: bool = False) -> LaneSet:
    """A `LaneSet` from any `LaneMap` (returned as is when it already is one)."""
    if isinstance(lane_map, LaneSet):
        return lane_map
    if lane_map is None:
        if not allow_empty:
            raise ValueError(f"{name}: no map given; pass allow_empty_map=True to encode samples with every "
                             f"lane masked")
        return LaneSet([], name=name, allow_empty=True)
    if not hasattr(lane_map, "lanes") or not callable(lane_map.lanes):
        raise ValueError(f"{name}: expected a map with a lanes() method (the LaneMap protocol), got "
                         f"{type(lane_map).__name__}")
    return LaneSet(lane_map.lanes(), name=name, on_bad_lane=on_bad_lane, allow_empty=allow_empty)


__all__ = ["ATTRIBUTE_RANGES", "Lane", "LaneMap", "LaneSet", "as_lane_set"]

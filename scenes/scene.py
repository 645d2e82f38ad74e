"""A scene: every track of a scenario or log on one 10 Hz step grid, and its map.

This is the common intermediate form. Every loader (Argoverse 2 scenarios, Argoverse 2
sensor logs, Argoverse 1 CSVs, the synthetic generator) produces a `Scene`, and the single
encoder (`encoding.py`) turns a scene into samples. Nothing here is in a target frame yet.

    Tracks.states   (A, T, 5) float64  x, y, v_x, v_y, heading in the city frame (m, m/s, rad)
    Tracks.present  (A, T) bool        True where the track was observed at that step;
                                       states are 0 where it was not
    Tracks.ids      (A,) str           unique track ids
    Tracks.types    (A,) str           canonical object types (see OBJECT_TYPES)
    Tracks.raw_types(A,) str           the source's own category, for reports

Object types are mapped onto Argoverse 2's forecasting taxonomy, plus "other" for Argoverse
1's unclassified OTHERS. `DYNAMIC_TYPES` (the default target and neighbour types) follow
av2-api's dynamic object types, plus "other" (Argoverse 1 does not classify its tracks, and
the paper takes every track as a possible neighbour).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .map_protocol import LaneSet, as_lane_set

OBJECT_TYPES = ("vehicle", "bus", "motorcyclist", "cyclist", "pedestrian", "other", "riderless_bicycle",
                "static", "background", "construction", "unknown")
DYNAMIC_TYPES = ("vehicle", "bus", "motorcyclist", "cyclist", "pedestrian", "other")
STATE_FIELDS = ("x", "y", "v_x", "v_y", "heading")


@dataclass
class Tracks:
    ids: tuple[str, ...]
    types: tuple[str, ...]
    states: np.ndarray
    present: np.ndarray
    raw_types: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.ids = tuple(str(i) for i in self.ids)
        self.types = tuple(str(t) for t in self.types)
        self.raw_types = tuple(str(t) for t in self.raw_types) or self.types
        self.states = np.asarray(self.states, dtype=np.float64)
        self.present = np.asarray(self.present, dtype=bool)
        a = len(self.ids)
        if self.states.ndim != 3 or self.states.shape[0] != a or self.states.shape[2] != 5:
            raise ValueError(f"Tracks.states: expected shape ({a}, T, 5), got {self.states.shape}")
        if self.present.shape != self.states.shape[:2]:
            raise ValueError(f"Tracks.present: expected shape {self.states.shape[:2]}, got {self.present.shape}")
        if len(self.types) != a or len(self.raw_types) != a:
            raise ValueError(f"Tracks: {a} ids but {len(self.types)} types and {len(self.raw_types)} raw types")
        if len(set(self.ids)) != a:
            dup = sorted({i for i in self.ids if self.ids.count(i) > 1})
            raise ValueError(f"Tracks: duplicate track ids {dup[:5]}")
        unknown = sorted(set(self.types) - set(OBJECT_TYPES))
        if unknown:
            raise ValueError(f"Tracks: unknown object types {unknown}; expected one of {OBJECT_TYPES}")
        bad = self.present & ~np.all(np.isfinite(self.states), axis=-1)
        if np.any(bad):
            i, t = np.argwhere(bad)[0]
            raise ValueError(f"track {self.ids[i]}: non-finite state {self.states[i, t].tolist()} at step {t}")
        self.states = np.where(self.present[..., None], self.states, 0.0)

    @property
    def num_tracks(self) -> int:
        return len(self.ids)

    @property
    def num_steps(self) -> int:
        return int(self.states.shape[1])

    def index(self, track_id: str) -> int:
        try:
            return self.ids.index(str(track_id))
        except ValueError:
            raise ValueError(f"track {track_id!r} is not among the {self.num_tracks} tracks "
                             f"(first ids: {list(self.ids[:5])})") from None


@dataclass
class Scene:
    """Tracks + map + what the source says about them.

    `focal_id`: the source's designated target (Argoverse 2 focal track, Argoverse 1 AGENT),
    or None. `scored_ids`: the other tracks the source scores (Argoverse 2's SCORED_TRACK
    category, the multi-agent challenge's targets beside the focal track), in track order.
    `default_current_step`: the source's own "now" (Argoverse 2: the focal track's last
    observed step, 49; Argoverse 1: step 19), or None when every step is as good.
    `has_future`: False for a scene that ends at its present (a test split: nothing was
    recorded after it), whose samples carry no ground-truth future. None (the default) decides
    from the data: False exactly when the scene's last step is its default current step
    (an Argoverse 2 test scenario's 50 steps, an Argoverse 1 test sequence's 20).
    `heading_source` / `velocity_source`: where those state columns came from, for reports.
    `lane_map`: a `LaneSet`, or any `LaneMap`, which is validated into one here.
    """

    scene_id: str
    source: str
    tracks: Tracks
    lane_map: LaneSet
    focal_id: str | None = None
    default_current_step: int | None = None
    scored_ids: tuple[str, ...] = ()
    has_future: bool | None = None
    city: str = ""
    path: str = ""
    step_seconds: float = 0.1
    heading_source: str = ""
    velocity_source: str = ""
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.lane_map = as_lane_set(self.lane_map, f"{self.path or self.scene_id} map")
        if self.focal_id is not None:
            self.focal_id = str(self.focal_id)
            if self.focal_id not in self.tracks.ids:
                raise ValueError(f"{self.path or self.scene_id}: focal track {self.focal_id!r} is not among the "
                                 f"{self.tracks.num_tracks} tracks")
        if self.default_current_step is not None and not 0 <= self.default_current_step < self.tracks.num_steps:
            raise ValueError(f"{self.scene_id}: default current step {self.default_current_step} outside "
                             f"[0, {self.tracks.num_steps})")
        self.scored_ids = tuple(str(i) for i in self.scored_ids)
        unknown = [i for i in self.scored_ids if i not in self.tracks.ids]
        if unknown:
            raise ValueError(f"{self.path or self.scene_id}: scored tracks {unknown[:5]} are not among the "
                             f"{self.tracks.num_tracks} tracks")
        if self.has_future is None:
            self.has_future = self.default_current_step != self.tracks.num_steps - 1
        self.has_future = bool(self.has_future)


__all__ = ["DYNAMIC_TYPES", "OBJECT_TYPES", "STATE_FIELDS", "Scene", "Tracks"]

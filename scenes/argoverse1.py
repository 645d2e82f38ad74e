"""Argoverse 1 motion-forecasting CSVs, the paper's own dataset, and a plug for its map.

A sequence is one CSV, `TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME`, 5 s at 10 Hz (50 steps;
the test split has only the first 20). `load_argoverse1(csv, lane_map)` returns a `Scene`:

- step grid: step = round((t - t_0) / 0.1 s) from the first timestamp; times that do not advance
  by 0.1 s (the median gap: milliseconds are refused), a timestamp more than 25 ms off that
  grid, or two rows of one track on one step, raise ValueError.
- one OBJECT_TYPE per track (a track whose type changes is refused).
- the target: the one track whose OBJECT_TYPE is AGENT (none, or several, raise ValueError);
  the default current step is 19, the last of the 2 s of history the dataset defines.
- object types: AGENT and AV are "vehicle"; OTHERS, which Argoverse 1 does not classify, are
  "other" (a dynamic type: every track can be a neighbour, as in the paper).
- headings: Argoverse 1 has none, so `kinematics.headings_from_displacement` (trusted once
  the agent moved >= 0.5 m within the last second, else the last trusted heading); steps
  before the first trusted displacement take the direction of the nearest lane at that point,
  or 0 (the city x axis) without a map. Velocities: finite differences over the timestamps.
- map: the Argoverse 1 map is a separate download (argoverse-api's `ArgoverseMap`), so it comes
  in through the map protocol. `lane_map` may be
      a LaneMap (anything with `lanes()`), used whatever the city;
      a callable city -> LaneMap, for example `Argoverse1Map(ArgoverseMap())`, which reads
          `city_lane_centerlines_dict[city]`: {lane_id: segment with `.centerline` (P, 2),
          `.turn_direction` ("NONE" / "LEFT" / "RIGHT"), `.is_intersection`,
          `.has_traffic_control`}; Argoverse 1 records all three attributes;
      None, only with allow_empty_map=True: every lane slot is masked.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .kinematics import headings_from_displacement, velocities_from_positions
from .lanes import check_coordinates
from .map_protocol import Lane, LaneSet, as_lane_set
from .reader import Reader
from .scene import Scene, Tracks
from .tables import (check_grid, check_one_row_per_step, check_one_type_per_track, check_rate, check_types, column,
                     first_appearance, require_columns)

AV1_COLUMNS = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
AV1_TYPES = {"AGENT": "vehicle", "AV": "vehicle", "OTHERS": "other"}
AV1_TYPES_OF_COLUMNS = {"TIMESTAMP": "float", "TRACK_ID": "string", "OBJECT_TYPE": "string", "X": "float",
                        "Y": "float", "CITY_NAME": "string"}
AV1_HISTORY_STEPS = 20
STEP_S = 0.1
MAX_GRID_OFFSET_S = 0.025
TURN_CODES = {"NONE": 0, "LEFT": 1, "RIGHT": 2}


def lanes_from_av1_segments(segments: Mapping[Any, Any]) -> list[Lane]:
    """Lanes from argoverse-api LaneSegment-like objects ({lane_id: segment})."""
    lanes = []
    for lane_id, seg in segments.items():
        turn = getattr(seg, "turn_direction", None)
        lanes.append(Lane(
            id=str(lane_id), centerline=np.asarray(seg.centerline, dtype=np.float64),
            turn_direction=TURN_CODES.get(str(turn).upper(), -1) if turn is not None else -1,
            is_intersection=int(bool(seg.is_intersection)) if getattr(seg, "is_intersection", None) is not None else -1,
            has_traffic_control=(int(bool(seg.has_traffic_control))
                                 if getattr(seg, "has_traffic_control", None) is not None else -1),
            lane_type="VEHICLE"))
    return lanes


class Argoverse1Map:
    """The Argoverse 1 map API (argoverse-api's `ArgoverseMap`) as a city -> LaneSet callable.

    Each city's lanes are validated and indexed once, on first use, and cached.
    """

    def __init__(self, api: Any, *, on_bad_lane: str = "error") -> None:
        if not hasattr(api, "city_lane_centerlines_dict"):
            raise ValueError("Argoverse1Map: expected an object with city_lane_centerlines_dict "
                             "(argoverse.map_representation.map_api.ArgoverseMap)")
        self.api, self.on_bad_lane = api, on_bad_lane
        self._cities: dict[str, LaneSet] = {}

    def __call__(self, city: str) -> LaneSet:
        if city not in self._cities:
            segments = self.api.city_lane_centerlines_dict
            if city not in segments:
                raise ValueError(f"Argoverse1Map: no lanes for city {city!r}; the map has {sorted(segments)}")
            self._cities[city] = LaneSet(lanes_from_av1_segments(segments[city]), name=f"Argoverse 1 map {city}",
                                         on_bad_lane=self.on_bad_lane)
        return self._cities[city]


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    try:
        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
            column_types={"TRACK_ID": pa.string(), "OBJECT_TYPE": pa.string(), "CITY_NAME": pa.string()}))
        table.validate(full=True)
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:  # ArrowInvalid: also a non-UTF-8 string column
        raise ValueError(f"{path}: not a readable CSV ({type(exc).__name__}: {exc})") from None
    require_columns(table.column_names, AV1_COLUMNS, path, "an Argoverse 1 sequence has")
    check_types(table.schema, AV1_TYPES_OF_COLUMNS, path)
    out = {c: column(table, c, path) for c in AV1_COLUMNS}
    if len(out["TIMESTAMP"]) == 0:
        raise ValueError(f"{path}: no rows")
    for c in ("TIMESTAMP", "X", "Y"):
        out[c] = out[c].astype(np.float64)
        if not np.all(np.isfinite(out[c])):
            raise ValueError(f"{path}: column {c!r} has non-finite values")
    check_coordinates(np.stack([out["X"], out["Y"]], axis=-1), f"{path}: X, Y (row, column)")
    return out


def _resolve_map(lane_map, city: str, allow_empty_map: bool, on_bad_lane: str, where: str) -> LaneSet:
    if lane_map is None:
        return as_lane_set(None, f"{where} (no map)", allow_empty=allow_empty_map)
    if not hasattr(lane_map, "lanes") and callable(lane_map):
        try:
            lane_map = lane_map(city)
        except Exception as exc:  # noqa: BLE001 -- whatever the user's map raises
            raise ValueError(f"{where}: the map of city {city!r} raised {type(exc).__name__}: {exc}") from None
    return as_lane_set(lane_map, f"map of {city}", on_bad_lane=on_bad_lane, allow_empty=allow_empty_map)


def load_argoverse1(path: str | Path, lane_map: Any = None, *, allow_empty_map: bool = False,
                    on_bad_lane: str = "error") -> Scene:
    """An Argoverse 1 forecasting CSV as a `Scene` (see the module docstring for `lane_map`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such Argoverse 1 CSV")
    rows = _read_csv(path)
    cities = np.unique(rows["CITY_NAME"].astype(str))
    if len(cities) != 1:
        raise ValueError(f"{path}: expected one CITY_NAME, found {cities.tolist()}")
    city = str(cities[0])
    times = np.unique(rows["TIMESTAMP"])
    check_rate(times, STEP_S, path, "TIMESTAMP", MAX_GRID_OFFSET_S, "s")
    offset = times - times[0]
    check_grid(len(np.unique(rows["TRACK_ID"].astype(str))), float(offset[-1]) / STEP_S, path, unit="TIMESTAMP")
    grid = np.rint(offset / STEP_S).astype(np.int64)
    off = np.abs(offset - grid * STEP_S)
    if np.any(off > MAX_GRID_OFFSET_S):
        k = int(np.argmax(off))
        raise ValueError(f"{path}: TIMESTAMP {times[k]} is {off[k] * 1e3:.0f} ms off the 10 Hz grid")
    if len(np.unique(grid)) != len(grid):
        raise ValueError(f"{path}: two TIMESTAMPs fall on one 10 Hz step")
    step = grid[np.searchsorted(times, rows["TIMESTAMP"])]
    track_id = rows["TRACK_ID"].astype(str)
    kind = rows["OBJECT_TYPE"].astype(str)
    ids, track, first = first_appearance(track_id)
    raw_types = kind[first].tolist()
    check_one_type_per_track(track, kind, ids, path, "OBJECT_TYPE")
    agents = [ids[k] for k, t in enumerate(raw_types) if t == "AGENT"]
    if len(agents) != 1:
        raise ValueError(f"{path}: expected exactly one AGENT track (the target), found {len(agents)}: {agents[:5]}")
    unknown = sorted(set(raw_types) - set(AV1_TYPES))
    if unknown:
        raise ValueError(f"{path}: unknown OBJECT_TYPE {unknown}; expected {sorted(AV1_TYPES)}")
    num_steps = int(grid[-1]) + 1
    check_one_row_per_step(track, step, num_steps, ids, path)
    a = len(ids)
    positions = np.zeros((a, num_steps, 2))
    present = np.zeros((a, num_steps), dtype=bool)
    positions[track, step] = np.stack([rows["X"], rows["Y"]], axis=-1)
    present[track, step] = True
    step_times = np.arange(num_steps) * STEP_S
    step_times[grid] = offset
    velocities = velocities_from_positions(positions, present, step_times)

    lane_set = _resolve_map(lane_map, city, allow_empty_map, on_bad_lane, str(path))
    headings = headings_from_displacement(positions, present)
    unknown_heading = present & np.isnan(headings)
    for i, t in np.argwhere(unknown_heading):
        direction = lane_set.direction_at(positions[i, t])
        headings[i, t] = 0.0 if direction is None else direction
    headings = np.where(present, headings, 0.0)
    states = np.concatenate([positions, velocities, headings[..., None]], axis=-1)
    notes = [f"{int(unknown_heading.sum())} observed steps before a trusted displacement took the "
             f"{'lane direction' if len(lane_set) else 'city x axis'} as heading"]
    return Scene(scene_id=path.stem, source="argoverse1",
                 tracks=Tracks(ids=tuple(ids), types=tuple(AV1_TYPES[t] for t in raw_types), states=states,
                               present=present, raw_types=tuple(raw_types)),
                 lane_map=lane_set, focal_id=agents[0],
                 default_current_step=AV1_HISTORY_STEPS - 1 if num_steps >= AV1_HISTORY_STEPS else None,
                 city=city, path=str(path), heading_source="displacement over >= 0.5 m within 1 s, held otherwise",
                 velocity_source="finite differences of positions over timestamps", notes=notes)


_MAP_FACTORIES: dict[str, Any] = {}


def _map_factory(spec: str):
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"--av1-map: expected module:factory, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module), attr, None)
    except Exception as exc:  # noqa: BLE001 -- whatever importing the user's module raises
        raise ValueError(f"--av1-map {spec}: cannot import {module!r} ({type(exc).__name__}: {exc})") from None
    if not callable(factory):
        raise ValueError(f"--av1-map: {spec} is not a callable")
    return factory


def check_map_factory(spec: str | None) -> None:
    """A run-level check, made once before any item: `module:factory` names an importable
    callable (it is called in each worker, and what it raises there is that item's failure)."""
    if spec is not None:
        _map_factory(spec)


def resolve_map_factory(spec: str | None):
    """`module:factory` -> factory(): a zero-argument callable that returns the Argoverse 1 map
    (a LaneMap, or a city -> LaneMap callable such as `Argoverse1Map(ArgoverseMap())`).
    Called once per process and cached, so each worker loads the map once."""
    if spec is None:
        return None
    if spec not in _MAP_FACTORIES:
        factory = _map_factory(spec)
        try:
            _MAP_FACTORIES[spec] = factory()
        except Exception as exc:  # noqa: BLE001 -- whatever the user's factory raises
            raise ValueError(f"--av1-map {spec}: the factory raised {type(exc).__name__}: {exc}") from None
    return _MAP_FACTORIES[spec]


def is_csv(name: str) -> bool:
    return name.lower().endswith(".csv")


def _load_item(item, config, *, av1_map: Any, allow_empty_map: bool, on_bad_lane: str,
               **_other_readers_options) -> Scene:
    lane_map = resolve_map_factory(av1_map) if isinstance(av1_map, str) else av1_map
    return load_argoverse1(item.path, lane_map, allow_empty_map=allow_empty_map, on_bad_lane=on_bad_lane)


def _check_options(*, av1_map: Any = None, **_other_readers_options) -> None:
    if isinstance(av1_map, str):
        check_map_factory(av1_map)


READER = Reader(kind="argoverse1", description="an Argoverse 1 forecasting CSV: *.csv, its map through --av1-map",
                load=_load_item, file_item=is_csv, check_options=_check_options)


__all__ = ["AV1_COLUMNS", "AV1_TYPES", "Argoverse1Map", "READER", "TURN_CODES", "check_map_factory", "is_csv",
           "lanes_from_av1_segments", "load_argoverse1", "resolve_map_factory"]

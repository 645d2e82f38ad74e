"""Argoverse 2 motion-forecasting scenarios: the scenario parquet and the static-map JSON.

A scenario folder holds `scenario_<id>.parquet` (one row per track and timestep, 110 steps at
10 Hz) and `log_map_archive_<id>.json`. `load_scenario(folder)` returns a `Scene`:

- tracks: every track_id, in order of first appearance; states from `position_x/y`,
  `velocity_x/y` and `heading` as the dataset gives them (the heading field, not the
  displacement: stationary agents keep a meaningful heading); `present` from the rows that
  exist (a timestep without a row is a gap, zero-padded in histories). The `observed` column
  only sets the default current step: the focal track's last observed step (49). A test-split
  scenario (50 observed steps, no rows after them) ends at that step: its scene has no future
  (`Scene.has_future`), and it encodes samples without one.
- time: `timestep` is the 10 Hz step index; timesteps that do not advance by one (the median
  gap: times in another unit) are refused.
- scored tracks: `object_category` 2 (SCORED_TRACK), the multi-agent challenge's targets
  beside the focal track (category 3), as `Scene.scored_ids`.
- object types: the dataset's own (`vehicle`, `pedestrian`, ...), one per track (a track whose
  type changes is refused); an unrecognised type string becomes "unknown".
- focal track: `focal_track_id` (one value per file, and it must be one of the tracks).
- map: `load_av2_map`, lanes from `lane_segments` with attributes
      turn_direction      derived from the centreline's heading change (`lanes.turn_direction`)
      is_intersection     the map's `is_intersection`
      has_traffic_control -1 (unknown): Argoverse 2 maps do not record it
  and the centreline stored in the map (`centerline`), or, where a map has none (the sensor
  logs'), the midpoint line of `left_lane_boundary` and `right_lane_boundary`.

Errors (ValueError, naming the file): a damaged parquet (read and validated by
`tables.read_table` before any conversion), a missing column, a column whose type is not
av2-api's (`SCENARIO_TYPES`: a bool position, "observed" as strings), duplicate (track,
timestep) rows, a negative timestep or one beyond `tables.MAX_STEPS`, non-finite values,
several or unknown focal ids; a map that is no JSON (or nested too deep to parse), without
`lane_segments` or with no usable lane, a coordinate that is not a JSON number (`"x": true`),
an `is_intersection` that is not true/false/null (`"false"`), a lane with fewer than two
points (or skip it with a warning: `on_bad_lane="skip"`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .lanes import centreline_from_boundaries, check_coordinates, turn_direction
from .map_protocol import Lane, LaneSet
from .reader import Reader
from .scene import OBJECT_TYPES, Scene, Tracks
from .tables import (check_grid, check_one_row_per_step, check_one_type_per_track, check_rate, check_types, column,
                     first_appearance, read_table, require_columns)

SCENARIO_COLUMNS = ("track_id", "object_type", "timestep", "position_x", "position_y", "heading",
                    "velocity_x", "velocity_y", "observed", "focal_track_id")
OPTIONAL_COLUMNS = ("object_category", "scenario_id", "city")
# av2-api's scenario schema (av2/datasets/motion_forecasting/scenario_serialization.py) as kinds
SCENARIO_TYPES = {"track_id": "string", "object_type": "string", "timestep": "int", "position_x": "float",
                  "position_y": "float", "heading": "float", "velocity_x": "float", "velocity_y": "float",
                  "observed": "bool", "focal_track_id": "string", "object_category": "int", "scenario_id": "string",
                  "city": "string"}
CENTERLINE_SOURCES = ("auto", "stored", "boundaries")
SCORED_CATEGORY = 2  # av2's TrackCategory.SCORED_TRACK: the multi-agent challenge scores these and the focal track


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _points(raw, where: str) -> np.ndarray:
    """[{x, y, z}, ...] -> (P, 2). A coordinate must be a JSON number: true, "1.5" or null is a
    ValueError naming the point (float() would read true as 1.0)."""
    if not isinstance(raw, list):
        raise ValueError(f"{where}: expected a list of {{x, y, z}} points, got {type(raw).__name__}")
    for k, p in enumerate(raw):
        if not isinstance(p, dict) or not _number(p.get("x")) or not _number(p.get("y")):
            shown = {c: p.get(c) for c in ("x", "y")} if isinstance(p, dict) else p
            raise ValueError(f"{where}: point {k} is {str(shown)[:80]}; expected numeric 'x' and 'y'")
    try:
        points = np.array([[p["x"], p["y"]] for p in raw], dtype=np.float64).reshape(-1, 2)
    except OverflowError as exc:  # an integer beyond float64
        raise ValueError(f"{where}: a coordinate is beyond float64 ({exc})") from None
    if not np.all(np.isfinite(points)):  # JSON's Infinity / NaN, or 1e400
        raise ValueError(f"{where}: point {int(np.argwhere(~np.isfinite(points))[0][0])} is not finite")
    check_coordinates(points, where)
    return points


def read_av2_lanes(path: str | Path, *, centerline_source: str = "auto",
                   lane_types: tuple[str, ...] | None = None) -> list[Lane]:
    """The lanes of an Argoverse 2 map JSON, unvalidated (LaneSet validates)."""
    path = Path(path)
    if centerline_source not in CENTERLINE_SOURCES:
        raise ValueError(f"centerline_source: expected one of {CENTERLINE_SOURCES}, got {centerline_source!r}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such map file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot be read as JSON text ({type(exc).__name__}: {exc})") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError; nesting too deep to parse
        raise ValueError(f"{path}: not valid JSON ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or "lane_segments" not in data:
        raise ValueError(f"{path}: expected a JSON object with 'lane_segments'")
    segments = data["lane_segments"]
    segments = list(segments.values()) if isinstance(segments, dict) else segments
    if not isinstance(segments, list):
        raise ValueError(f"{path}: 'lane_segments' must be an object or a list")
    lanes = []
    for k, seg in enumerate(segments):
        if not isinstance(seg, dict) or "id" not in seg:
            raise ValueError(f"{path}: lane segment #{k} has no 'id'")
        if not isinstance(seg["id"], (int, str)) or isinstance(seg["id"], bool):
            raise ValueError(f"{path}: lane segment #{k} has id {str(seg['id'])[:40]}; expected an integer or a string")
        lane_id = str(seg["id"])
        where = f"{path}: lane {lane_id}"
        lane_type = seg.get("lane_type", "")
        if not isinstance(lane_type, str):
            raise ValueError(f"{where}: lane_type is {str(lane_type)[:40]}; expected a string")
        if lane_types is not None and lane_type not in lane_types:
            continue
        stored = seg.get("centerline")
        if centerline_source == "stored" and stored is None:
            raise ValueError(f"{where}: has no 'centerline' (centerline_source='stored')")
        if stored is not None and centerline_source != "boundaries":
            centerline = _points(stored, f"{where} centerline")
        else:
            for key in ("left_lane_boundary", "right_lane_boundary"):
                if key not in seg:
                    raise ValueError(f"{where}: has neither a 'centerline' nor a '{key}'")
            left = _points(seg["left_lane_boundary"], f"{where} left_lane_boundary")
            right = _points(seg["right_lane_boundary"], f"{where} right_lane_boundary")
            if len(left) < 2 or len(right) < 2:
                # let LaneSet report it (or skip it) like any other short lane
                centerline = left if len(left) < 2 else right
            else:
                centerline = centreline_from_boundaries(left, right, name=where)
        try:
            turn = turn_direction(centerline) if len(centerline) >= 2 else -1
        except ValueError:
            turn = -1  # degenerate: LaneSet reports it
        flag = seg.get("is_intersection")
        if flag is not None and not isinstance(flag, bool):  # "false" would read as True
            raise ValueError(f"{where}: is_intersection is {flag!r}; expected true, false or null")
        is_intersection = -1 if flag is None else int(flag)
        lanes.append(Lane(id=lane_id, centerline=centerline, turn_direction=turn, is_intersection=is_intersection,
                          has_traffic_control=-1, lane_type=lane_type))
    return lanes


def load_av2_map(path: str | Path, *, centerline_source: str = "auto", lane_types: tuple[str, ...] | None = None,
                 on_bad_lane: str = "error", allow_empty_map: bool = False) -> LaneSet:
    """An Argoverse 2 map JSON as a validated `LaneSet`."""
    lanes = read_av2_lanes(path, centerline_source=centerline_source, lane_types=lane_types)
    return LaneSet(lanes, name=str(path), on_bad_lane=on_bad_lane, allow_empty=allow_empty_map)


def scenario_files(path: str | Path) -> tuple[Path, Path]:
    """(parquet, map json) of a scenario folder, or of a parquet next to its map."""
    path = Path(path)
    if path.is_file():
        folder, parquets = path.parent, [path]
    elif path.is_dir():
        folder, parquets = path, sorted(path.glob("scenario_*.parquet"))
    else:
        raise FileNotFoundError(f"{path}: no such file or folder")
    if len(parquets) != 1:
        raise ValueError(f"{folder}: expected one scenario_*.parquet, found {len(parquets)}")
    maps = sorted(folder.glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise ValueError(f"{folder}: expected one log_map_archive_*.json next to the scenario, found {len(maps)}")
    return parquets[0], maps[0]


def read_scenario_tracks(path: str | Path) -> tuple[Tracks, dict]:
    """The tracks of a scenario parquet, and what else the file says (focal id, city, ...)."""
    path = Path(path)
    table = read_table(path, "parquet", SCENARIO_COLUMNS + OPTIONAL_COLUMNS)
    require_columns(table.column_names, SCENARIO_COLUMNS, path, "an Argoverse 2 scenario needs")
    check_types(table.schema, SCENARIO_TYPES, path)
    columns = table.column_names
    if table.num_rows == 0:
        raise ValueError(f"{path}: no rows")
    track_id = column(table, "track_id", path).astype(str)
    timestep = column(table, "timestep", path)
    if timestep.min() < 0:
        raise ValueError(f"{path}: negative timestep {int(timestep.min())}")
    ids, track, first = first_appearance(track_id)
    check_rate(np.unique(timestep), 1, path, "timestep", 0, "steps")
    check_grid(len(ids), float(timestep.max()), path)
    num_steps = int(timestep.max()) + 1
    check_one_row_per_step(track, timestep, num_steps, ids, path, unit="timestep")
    values = np.stack([column(table, c, path).astype(np.float64)
                       for c in ("position_x", "position_y", "velocity_x", "velocity_y", "heading")], axis=-1)
    bad = ~np.all(np.isfinite(values), axis=1)
    if np.any(bad):
        k = np.flatnonzero(bad)[0]
        raise ValueError(f"{path}: non-finite position/velocity/heading for track {track_id[k]} at timestep {timestep[k]}")
    check_coordinates(values, f"{path}: position_x/y, velocity_x/y, heading (row, column)")
    states = np.zeros((len(ids), num_steps, 5))
    present = np.zeros((len(ids), num_steps), dtype=bool)
    states[track, timestep] = values
    present[track, timestep] = True
    object_type = column(table, "object_type", path).astype(str)
    check_one_type_per_track(track, object_type, ids, path, "object_type")
    raw_types = object_type[first]
    types = [t if t in OBJECT_TYPES else "unknown" for t in raw_types]
    focal = np.unique(column(table, "focal_track_id", path).astype(str))
    if len(focal) != 1:
        raise ValueError(f"{path}: expected one focal_track_id, found {focal.tolist()[:5]}")
    focal_id = str(focal[0])
    if focal_id not in set(ids):
        raise ValueError(f"{path}: focal track {focal_id!r} (column focal_track_id) is not among the "
                         f"{len(ids)} tracks")
    observed = column(table, "observed", path)
    focal_rows = (track_id == focal_id) & observed
    scored = set()
    if "object_category" in columns:  # av2's TrackCategory: 2 SCORED_TRACK, 3 FOCAL_TRACK
        scored = set(track_id[column(table, "object_category", path) == SCORED_CATEGORY].tolist()) - {focal_id}
    info = {
        "focal_id": focal_id,
        "scored_ids": tuple(i for i in ids if i in scored),
        "default_current_step": int(timestep[focal_rows].max()) if np.any(focal_rows) else None,
        "city": str(column(table, "city", path)[0]) if "city" in columns else "",
        "scenario_id": str(column(table, "scenario_id", path)[0]) if "scenario_id" in columns else "",
    }
    return Tracks(ids=tuple(ids), types=tuple(types), states=states, present=present,
                  raw_types=tuple(raw_types.tolist())), info


def load_scenario(path: str | Path, *, map_path: str | Path | None = None, lane_types: tuple[str, ...] | None = None,
                  centerline_source: str = "auto", on_bad_lane: str = "error",
                  allow_empty_map: bool = False) -> Scene:
    """An Argoverse 2 scenario (folder, or parquet with its map beside it) as a `Scene`."""
    parquet, found_map = scenario_files(path) if map_path is None else (Path(path), Path(map_path))
    tracks, info = read_scenario_tracks(parquet)
    lane_set = load_av2_map(found_map, centerline_source=centerline_source, lane_types=lane_types,
                            on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)
    scene_id = info["scenario_id"] or parquet.stem.removeprefix("scenario_")
    notes = []
    if info["default_current_step"] is None:
        notes.append("the focal track has no observed rows: no default current step")
    return Scene(scene_id=scene_id, source="argoverse2", tracks=tracks, lane_map=lane_set,
                 focal_id=info["focal_id"], default_current_step=info["default_current_step"],
                 scored_ids=info["scored_ids"], city=info["city"],
                 path=str(parquet), heading_source="dataset heading column",
                 velocity_source="dataset velocity_x/velocity_y columns", notes=notes)


def is_scenario_file(name: str) -> bool:
    """`scenario_<id>.parquet`: a scenario, named by its own file (its map beside it)."""
    return name.startswith("scenario_") and name.endswith(".parquet")


def is_scenario_folder(folder: Path) -> bool:
    return any(folder.glob("scenario_*.parquet"))


def scenario_name(path: str) -> str:
    """The scenario id: the folder's name, or the parquet's stem without `scenario_`."""
    p = Path(path)
    return p.stem.removeprefix("scenario_") if p.is_file() else p.name


def _load_item(item, config, *, allow_empty_map: bool, on_bad_lane: str, **_other_readers_options) -> Scene:
    return load_scenario(item.path, on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)


READER = Reader(kind="argoverse2", description="an Argoverse 2 scenario: a folder holding scenario_*.parquet, or that "
                "parquet", load=_load_item, file_item=is_scenario_file, folder_item=is_scenario_folder,
                name=scenario_name)


__all__ = ["CENTERLINE_SOURCES", "READER", "SCENARIO_COLUMNS", "is_scenario_file", "is_scenario_folder", "load_av2_map",
           "load_scenario", "read_av2_lanes", "read_scenario_tracks", "scenario_files", "scenario_name"]

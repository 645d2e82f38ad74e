"""Argoverse 2 sensor logs as a second real source: tracked cuboids -> city-frame trajectories.

A log folder holds `annotations.feather` (one row per tracked cuboid per lidar sweep, pose in
the ego-vehicle frame of that sweep), `city_SE3_egovehicle.feather` (the ego pose in the city
frame, at a denser set of timestamps that includes every sweep) and `map/log_map_archive_*.json`
(lane segments with boundaries but no centrelines). `load_sensor_log(folder)` returns a `Scene`:

- files: both feathers are read and validated in full before any conversion
  (`tables.read_table`; a flipped byte is a ValueError naming the file, never a crash) and
  their column types checked against av2-api's (`COLUMN_TYPES`: a bool `tx_m` is refused);
  an empty ego-pose table is a ValueError naming it.
- step grid: the annotated sweeps, each assigned to step round((t - t_0) / 100 ms) with t_0 the
  first sweep. Sweeps that do not advance by 100 ms (the median gap: timestamps in another unit
  than nanoseconds) are refused, and so is a timestamp that int64 cannot hold. The shared logs'
  sweeps sit within 3.3 ms of that 10 Hz grid; a sweep more than 25 ms off it raises ValueError, two sweeps on one step raise, and a dropped sweep leaves an
  unobserved step. Positions are the raw annotated ones (no interpolation, no smoothing), so a
  sample's ground truth is exactly the annotation rows.
- city pose of a cuboid: R_city = R_ego R_object, t_city = R_ego t_object + t_ego, with the
  quaternions (qw, qx, qy, qz) normalised; x, y from t_city; heading = yaw of R_city,
  atan2(R[1, 0], R[0, 0]). Every sweep's timestamp must have an ego pose (it does in
  Argoverse 2); a missing one raises ValueError.
- velocities: `kinematics.velocities_from_positions` over the true sweep times (backward
  differences; the first step of a run takes the forward difference).
- tracks: one per `track_uuid`, of one category (a track whose category changes is refused);
  gaps in a track stay gaps (not interpolated). The ego vehicle is
  a track of its own, "ego" (type vehicle), from the ego poses at the sweeps; EGO_VEHICLE
  annotation rows (log 3b3570b4 has them, at the ego origin) are dropped as duplicates of it.
- object types: `CATEGORY_TYPES` maps the sensor taxonomy onto the forecasting one. BICYCLE,
  MOTORCYCLE and WHEELED_DEVICE are the vehicle without its rider (riders are annotated
  separately as BICYCLIST, MOTORCYCLIST, WHEELED_RIDER), all parked in the shared logs:
  "riderless_bicycle", not dynamic. STROLLER, WHEELCHAIR, DOG, ANIMAL and any unlisted category
  become "unknown" (not dynamic either).
- map: `argoverse2.load_av2_map`, every centreline derived from its boundaries.
- no focal track and no default current step: every eligible track at every eligible step
  is a sample (targets="all", steps="all").
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mmtp.spec.arguments import exact_integers

from .argoverse2 import load_av2_map
from .kinematics import velocities_from_positions
from .lanes import check_coordinates
from .reader import Reader
from .scene import Scene, Tracks
from .tables import (check_grid, check_one_row_per_step, check_one_type_per_track, check_rate, check_types, column,
                     first_appearance, read_table, require_columns)

ANNOTATION_COLUMNS = ("timestamp_ns", "track_uuid", "category", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
# av2-api's sensor schema as kinds (annotations.feather and city_SE3_egovehicle.feather)
COLUMN_TYPES = {"timestamp_ns": "int", "track_uuid": "string", "category": "string", "qw": "float", "qx": "float",
                "qy": "float", "qz": "float", "tx_m": "float", "ty_m": "float", "tz_m": "float"}
STEP_NS = 100_000_000
MAX_GRID_OFFSET_NS = 25_000_000
EGO_ID = "ego"

CATEGORY_TYPES = {
    "REGULAR_VEHICLE": "vehicle", "LARGE_VEHICLE": "vehicle", "BOX_TRUCK": "vehicle", "TRUCK": "vehicle",
    "TRUCK_CAB": "vehicle", "VEHICULAR_TRAILER": "vehicle", "RAILED_VEHICLE": "vehicle", "EGO_VEHICLE": "vehicle",
    "BUS": "bus", "SCHOOL_BUS": "bus", "ARTICULATED_BUS": "bus",
    "PEDESTRIAN": "pedestrian", "OFFICIAL_SIGNALER": "pedestrian",
    "BICYCLIST": "cyclist", "WHEELED_RIDER": "cyclist", "MOTORCYCLIST": "motorcyclist",
    "BICYCLE": "riderless_bicycle", "MOTORCYCLE": "riderless_bicycle", "WHEELED_DEVICE": "riderless_bicycle",
    "STROLLER": "unknown", "WHEELCHAIR": "unknown", "DOG": "unknown", "ANIMAL": "unknown",
    "BOLLARD": "static", "CONSTRUCTION_CONE": "construction", "CONSTRUCTION_BARREL": "construction",
    "SIGN": "static", "STOP_SIGN": "static", "MESSAGE_BOARD_TRAILER": "construction",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN": "static", "MOBILE_PEDESTRIAN_SIGN": "static",
    "TRAFFIC_LIGHT_TRAILER": "construction",
}


def quaternion_matrices(qw, qx, qy, qz, where: str = "quaternion", name=None) -> np.ndarray:
    """Rotation matrices of (w, x, y, z) quaternions, normalised first. (K,) x 4 -> (K, 3, 3)

    A zero or non-finite quaternion is a ValueError naming `where` and `name(k)` (default "row k").
    """
    q = np.stack([np.asarray(v, dtype=np.float64) for v in (qw, qx, qy, qz)], axis=-1)
    scale = np.max(np.abs(q), axis=-1)  # divided out first, so |q| of 1e308 cannot overflow
    bad = ~np.all(np.isfinite(q), axis=-1) | (scale < 1e-9)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{where}: {name(k) if name else f'row {k}'} has a zero or non-finite quaternion "
                         f"{q[k].tolist()}")
    q = q / scale[:, None]
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def log_files(path: str | Path) -> tuple[Path, Path, Path]:
    """(annotations, ego poses, map json) of a sensor-log folder."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such sensor-log folder")
    annotations, poses = path / "annotations.feather", path / "city_SE3_egovehicle.feather"
    for f in (annotations, poses):
        if not f.is_file():
            raise ValueError(f"{path}: missing {f.name}")
    maps = sorted((path / "map").glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise ValueError(f"{path}: expected one map/log_map_archive_*.json, found {len(maps)}")
    return annotations, poses, maps[0]


def _read_feather(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The columns of a feather file, validated (`tables.read_table`) and type-checked."""
    table = read_table(path, "feather", columns)
    require_columns(table.column_names, columns, path, "expected")
    check_types(table.schema, {c: COLUMN_TYPES[c] for c in columns}, path)
    return {c: column(table, c, path) for c in columns}


def sweep_steps(timestamps_ns: np.ndarray, where: str = "log") -> np.ndarray:
    """Step index of each sweep timestamp (sorted, unique) on the 10 Hz grid from the first."""
    t = np.asarray(timestamps_ns, dtype=np.int64)
    check_grid(1, (float(t[-1]) - float(t[0])) / STEP_NS, where, unit="sweep timestamp")  # before t - t[0] can wrap
    offset = t - t[0]
    steps = np.rint(offset / STEP_NS).astype(np.int64)
    off_grid = np.abs(offset - steps * STEP_NS)
    if np.any(off_grid > MAX_GRID_OFFSET_NS):
        k = int(np.argmax(off_grid))
        raise ValueError(f"{where}: sweep at {t[k]} ns is {off_grid[k] / 1e6:.1f} ms off the 10 Hz grid "
                         f"(at most {MAX_GRID_OFFSET_NS / 1e6:.0f} ms)")
    if len(np.unique(steps)) != len(steps):
        k = int(np.flatnonzero(np.diff(steps) == 0)[0])
        raise ValueError(f"{where}: sweeps at {t[k]} and {t[k + 1]} ns fall on the same 10 Hz step")
    return steps


def load_sensor_log(path: str | Path, *, lane_types: tuple[str, ...] | None = None, on_bad_lane: str = "error",
                    allow_empty_map: bool = False, include_ego: bool = True) -> Scene:
    """An Argoverse 2 sensor log (folder) as a `Scene` of city-frame tracks at 10 Hz."""
    path = Path(path)
    ann_path, pose_path, map_path = log_files(path)
    ann = _read_feather(ann_path, ANNOTATION_COLUMNS)
    pose = _read_feather(pose_path, POSE_COLUMNS)
    if len(ann["timestamp_ns"]) == 0:
        raise ValueError(f"{ann_path}: no annotations")
    if len(pose["timestamp_ns"]) == 0:
        raise ValueError(f"{pose_path}: no ego poses (the table is empty)")

    ann_t = exact_integers(f"{ann_path}: column 'timestamp_ns'", ann["timestamp_ns"])  # int64 nanoseconds
    pose_t = exact_integers(f"{pose_path}: column 'timestamp_ns'", pose["timestamp_ns"])
    sweeps = np.unique(ann_t)  # sorted
    check_rate(sweeps, STEP_NS, ann_path, "timestamp_ns", MAX_GRID_OFFSET_NS, "ns")
    steps = sweep_steps(sweeps, str(ann_path))
    order = np.argsort(pose_t, kind="stable")
    pose_t = pose_t[order]
    at = np.clip(np.searchsorted(pose_t, sweeps), 0, len(pose_t) - 1)
    missing = pose_t[at] != sweeps
    if np.any(missing):
        raise ValueError(f"{pose_path}: no ego pose at sweep timestamp {int(sweeps[np.flatnonzero(missing)[0]])} ns "
                         f"({int(missing.sum())} sweeps without a pose)")
    pose_rows = order[at]
    r_ego = quaternion_matrices(*(pose[c][pose_rows] for c in ("qw", "qx", "qy", "qz")), where=str(pose_path),
                                name=lambda k: f"the pose at sweep {int(sweeps[k])} ns (row {int(pose_rows[k])})")
    t_ego = np.stack([pose[c][pose_rows] for c in ("tx_m", "ty_m", "tz_m")], axis=-1).astype(np.float64)
    if not np.all(np.isfinite(t_ego)):
        raise ValueError(f"{pose_path}: a non-finite ego position (tx_m, ty_m, tz_m)")
    check_coordinates(t_ego, f"{pose_path}: tx_m, ty_m, tz_m (sweep, column)")

    category = ann["category"].astype(str)
    keep = category != "EGO_VEHICLE"
    file_row = np.flatnonzero(keep)  # kept row -> row of the file, for messages

    def cuboid(k: int) -> str:
        r = int(file_row[k])
        return f"row {r} (track {ann['track_uuid'][r]}, {int(ann_t[r])} ns)"

    sweep_of_row = np.searchsorted(sweeps, ann_t[keep])
    r_obj = quaternion_matrices(*(ann[c][keep] for c in ("qw", "qx", "qy", "qz")), where=str(ann_path), name=cuboid)
    t_obj = np.stack([ann[c][keep] for c in ("tx_m", "ty_m", "tz_m")], axis=-1).astype(np.float64)
    if not np.all(np.isfinite(t_obj)):
        raise ValueError(f"{ann_path}: {cuboid(int(np.flatnonzero(~np.all(np.isfinite(t_obj), axis=1))[0]))} has a "
                         f"non-finite cuboid centre")
    check_coordinates(t_obj, f"{ann_path}: tx_m, ty_m, tz_m (row, column)")
    r_city = np.einsum("kij,kjl->kil", r_ego[sweep_of_row], r_obj)
    t_city = np.einsum("kij,kj->ki", r_ego[sweep_of_row], t_obj) + t_ego[sweep_of_row]
    yaw = np.arctan2(r_city[:, 1, 0], r_city[:, 0, 0])

    uuid = ann["track_uuid"].astype(str)[keep]
    ids, track, first = first_appearance(uuid)
    check_one_type_per_track(track, category[keep], ids, ann_path, "category")
    raw_types = category[keep][first].tolist()
    num_steps = int(steps[-1]) + 1
    check_grid(len(ids) + 1, float(num_steps - 1), ann_path, unit="sweep timestamp")
    step_of_row = steps[sweep_of_row]
    check_one_row_per_step(track, step_of_row, num_steps, ids, ann_path, rows="cuboids")
    a = len(ids) + (1 if include_ego else 0)
    states = np.zeros((a, num_steps, 5))
    present = np.zeros((a, num_steps), dtype=bool)
    states[track, step_of_row, 0:2] = t_city[:, :2]
    states[track, step_of_row, 4] = yaw
    present[track, step_of_row] = True
    if include_ego:
        states[-1, steps, 0:2] = t_ego[:, :2]
        states[-1, steps, 4] = np.arctan2(r_ego[:, 1, 0], r_ego[:, 0, 0])
        present[-1, steps] = True
        ids.append(EGO_ID)
        raw_types.append("EGO_VEHICLE")
    times = np.arange(num_steps) * (STEP_NS / 1e9)
    times[steps] = (sweeps - sweeps[0]) / 1e9  # true sweep times where there is a sweep
    states[..., 2:4] = velocities_from_positions(states[..., 0:2], present, times)
    types = [CATEGORY_TYPES.get(c, "unknown") for c in raw_types]

    lane_set = load_av2_map(map_path, centerline_source="boundaries", lane_types=lane_types,
                            on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)
    match = re.search(r"____([A-Z]{3})_city", map_path.name)
    notes = [f"{len(steps)} sweeps on {num_steps} steps"]
    if int((~keep).sum()):
        notes.append(f"dropped {int((~keep).sum())} EGO_VEHICLE rows (the ego track comes from the poses)")
    return Scene(scene_id=path.name, source="sensor_log",
                 tracks=Tracks(ids=tuple(ids), types=tuple(types), states=states, present=present,
                               raw_types=tuple(raw_types)),
                 lane_map=lane_set, focal_id=None, default_current_step=None,
                 city=match.group(1) if match else "", path=str(path),
                 heading_source="cuboid yaw composed with the ego pose",
                 velocity_source="finite differences of city positions over sweep times", notes=notes)


def is_log_folder(folder: Path) -> bool:
    return (folder / "annotations.feather").is_file()


def _load_item(item, config, *, allow_empty_map: bool, on_bad_lane: str, **_other_readers_options) -> Scene:
    return load_sensor_log(item.path, on_bad_lane=on_bad_lane, allow_empty_map=allow_empty_map)


# a log's map/ folder holds its map archive, never an item
READER = Reader(kind="sensor_log", description="an Argoverse 2 sensor log: a folder holding annotations.feather",
                load=_load_item, folder_item=is_log_folder, skip_folders=("map",))


__all__ = ["ANNOTATION_COLUMNS", "CATEGORY_TYPES", "EGO_ID", "POSE_COLUMNS", "READER", "is_log_folder",
           "load_sensor_log", "log_files", "quaternion_matrices", "sweep_steps"]

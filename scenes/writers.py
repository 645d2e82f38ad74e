"""Write a `Scene` in the on-disk formats the loaders read (Argoverse 2 scenario, Argoverse 2
sensor log, Argoverse 1 CSV).

These exist so every loader can be tested, and demonstrated, on a machine without the real
data: a synthetic scene written out and loaded back must give the same tracks and lanes. They
write only the columns the formats define and the loaders need (plus a few optional ones),
each file atomically (`mmtp.spec.files`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mmtp.spec.files import atomic_path, write_text

from .lanes import as_polyline
from .scene import Scene

SENSOR_CATEGORIES = {"vehicle": "REGULAR_VEHICLE", "bus": "BUS", "pedestrian": "PEDESTRIAN",
                     "cyclist": "BICYCLIST", "motorcyclist": "MOTORCYCLIST"}
LANE_HALF_WIDTH = 1.75


def _points(p: np.ndarray, z: float = 0.0) -> list[dict]:
    return [{"x": float(x), "y": float(y), "z": z} for x, y in p]


def _boundaries(centerline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = as_polyline(centerline)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0]], axis=-1)
    return c + LANE_HALF_WIDTH * n, c - LANE_HALF_WIDTH * n


def map_json(scene: Scene, *, with_centerlines: bool = True) -> dict:
    """The scene's lanes as an Argoverse 2 map archive (boundaries at +-1.75 m)."""
    segments = {}
    for k, lane in enumerate(scene.lane_map.lanes()):
        left, right = _boundaries(lane.centerline)
        seg = {"id": k + 1, "is_intersection": bool(lane.is_intersection == 1),
               "lane_type": lane.lane_type or "VEHICLE", "left_lane_boundary": _points(left),
               "right_lane_boundary": _points(right), "left_lane_mark_type": "NONE",
               "right_lane_mark_type": "NONE", "predecessors": [], "successors": [],
               "left_neighbor_id": None, "right_neighbor_id": None}
        if with_centerlines:
            seg["centerline"] = _points(as_polyline(lane.centerline))
        segments[str(k + 1)] = seg
    return {"drivable_areas": {}, "lane_segments": segments, "pedestrian_crossings": {}}


def write_av2_scenario(scene: Scene, folder: str | Path, *, scenario_id: str | None = None,
                       observed_steps: int | None = None) -> Path:
    """`folder/scenario_<id>.parquet` + `folder/log_map_archive_<id>.json`. Returns the folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sid = scenario_id or scene.scene_id
    tr = scene.tracks
    observed_steps = (scene.default_current_step + 1 if observed_steps is None and scene.default_current_step is not None
                      else observed_steps if observed_steps is not None else tr.num_steps)
    a, t = np.nonzero(tr.present)
    st = tr.states[a, t]
    focal = scene.focal_id or tr.ids[0]
    category = np.where(np.array(tr.ids)[a] == focal, 3, 2)
    table = pa.table({
        "observed": t < observed_steps, "track_id": np.array(tr.ids)[a], "object_type": np.array(tr.types)[a],
        "object_category": category.astype(np.int64), "timestep": t.astype(np.int64),
        "position_x": st[:, 0], "position_y": st[:, 1], "heading": st[:, 4], "velocity_x": st[:, 2],
        "velocity_y": st[:, 3], "scenario_id": np.full(len(a), sid), "focal_track_id": np.full(len(a), focal),
        "city": np.full(len(a), scene.city or "synthetic"),
    })
    with atomic_path(folder / f"scenario_{sid}.parquet", what="scenario") as tmp:
        pq.write_table(table, tmp)
    write_text(folder / f"log_map_archive_{sid}.json", json.dumps(map_json(scene)), what="map archive")
    return folder


def _yaw_quaternion(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)


def write_sensor_log(scene: Scene, folder: str | Path, *, ego_id: str | None = None, jitter_ns: int = 2_000_000,
                     seed: int = 0) -> Path:
    """A sensor-log folder from a scene: `ego_id` (default the focal track) becomes the ego
    vehicle, every other track's states become cuboids in the ego frame of each sweep; the
    map keeps boundaries only. Sweep times get up to `jitter_ns` of jitter off the 10 Hz grid."""
    import pyarrow as pa
    import pyarrow.feather as feather

    folder = Path(folder)
    (folder / "map").mkdir(parents=True, exist_ok=True)
    tr = scene.tracks
    ego = tr.index(ego_id or scene.focal_id or tr.ids[0])
    if not tr.present[ego].all():
        raise ValueError("write_sensor_log: the ego track must be observed at every step")
    rng = np.random.default_rng(seed)
    t0 = 315_970_000_000_000_000
    sweeps = t0 + np.arange(tr.num_steps) * 100_000_000 + rng.integers(-jitter_ns, jitter_ns + 1, tr.num_steps)
    sweeps[0] = t0
    ego_xy, ego_yaw = tr.states[ego, :, 0:2], tr.states[ego, :, 4]
    # denser ego poses: the sweeps plus a midpoint between each pair (linear, for realism)
    mid_t = (sweeps[:-1] + sweeps[1:]) // 2
    pose_t = np.concatenate([sweeps, mid_t])
    pose_xy = np.concatenate([ego_xy, 0.5 * (ego_xy[:-1] + ego_xy[1:])])
    pose_yaw = np.concatenate([ego_yaw, ego_yaw[:-1]])
    order = np.argsort(pose_t)
    qw, qx, qy, qz = _yaw_quaternion(pose_yaw[order])
    with atomic_path(folder / "city_SE3_egovehicle.feather", what="ego poses") as tmp:
        feather.write_feather(pa.table({
            "timestamp_ns": pose_t[order].astype(np.int64), "qw": qw, "qx": qx, "qy": qy, "qz": qz,
            "tx_m": pose_xy[order, 0], "ty_m": pose_xy[order, 1], "tz_m": np.zeros(len(order)),
        }), tmp)
    rows = {k: [] for k in ("timestamp_ns", "track_uuid", "category", "yaw", "tx_m", "ty_m")}
    for i in range(tr.num_tracks):
        if i == ego:
            continue
        steps = np.flatnonzero(tr.present[i])
        d = tr.states[i, steps, 0:2] - ego_xy[steps]
        c, s = np.cos(ego_yaw[steps]), np.sin(ego_yaw[steps])
        rows["timestamp_ns"].append(sweeps[steps])
        rows["track_uuid"].append(np.full(len(steps), f"uuid-{tr.ids[i]}"))
        rows["category"].append(np.full(len(steps), SENSOR_CATEGORIES.get(tr.types[i], "REGULAR_VEHICLE")))
        rows["yaw"].append(tr.states[i, steps, 4] - ego_yaw[steps])
        rows["tx_m"].append(c * d[:, 0] + s * d[:, 1])
        rows["ty_m"].append(-s * d[:, 0] + c * d[:, 1])
    cols = {k: np.concatenate(v) for k, v in rows.items()}
    qw, qx, qy, qz = _yaw_quaternion(cols.pop("yaw"))
    n = len(qw)
    with atomic_path(folder / "annotations.feather", what="annotations") as tmp:
        feather.write_feather(pa.table({
            "timestamp_ns": cols["timestamp_ns"].astype(np.int64), "track_uuid": cols["track_uuid"],
            "category": cols["category"], "length_m": np.full(n, 4.5), "width_m": np.full(n, 1.8),
            "height_m": np.full(n, 1.5), "qw": qw, "qx": qx, "qy": qy, "qz": qz, "tx_m": cols["tx_m"],
            "ty_m": cols["ty_m"], "tz_m": np.zeros(n), "num_interior_pts": np.full(n, 100, dtype=np.int64),
        }), tmp)
    write_text(folder / "map" / f"log_map_archive_{folder.name}____SYN_city_0.json",
               json.dumps(map_json(scene, with_centerlines=False)), what="map archive")
    return folder


def write_argoverse1_csv(scene: Scene, path: str | Path, *, agent_id: str | None = None,
                         av_id: str | None = None, city: str = "PIT") -> Path:
    """An Argoverse 1 CSV: `agent_id` (default the focal track) is the AGENT, `av_id` the AV."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tr = scene.tracks
    agent = agent_id or scene.focal_id or tr.ids[0]
    t0 = 315_968_000.0
    lines = ["TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"]
    for t in range(tr.num_steps):
        for i in np.flatnonzero(tr.present[:, t]):
            kind = "AGENT" if tr.ids[i] == agent else "AV" if tr.ids[i] == av_id else "OTHERS"
            x, y = (float(v) for v in tr.states[i, t, 0:2])
            lines.append(f"{t0 + 0.1 * t:.6f},{tr.ids[i]},{kind},{x!r},{y!r},{city}")
    write_text(path, "\n".join(lines) + "\n", what="Argoverse 1 CSV")
    return path


__all__ = ["map_json", "write_argoverse1_csv", "write_av2_scenario", "write_sensor_log"]

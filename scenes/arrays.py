"""A scene from NumPy arrays: the minimal scene a program builds to ask the model about now.

    from mmtp.scenes import scene_from_arrays
    scene = scene_from_arrays(positions, lanes=[centreline, ...])

where `positions` is (A, T, 2), the x, y of A tracks over T steps at 10 Hz in one metric
frame of your choice (a city frame, a local map frame), NaN where a track was not observed,
and each lane is a (P, 2) centreline polyline in the direction of travel. Every other field is
optional:

    present          (A, T) bool     observed steps (default: where `positions` is finite)
    velocities       (A, T, 2) m/s   default: finite differences over the steps
                                     (`kinematics.velocities_from_positions`)
    headings         (A, T) rad      default: the direction of motion
                                     (`kinematics.headings_from_displacement`); steps before
                                     the first trusted displacement take the nearest lane's
                                     direction (0 without lanes), as the Argoverse 1 loader does
    ids              (A,) str        default "0", "1", ...
    types            str or (A,)     object types (`scene.OBJECT_TYPES`), default "vehicle"
    lane_ids         (M,) str        default "0", "1", ...
    lane_attributes  (M, 3) int      turn direction (0 none, 1 left, 2 right), in intersection
                                     (0/1), traffic control (0/1), -1 unknown; default: the turn
                                     from the centreline's geometry (`lanes.turn_direction`), the
                                     other two unknown
    focal_id         str             the default target
    current_step     int             the present, the default step to predict from (default T - 1)
    scene_id, city   str
    step_seconds     float           0.1 (the model's 10 Hz; differences and the grid assume it)

A scene whose present is its last step has no future (`Scene.has_future` False): its samples
carry none. Each argument is checked by name before anything is built: a wrong shape or
dtype, a non-finite value at an observed step, an unknown type, a duplicate id, a lane of
fewer than two distinct points or with an attribute out of range is a ValueError naming the
argument, and the track or lane, and what was expected.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .kinematics import headings_from_displacement, velocities_from_positions
from .lanes import turn_direction
from .map_protocol import ATTRIBUTE_RANGES, Lane, LaneSet
from .scene import OBJECT_TYPES, Scene, Tracks


def _real(name: str, value, shape: tuple) -> np.ndarray:
    """`value` as a float64 array of `shape` (None: any size on that axis)."""
    a = np.asarray(value)
    if a.dtype.kind not in "fiu" or a.dtype == np.bool_:
        raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    want = "(" + ", ".join("?" if n is None else str(n) for n in shape) + ")"
    if a.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, a.shape)):
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a.astype(np.float64)


def _names(name: str, value, count: int, default_prefix: str = "") -> tuple[str, ...]:
    if value is None:
        return tuple(f"{default_prefix}{k}" for k in range(count))
    names = tuple(str(v) for v in (value if not isinstance(value, str) else [value]))
    if len(names) != count:
        raise ValueError(f"{name}: expected {count} ids, got {len(names)}")
    dup = sorted({v for v in names if names.count(v) > 1})
    if dup:
        raise ValueError(f"{name}: duplicate ids {dup[:5]}")
    return names


def _first_bad(mask: np.ndarray, ids: tuple[str, ...]) -> str:
    a, t = np.argwhere(mask)[0]
    return f"track {ids[a]!r} at step {t}"


def _tracks(positions, present, velocities, headings, ids, types, step_seconds, lane_set) -> Tracks:
    xy = _real("positions", positions, (None, None, 2))  # (A, T, 2)
    a, t = xy.shape[:2]
    if a < 1 or t < 1:
        raise ValueError(f"positions: expected at least one track and one step, got shape {xy.shape}")
    ids = _names("ids", ids, a)
    finite = np.isfinite(xy)
    if present is None:
        half = finite[..., 0] != finite[..., 1]
        if np.any(half):
            raise ValueError(f"positions: {_first_bad(half, ids)} has one coordinate finite and the other not "
                             f"(NaN in both marks a step where the track was not observed)")
        present = finite.all(axis=-1)
    else:
        present = np.asarray(present)
        if present.dtype != np.bool_:
            raise ValueError(f"present: expected a bool array, got dtype {present.dtype}")
        if present.shape != (a, t):
            raise ValueError(f"present: expected shape ({a}, {t}) (that of positions), got {present.shape}")
        bad = present & ~finite.all(axis=-1)
        if np.any(bad):
            raise ValueError(f"positions: {_first_bad(bad, ids)} is marked present but not finite")
    if not np.any(present):
        raise ValueError("positions: no track is observed at any step")
    xy = np.where(present[..., None], xy, 0.0)
    if not (isinstance(step_seconds, (int, float)) and np.isfinite(step_seconds) and step_seconds > 0):
        raise ValueError(f"step_seconds: expected a positive number of seconds, got {step_seconds!r}")
    if velocities is None:
        v = velocities_from_positions(xy, present, step_seconds=float(step_seconds))  # (A, T, 2)
    else:
        v = _real("velocities", velocities, (a, t, 2))
        bad = present & ~np.isfinite(v).all(axis=-1)
        if np.any(bad):
            raise ValueError(f"velocities: {_first_bad(bad, ids)} is not finite")
    if headings is None:
        h = headings_from_displacement(xy, present)  # (A, T), NaN before a trusted displacement
        for i, k in np.argwhere(present & np.isnan(h)):
            direction = lane_set.direction_at(xy[i, k])
            h[i, k] = 0.0 if direction is None else direction
    else:
        h = _real("headings", headings, (a, t))
        bad = present & ~np.isfinite(h)
        if np.any(bad):
            raise ValueError(f"headings: {_first_bad(bad, ids)} is not finite")
    if isinstance(types, str):
        types = (types,) * a
    types = tuple(str(k) for k in types)
    if len(types) != a:
        raise ValueError(f"types: expected one type per track ({a}), got {len(types)}")
    unknown = sorted(set(types) - set(OBJECT_TYPES))
    if unknown:
        raise ValueError(f"types: unknown object types {unknown}; expected some of {OBJECT_TYPES}")
    states = np.concatenate([xy, np.where(present[..., None], v, 0.0), np.where(present, h, 0.0)[..., None]], axis=-1)
    return Tracks(ids=ids, types=types, states=states, present=present)


def _turn(centreline: np.ndarray) -> int:
    try:
        return turn_direction(centreline)
    except ValueError:  # too short to tell
        return -1


def _lane_set(lanes, lane_ids, lane_attributes) -> LaneSet:
    if isinstance(lanes, Mapping):
        if lane_ids is not None:
            raise ValueError("lane_ids: give lanes as a sequence of polylines when naming them with lane_ids "
                             "(a mapping's keys are already their ids)")
        lane_ids, lanes = list(lanes.keys()), list(lanes.values())
    elif isinstance(lanes, np.ndarray) and lanes.ndim == 3:
        lanes = list(lanes)  # (M, P, 2): M lanes of P points each
    elif not isinstance(lanes, Sequence):
        raise ValueError(f"lanes: expected a sequence of (P, 2) centrelines (or a mapping id -> centreline), got "
                         f"{type(lanes).__name__}")
    ids = _names("lane_ids", lane_ids, len(lanes))
    polylines = []
    for k, lane in enumerate(lanes):
        p = _real(f"lanes[{k}] (lane {ids[k]!r})", lane, (None, 2))
        if len(p) < 2 or not np.all(np.isfinite(p)) or not np.any(np.hypot(*np.diff(p, axis=0).T) > 0):
            raise ValueError(f"lanes[{k}] (lane {ids[k]!r}): expected a finite centreline of at least two distinct "
                             f"points, got {len(p)} points")
        polylines.append(p)
    if lane_attributes is None:
        attributes = np.array([[_turn(p), -1, -1] for p in polylines], dtype=np.int64).reshape(-1, 3)
    else:
        raw = np.asarray(lane_attributes)
        if raw.dtype.kind not in "iu" or raw.shape != (len(polylines), 3):
            raise ValueError(f"lane_attributes: expected an int array of shape ({len(polylines)}, 3) (turn direction, "
                             f"in intersection, traffic control), got {raw.dtype} of shape {raw.shape}")
        attributes = raw.astype(np.int64)
        for column, (attr, (lo, hi)) in enumerate(ATTRIBUTE_RANGES.items()):
            bad = np.flatnonzero((attributes[:, column] < lo) | (attributes[:, column] > hi))
            if len(bad):
                raise ValueError(f"lane_attributes[{bad[0]}, {column}] (lane {ids[bad[0]]!r} {attr}) = "
                                 f"{attributes[bad[0], column]}; expected an int in [{lo}, {hi}] (-1 = unknown)")
    return LaneSet([Lane(id=i, centerline=p, turn_direction=int(a[0]), is_intersection=int(a[1]),
                         has_traffic_control=int(a[2])) for i, p, a in zip(ids, polylines, attributes)],
                   name="lanes", allow_empty=True)


def scene_from_arrays(positions, *, lanes=(), present=None, velocities=None, headings=None, ids=None,
                      types="vehicle", lane_ids=None, lane_attributes=None, focal_id: str | None = None,
                      current_step: int | None = None, scene_id: str = "scene", city: str = "",
                      step_seconds: float = 0.1) -> Scene:
    """A `Scene` from NumPy arrays (the module docstring lists the arguments and their defaults)."""
    lane_set = _lane_set(lanes, lane_ids, lane_attributes)
    tracks = _tracks(positions, present, velocities, headings, ids, types, step_seconds, lane_set)
    if current_step is None:
        current_step = tracks.num_steps - 1
    if isinstance(current_step, bool) or not isinstance(current_step, (int, np.integer)) \
            or not 0 <= current_step < tracks.num_steps:
        raise ValueError(f"current_step: expected an int in 0 .. {tracks.num_steps - 1}, got {current_step!r}")
    if focal_id is not None and str(focal_id) not in tracks.ids:
        raise ValueError(f"focal_id: {focal_id!r} is not among the ids {list(tracks.ids[:5])}"
                         f"{' ...' if tracks.num_tracks > 5 else ''}")
    return Scene(scene_id=str(scene_id), source="arrays", tracks=tracks, lane_map=lane_set, focal_id=focal_id,
                 default_current_step=int(current_step), city=str(city), step_seconds=float(step_seconds),
                 heading_source="given" if headings is not None else "displacement, else the nearest lane",
                 velocity_source="given" if velocities is not None else "finite differences")


__all__ = ["scene_from_arrays"]

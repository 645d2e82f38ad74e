"""Synthetic scenes: a seeded junction, lanes, and agents that follow them. The embedded default.

`generate_scene(seed)` builds, deterministically from the seed:

- roads: a 3- or 4-arm junction, arms at roughly right angles (each jittered by up to 12 deg),
  each arm straight or gently curved (curvature up to 1/80 m^-1), 1 or 2 lanes per direction,
  3.5 m wide, right-hand traffic, cut into lane segments of about 15 m (so there are more
  lanes than the 40 kept and the nearest-lane choice matters).
- turning and branching lanes: inside the junction every incoming lane connects to the other
  arms with cubic Bezier connectors, straight (lane j to lane j), left (from the innermost
  lane) and right (from the outermost lane); a one-lane approach branches three ways.
- attributes known by construction: turn direction from the connector's angle (left/right
  beyond 35 deg, as `lanes.turn_direction` decides, which the tests check), in intersection for
  connectors, traffic control for connectors and the last segment of each approach in a
  signalised junction (half of the scenes).
- agents: vehicles drive routes approach -> connector -> exit at 3 to 14 m/s, with an
  acceleration redrawn every second in [-1.5, 1.0] m/s^2, speed kept in [0, 16] m/s, some
  braking to a stop, a small smooth lateral wander (<= 0.3 m); heading = the route's tangent,
  velocity = speed along it. Some appear late, leave at the end of their route, or vanish for
  a few steps (occlusion gaps). Parked vehicles stand at the kerb with a few centimetres of
  position noise; pedestrians walk straight at 0.8 to 1.6 m/s.
- the whole scene is placed at a random city pose (rotation, offset up to 3 km), so nothing
  relies on the city frame being the junction's.

`synthetic_samples(config, n, seed)` / `synthetic_batch(config, n, seed)` turn generated scenes
into encoded samples through the same encoder as the real data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mmtp.spec import Config

from .encoding import EncodingOptions, Sample, SceneEncoder, stack_samples
from .frame import rotation, wrap_angle
from .lanes import TURN_THRESHOLD_DEG
from .map_protocol import Lane, LaneSet
from .reader import Reader
from .scene import Scene, Tracks

DT = 0.1
MAX_EMPTY_SCENES = 100


@dataclass(frozen=True)
class SyntheticSpec:
    num_vehicles: tuple[int, int] = (6, 14)
    num_parked: tuple[int, int] = (0, 3)
    num_pedestrians: tuple[int, int] = (0, 4)
    lane_width: float = 3.5
    segment_length: float = 15.0
    junction_radius: float = 12.0
    max_speed: float = 16.0
    max_curvature: float = 1.0 / 80.0


def _arc(start: np.ndarray, heading: float, curvature: float, length: float, spacing: float = 1.0) -> np.ndarray:
    """Points of a circular arc (or a line) from `start` at `heading`. -> (P, 2), P >= 2"""
    n = max(2, int(math.ceil(length / spacing)) + 1)
    s = np.linspace(0.0, length, n)
    if abs(curvature) < 1e-9:
        return start + s[:, None] * np.array([math.cos(heading), math.sin(heading)])
    phi = heading + curvature * s
    x = start[0] + (np.sin(phi) - math.sin(heading)) / curvature
    y = start[1] - (np.cos(phi) - math.cos(heading)) / curvature
    return np.stack([x, y], axis=-1)


def _offset(polyline: np.ndarray, distance: float) -> np.ndarray:
    """The polyline moved `distance` to its left (negative: right), along vertex normals."""
    t = np.gradient(polyline, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return polyline + distance * np.stack([-t[:, 1], t[:, 0]], axis=-1)


def _bezier(p0, h0, p3, h3, spacing: float = 1.0) -> np.ndarray:
    d = 0.4 * float(np.linalg.norm(p3 - p0))
    p1 = p0 + d * np.array([math.cos(h0), math.sin(h0)])
    p2 = p3 - d * np.array([math.cos(h3), math.sin(h3)])
    n = max(3, int(math.ceil(2 * d / 0.4 / spacing)) + 1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * p1 + 3 * (1 - u) * u ** 2 * p2 + u ** 3 * p3


def _heading_at_end(p: np.ndarray, end: int) -> float:
    d = p[-1] - p[-2] if end == -1 else p[1] - p[0]
    return math.atan2(d[1], d[0])


def _split(polyline: np.ndarray, segment_length: float) -> list[np.ndarray]:
    """Cut a 1 m-spaced polyline into pieces of about segment_length, sharing end points."""
    n_pieces = max(1, int(round((len(polyline) - 1) / segment_length)))
    cuts = np.linspace(0, len(polyline) - 1, n_pieces + 1).round().astype(int)
    return [polyline[cuts[k]: cuts[k + 1] + 1] for k in range(n_pieces)]


class _Route:
    """A dense polyline with arc length, position and heading lookups."""

    def __init__(self, points: np.ndarray) -> None:
        keep = np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6]
        self.p = points[keep]
        seg = np.diff(self.p, axis=0)
        self.s = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
        seg_h = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        self.h = np.r_[seg_h[0], 0.5 * (seg_h[1:] + seg_h[:-1]), seg_h[-1]]  # vertex tangents
        self.length = float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.interp(s, self.s, self.p[:, 0])
        y = np.interp(s, self.s, self.p[:, 1])
        return np.stack([x, y], axis=-1), np.interp(s, self.s, self.h)


def _road_network(rng: np.random.Generator, spec: SyntheticSpec, arm_length: float):
    """Lanes (local frame) and the routes through the junction."""
    num_arms = int(rng.choice([3, 4], p=[0.3, 0.7]))
    base = [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi]
    if num_arms == 3:
        base.pop(int(rng.integers(4)))
    angles = [b + math.radians(rng.uniform(-12, 12)) for b in base]
    n_lanes = int(rng.integers(1, 3))
    signalised = bool(rng.random() < 0.5)
    w, r0 = spec.lane_width, spec.junction_radius + (n_lanes - 1) * 2.0
    lanes: list[Lane] = []
    incoming, outgoing = {}, {}  # (arm, j) -> dense polyline
    for a, phi in enumerate(angles):
        kappa = 0.0 if rng.random() < 0.5 else rng.uniform(-1, 1) * spec.max_curvature
        ref = _arc(r0 * np.array([math.cos(phi), math.sin(phi)]), phi, kappa, arm_length)
        for j in range(n_lanes):
            outgoing[a, j] = _offset(ref, -(j + 0.5) * w)
            incoming[a, j] = _offset(ref, (j + 0.5) * w)[::-1].copy()
    for (a, j), poly in outgoing.items():
        for k, piece in enumerate(_split(poly, spec.segment_length)):
            lanes.append(Lane(f"out{a}.{j}.{k}", piece, 0, 0, 0, "VEHICLE"))
    for (a, j), poly in incoming.items():
        pieces = _split(poly, spec.segment_length)
        for k, piece in enumerate(pieces):
            control = int(signalised and k == len(pieces) - 1)
            lanes.append(Lane(f"in{a}.{j}.{k}", piece, 0, 0, control, "VEHICLE"))
    routes = []
    for a in range(num_arms):
        for b in range(num_arms):
            if a == b:
                continue
            h_in = _heading_at_end(incoming[a, 0], -1)
            h_out = _heading_at_end(outgoing[b, 0], 0)
            delta = math.degrees(float(wrap_angle(h_out - h_in)))
            turn = 1 if delta > TURN_THRESHOLD_DEG else 2 if delta < -TURN_THRESHOLD_DEG else 0
            if abs(delta) > 150:
                continue  # no U-turns
            pairs = ([(j, j) for j in range(n_lanes)] if turn == 0 else
                     [(0, 0)] if turn == 1 else [(n_lanes - 1, n_lanes - 1)])
            for j_in, j_out in pairs:
                p_in, p_out = incoming[a, j_in], outgoing[b, j_out]
                conn = _bezier(p_in[-1], _heading_at_end(p_in, -1), p_out[0], _heading_at_end(p_out, 0))
                lanes.append(Lane(f"conn{a}.{j_in}-{b}.{j_out}", conn, turn, 1, int(signalised), "VEHICLE"))
                routes.append(np.concatenate([p_in, conn[1:-1], p_out]))
    kerbs = [_offset(outgoing[a, n_lanes - 1], -0.5 * w - 1.0) for a in range(num_arms)]
    return lanes, routes, kerbs


def _vehicle(rng, route: _Route, num_steps: int, spec: SyntheticSpec, s0: float, full: bool):
    """One vehicle along a route: (T, 5) local states and (T,) presence."""
    v = rng.uniform(3.0, 14.0)
    stop = rng.random() < 0.2
    stop_at = rng.uniform(20.0, 60.0)
    accel = 0.0
    s = np.zeros(num_steps)
    speed = np.zeros(num_steps)
    pos = s0
    for t in range(num_steps):
        if t % 10 == 0:
            accel = rng.uniform(-1.5, 1.0)
        if stop and pos - s0 > 0.0:
            remaining = max(stop_at - (pos - s0), 0.5)
            accel = min(accel, -v * v / (2 * remaining))
        s[t], speed[t] = pos, v
        new_v = float(np.clip(v + accel * DT, 0.0, spec.max_speed))
        pos += 0.5 * (v + new_v) * DT
        v = new_v
    amplitude, period, phase = rng.uniform(0, 0.3), rng.uniform(4, 8), rng.uniform(0, 2 * math.pi)
    lateral = amplitude * np.sin(2 * math.pi * np.arange(num_steps) * DT / period + phase)
    xy, heading = route.at(s)
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
    xy = xy + lateral[:, None] * normal
    vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    present = s <= route.length
    if not full:
        if rng.random() < 0.2:
            present[: int(rng.integers(1, max(2, num_steps // 2)))] = False  # appears late
        if rng.random() < 0.15:
            g0 = int(rng.integers(0, num_steps))
            present[g0: g0 + int(rng.integers(2, 6))] = False  # occluded for a few steps
    return np.concatenate([xy, vel, heading[:, None]], axis=-1), present


def generate_scene(seed: int = 0, num_steps: int = 50, history_steps: int = 20,
                   spec: SyntheticSpec | None = None) -> Scene:
    """A synthetic junction scene with `num_steps` steps at 10 Hz; its focal track is a vehicle
    observed at every step, and its default current step is history_steps - 1."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"generate_scene: expected an integer seed >= 0, got {seed!r}")
    if num_steps < 2 or not 0 < history_steps <= num_steps:
        raise ValueError(f"generate_scene: expected num_steps >= 2 and 0 < history_steps <= num_steps, got "
                         f"{num_steps}, {history_steps}")
    spec = spec or SyntheticSpec()
    rng = np.random.default_rng(seed)
    horizon = num_steps * DT * spec.max_speed
    lanes, route_points, kerbs = _road_network(rng, spec, rng.uniform(60.0, 100.0) + 0.5 * horizon)
    routes = [_Route(p) for p in route_points]
    ids, types, states, present = [], [], [], []

    # the focal vehicle: on its route for the whole scene
    for attempt in range(100):
        route = routes[int(rng.integers(len(routes)))]
        s0 = rng.uniform(0.0, max(route.length - horizon - 1.0, 0.0))
        st, pr = _vehicle(rng, route, num_steps, spec, s0, full=True)
        if pr.all() and st[min(history_steps - 1, num_steps - 1), 2:4].any():
            break
    else:  # pragma: no cover - the route lengths make this unreachable
        raise RuntimeError("generate_scene: could not place a focal vehicle")
    ids.append("focal"), types.append("vehicle"), states.append(st), present.append(pr)

    for k in range(int(rng.integers(spec.num_vehicles[0], spec.num_vehicles[1] + 1))):
        route = routes[int(rng.integers(len(routes)))]
        st, pr = _vehicle(rng, route, num_steps, spec, rng.uniform(0.0, route.length * 0.9), full=False)
        if pr.any():
            ids.append(f"vehicle{k}"), types.append("vehicle"), states.append(st), present.append(pr)
    for k in range(int(rng.integers(spec.num_parked[0], spec.num_parked[1] + 1))):
        kerb = kerbs[int(rng.integers(len(kerbs)))]
        i = int(rng.integers(1, len(kerb) - 1))
        d = kerb[i + 1] - kerb[i - 1]
        h = math.atan2(d[1], d[0]) + rng.normal(0, 0.01)
        xy = kerb[i] + rng.normal(0, 0.03, (num_steps, 2))  # tracker noise on a parked car
        st = np.concatenate([xy, np.zeros((num_steps, 2)), np.full((num_steps, 1), h)], axis=-1)
        ids.append(f"parked{k}"), types.append("vehicle"), states.append(st), present.append(np.ones(num_steps, bool))
    for k in range(int(rng.integers(spec.num_pedestrians[0], spec.num_pedestrians[1] + 1))):
        start = rng.uniform(-25, 25, 2)
        h, v = rng.uniform(-math.pi, math.pi), rng.uniform(0.8, 1.6)
        u = np.array([math.cos(h), math.sin(h)])
        xy = start + v * DT * np.arange(num_steps)[:, None] * u
        st = np.concatenate([xy, np.tile(v * u, (num_steps, 1)), np.full((num_steps, 1), h)], axis=-1)
        ids.append(f"pedestrian{k}"), types.append("pedestrian"), states.append(st)
        present.append(np.ones(num_steps, bool))

    # place the scene at a random city pose
    psi = rng.uniform(-math.pi, math.pi)
    offset = rng.uniform(-3000, 3000, 2)
    rot = rotation(psi)
    states = np.stack(states)
    states[..., 0:2] = states[..., 0:2] @ rot.T + offset
    states[..., 2:4] = states[..., 2:4] @ rot.T
    states[..., 4] = wrap_angle(states[..., 4] + psi)
    placed = [Lane(l.id, l.centerline @ rot.T + offset, l.turn_direction, l.is_intersection,
                   l.has_traffic_control, l.lane_type) for l in lanes]
    return Scene(scene_id=f"synthetic-{seed}", source="synthetic",
                 tracks=Tracks(ids=tuple(ids), types=tuple(types), states=states, present=np.stack(present)),
                 lane_map=LaneSet(placed, name=f"synthetic-{seed} map"), focal_id="focal",
                 default_current_step=history_steps - 1, city="synthetic", path=f"synthetic:{seed}",
                 heading_source="generator (route tangent)", velocity_source="generator (speed along the route)")


def scene_seed(seed: int, k: int) -> int:
    """The generator seed of the k-th scene of a run seeded `seed` (`synthetic_samples`, and the
    `synthetic:SEED` items of `mmtp scenes encode synthetic`)."""
    return seed * 1_000_003 + k


def synthetic_samples(config: Config, n: int, seed: int = 0, options: EncodingOptions | None = None) -> list[Sample]:
    """`n` encoded samples from synthetic scenes (every eligible target at each scene's current
    step, unless `options` say otherwise). Deterministic in (config sizes, n, seed)."""
    if n < 0:
        raise ValueError(f"synthetic_samples: expected n >= 0, got {n}")
    options = options or EncodingOptions(targets="all")
    out: list[Sample] = []
    k = 0
    while len(out) < n:
        if k == MAX_EMPTY_SCENES and not out:  # options that select nothing would loop forever
            raise ValueError(f"synthetic_samples: {k} scenes gave no sample with {options}; the options select "
                             f"nothing the generator makes")
        scene = generate_scene(scene_seed(seed, k), config.history_steps + config.future_steps, config.history_steps)
        out.extend(SceneEncoder(scene, config, options).samples()[: n - len(out)])
        k += 1
    return out


def synthetic_batch(config: Config, n: int = 8, seed: int = 0, options: EncodingOptions | None = None,
                    meta: bool = False) -> dict[str, np.ndarray]:
    """A batch (leading B = n) of synthetic samples, in the model's input format."""
    return stack_samples(synthetic_samples(config, n, seed, options), meta=meta)


def is_synthetic(text: str) -> bool:
    """`synthetic` or `synthetic:SEED`: a generated scene, named by its seed (no file)."""
    return text == "synthetic" or text.startswith("synthetic:")


def parse_seed(text: str, default: int = 0) -> int:
    """The SEED of `synthetic:SEED`; `default` for a plain `synthetic`."""
    if ":" not in text:
        return default
    try:
        return int(text.split(":", 1)[1])
    except ValueError:
        raise ValueError(f"{text}: expected synthetic:SEED with an integer seed") from None


def _item_path(text: str) -> str:
    return "synthetic:0" if text == "synthetic" else text


def _seed_name(path: str) -> str:
    """The text after `synthetic:` as it is written (`007` stays `007`: it names the cache file)."""
    return _item_path(path).partition(":")[2]


def _load_item(item, config: Config, **_other_readers_options) -> Scene:
    """The generated scene, sized for `config` (T_h + T_f steps, the present at T_h - 1)."""
    seed = parse_seed(item.path)
    try:
        return generate_scene(seed, config.history_steps + config.future_steps, config.history_steps)
    except ValueError as exc:
        raise ValueError(f"{item.path}: {exc}") from None


READER = Reader(kind="synthetic", description="a generated junction scene: synthetic or synthetic:SEED, no data needed",
                load=_load_item, text_item=is_synthetic, item_path=_item_path, name=_seed_name)


__all__ = ["READER", "SyntheticSpec", "generate_scene", "is_synthetic", "parse_seed", "scene_seed", "synthetic_batch",
           "synthetic_samples"]

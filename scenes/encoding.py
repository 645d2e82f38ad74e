"""The paper's input encoding, written once: a scene + a target + a current step -> one sample.

Every source (Argoverse 2 scenarios and sensor logs, Argoverse 1, synthetic) goes through
`SceneEncoder`; nothing else builds model inputs. Sizes come from the model's `Config`
(history_steps T_h, future_steps T_f, max_neighbours, neighbour_radius, num_lanes L,
waypoints_per_lane W); what to sample comes from `EncodingOptions`.

For target i at current step c, with frame F = (origin p_i(c), heading h_i(c)) (`frame.py`):

    history window  steps c - T_h + 1 .. c (inclusive); steps before 0 or where an agent was
                    not observed are all-zero rows (the paper's zero padding; no per-step mask)
    agents          (N, T_h, 5), N = 1 + max_neighbours: slot 0 the target, then neighbours
                    nearest first; each row F(x, y), F(v_x, v_y), F(heading)
    neighbours      tracks observed at step c, of a neighbour type, other than the target, at
                    distance <= neighbour_radius from the target at step c; the nearest
                    max_neighbours, ties by track order; padding slots zero and masked
    lanes           (L, W, 3): the L lanes nearest the target's position at step c (distance to
                    the full centreline polyline, `lanes.py`), nearest first, ties by map order;
                    each resampled to W waypoints, (F(x, y), F(direction)); padding zero
    lane_attributes (L, 3) int: turn direction, in intersection, traffic control; -1 unknown,
                    and -1 in padding slots (as `validate_batch` writes them)
    future          (T_f, 2): F(x, y) of the target at steps c + 1 .. c + T_f, all observed;
                    None in a sample without a future (`future="none"`)

A target is eligible at step c when its type is a target type, it is observed at c (and at
every step of the history window if `target_history="full"`, the default, as the paper's
and Argoverse's targets are), and, when samples carry a future, it is observed at every
future step c + 1 .. c + T_f.

Samples without a future are what a model is asked about where nobody knows the answer yet:
a test split (Argoverse 2: 50 observed steps; Argoverse 1: 20), a log cut at its present, a
scene a program builds now. `EncodingOptions.future="auto"` (the default) makes them for a
scene that has no future (`Scene.has_future`: a test split's scenes) and requires the future
everywhere else; "none" makes them from any scene (the recorded future is then ignored).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmtp.spec import INPUT_KEYS, SAMPLE_KEYS, WINDOWS, Config
from mmtp.spec.flags import COUNT

from .frame import Frame
from .scene import DYNAMIC_TYPES, OBJECT_TYPES, Scene

TARGET_MODES = ("default", "focal", "scored", "all")
STEP_MODES = ("default", "present", "all")
HISTORY_MODES = ("full", "current")
FUTURE_MODES = ("auto", "required", "none")


def windows_config(name: str = "paper", base: Config | None = None) -> Config:
    """The model Config with the named windows of the contract's `WINDOWS` ("paper" 2 s / 3 s, "av2" 5 s / 6 s)."""
    return (base or Config()).with_windows(name)


@dataclass(frozen=True)
class EncodingOptions:
    """What to sample from a scene (sizes come from the model Config).

    targets       "default": the focal track when the source has one, else every eligible
                  track; "focal"; "scored": the focal track and the source's scored tracks
                  (`Scene.scored_ids`: the Argoverse 2 multi-agent challenge's targets), focal
                  first; "all" (every eligible track)
    steps         "default": the source's own current step when it has one (Argoverse 2: 49,
                  Argoverse 1: 19), else the last step of a scene without a future, else every
                  eligible step; "present": the source's own current step, else the scene's
                  last step (the present of a test split or of a log cut there); "all"
    future        "auto": samples carry the ground-truth future unless the scene has none
                  (`Scene.has_future` False: a test split); "required": they must (a scene
                  without one is a ValueError); "none": no sample carries one, and no target
                  needs one (for prediction where the future is unknown)
    step_stride   with every eligible step: keep steps c with (c - T_h + 1) % step_stride == 0
    target_types / neighbour_types   canonical object types (scene.OBJECT_TYPES)
    target_history "full": the target is observed over its whole history window; "current":
                  only at the current step (earlier steps may be zero padding)
    max_samples_per_scene  keep at most this many, evenly spaced over the selection (None: all)
    """

    targets: str = "default"
    steps: str = "default"
    step_stride: int = 1
    target_types: tuple[str, ...] = DYNAMIC_TYPES
    neighbour_types: tuple[str, ...] = DYNAMIC_TYPES
    target_history: str = "full"
    max_samples_per_scene: int | None = None
    future: str = "auto"

    def __post_init__(self) -> None:
        for name, allowed in (("targets", TARGET_MODES), ("steps", STEP_MODES),
                              ("target_history", HISTORY_MODES), ("future", FUTURE_MODES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"EncodingOptions.{name}: expected one of {allowed}, got {getattr(self, name)!r}")
        COUNT.check(self.step_stride, "EncodingOptions.step_stride")  # the domain --stride declares
        for name in ("target_types", "neighbour_types"):
            value = tuple(getattr(self, name))
            unknown = sorted(set(value) - set(OBJECT_TYPES))
            if unknown:
                raise ValueError(f"EncodingOptions.{name}: unknown types {unknown}; expected some of {OBJECT_TYPES}")
            object.__setattr__(self, name, value)
        COUNT.check(self.max_samples_per_scene, "EncodingOptions.max_samples_per_scene", optional=True)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["target_types"], out["neighbour_types"] = list(self.target_types), list(self.neighbour_types)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "EncodingOptions":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"EncodingOptions.from_dict: unknown fields {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def check_config(config: Config) -> None:
    """The encoder writes (x, y, v_x, v_y, heading), (x, y, direction) and three attributes."""
    if config.agent_state_dim != 5 or config.waypoint_dim != 3:
        raise ValueError(f"encoding: expected agent_state_dim 5 and waypoint_dim 3 (the paper's features), got "
                         f"{config.agent_state_dim} and {config.waypoint_dim}")
    classes = config.lane_attribute_classes
    if len(classes) != 3 or classes[0] < 3 or classes[1] < 2 or classes[2] < 2:
        raise ValueError(f"encoding: expected lane_attribute_classes of 3 attributes with at least (3, 2, 2) "
                         f"classes (turn, intersection, traffic control), got {classes}")


@dataclass
class Sample:
    """One encoded sample: the model's inputs (see mmtp.spec.batch) and where it came from.

    `origin` (city, metres) and `heading` (rad) define the sample's frame: `frame()` inverts it.
    `agent_ids` / `lane_ids` name each slot ("" for padding). `future` is None in a sample
    without a future (`has_future` False: a test split's, or one made to predict from).
    """

    agents: np.ndarray  # (N, T_h, 5)
    agents_mask: np.ndarray  # (N,)
    lanes: np.ndarray  # (L, W, 3)
    lane_attributes: np.ndarray  # (L, 3)
    lanes_mask: np.ndarray  # (L,)
    future: np.ndarray | None  # (T_f, 2), or None: no ground truth
    scene_id: str
    source: str
    target_id: str
    current_step: int
    origin: np.ndarray  # (2,)
    heading: float
    agent_ids: tuple[str, ...]
    lane_ids: tuple[str, ...]

    @property
    def has_future(self) -> bool:
        return self.future is not None

    def inputs(self) -> dict[str, np.ndarray]:
        """The model's inputs and the ground-truth future (`mmtp.spec.SAMPLE_KEYS`; the inputs
        alone, `INPUT_KEYS`, for a sample without a future)."""
        return {key: getattr(self, key) for key in (SAMPLE_KEYS if self.has_future else INPUT_KEYS)}

    def frame(self) -> Frame:
        return Frame(tuple(self.origin), self.heading)


def stack_samples(samples: Sequence[Sample], *, meta: bool = False) -> dict[str, np.ndarray]:
    """A batch (leading B) of the model's inputs and futures (the inputs alone for samples
    without a future; a mix of both kinds is a ValueError); with `meta`, the provenance
    arrays too."""
    if len(samples) == 0:
        raise ValueError("stack_samples: no samples")
    without = [k for k, s in enumerate(samples) if not s.has_future]
    if without and len(without) < len(samples):
        raise ValueError(f"stack_samples: samples {without[:5]} have no future and the others have one; stack "
                         f"samples of one kind (a test split's apart from a validation split's)")
    batch = {key: np.stack([getattr(s, key) for s in samples]) for key in (INPUT_KEYS if without else SAMPLE_KEYS)}
    if meta:
        batch.update(sample_meta(samples))
    return batch


def sample_meta(samples: Sequence[Sample]) -> dict[str, np.ndarray]:
    """Provenance as plain numpy arrays (unicode strings, no objects: savez-safe without pickle)."""
    return {
        "origin": np.array([s.origin for s in samples], dtype=np.float64).reshape(-1, 2),
        "heading": np.array([s.heading for s in samples], dtype=np.float64),
        "current_step": np.array([s.current_step for s in samples], dtype=np.int64),
        "has_future": np.array([s.has_future for s in samples], dtype=bool),
        "target_id": np.array([s.target_id for s in samples], dtype=np.str_),
        "scene_id": np.array([s.scene_id for s in samples], dtype=np.str_),
        "source": np.array([s.source for s in samples], dtype=np.str_),
        "agent_ids": np.array([list(s.agent_ids) for s in samples], dtype=np.str_),
        "lane_ids": np.array([list(s.lane_ids) for s in samples], dtype=np.str_),
    }


def _window_counts(present: np.ndarray, length: int, offset: int) -> np.ndarray:
    """counts[a, c] = number of observed steps of track a in c + offset .. c + offset + length - 1
    (steps outside the scene count as unobserved). (A, T) -> (A, T)"""
    a, t = present.shape
    cum = np.zeros((a, t + 1), dtype=np.int64)
    cum[:, 1:] = np.cumsum(present, axis=1)
    start = np.clip(np.arange(t) + offset, 0, t)
    stop = np.clip(np.arange(t) + offset + length, 0, t)
    return cum[:, stop] - cum[:, start]


class SceneEncoder:
    """Encodes samples from one scene under one Config and EncodingOptions."""

    def __init__(self, scene: Scene, config: Config, options: EncodingOptions | None = None) -> None:
        check_config(config)
        self.scene, self.config = scene, config
        self.options = options or EncodingOptions()
        tr = scene.tracks
        self._target_type = np.array([t in self.options.target_types for t in tr.types], dtype=bool)
        self._neighbour_type = np.array([t in self.options.neighbour_types for t in tr.types], dtype=bool)
        self._eligible: np.ndarray | None = None
        self.with_future = self._future_mode()

    def _future_mode(self) -> bool:
        """Whether these samples carry a future: `options.future` checked against the scene."""
        future, scene = self.options.future, self.scene
        if future == "required" and not scene.has_future:
            raise ValueError(f"{scene.path or scene.scene_id}: the {scene.source} scene has no future (it ends at its "
                             f"present, as a test split does); encode it with future='none' (--split test)")
        return future == "required" or (future == "auto" and scene.has_future)

    # ---- which samples ---------------------------------------------------------------
    def eligible(self) -> np.ndarray:
        """(A, T) bool: track a can be the target at current step c."""
        if self._eligible is None:
            present = self.scene.tracks.present
            t_h, t_f = self.config.history_steps, self.config.future_steps
            future_ok = _window_counts(present, t_f, 1) == t_f if self.with_future else True
            if self.options.target_history == "full":
                history_ok = _window_counts(present, t_h, -(t_h - 1)) == t_h
            else:
                history_ok = present
            self._eligible = present & history_ok & future_ok & self._target_type[:, None]
        return self._eligible

    def why_not(self, track: int, step: int) -> str | None:
        """None when (track, step) is eligible; otherwise the reason, in words."""
        tr = self.scene.tracks
        t_h, t_f = self.config.history_steps, self.config.future_steps
        name = f"track {tr.ids[track]} at step {step}"
        if not 0 <= step < tr.num_steps:
            return f"{name}: the scene has steps 0 .. {tr.num_steps - 1}"
        if not self._target_type[track]:
            return f"{name}: type {tr.types[track]!r} is not a target type {self.options.target_types}"
        if not tr.present[track, step]:
            return f"{name}: the track is not observed at the current step"
        if self.with_future:
            if step + t_f >= tr.num_steps:
                return (f"{name}: a {t_f}-step future needs steps up to {step + t_f}, the scene ends at "
                        f"{tr.num_steps - 1}")
            missing = [s for s in range(step + 1, step + t_f + 1) if not tr.present[track, s]]
            if missing:
                return f"{name}: the future has missing steps {missing[:10]}" + (" ..." if len(missing) > 10 else "")
        if self.options.target_history == "full":
            missing = [s for s in range(step - t_h + 1, step + 1) if s < 0 or not tr.present[track, s]]
            if missing:
                return (f"{name}: target_history='full' needs steps {step - t_h + 1} .. {step} observed; missing "
                        f"{missing[:10]}" + (" ..." if len(missing) > 10 else ""))
        return None

    def selection(self) -> list[tuple[int, int]]:
        """The (track index, current step) pairs these options ask for, by step, focal first."""
        targets = self._target_mode()
        steps = self._current_steps(targets)
        pairs = [(a, c) for c in steps for a in self._targets_at(c, targets)]
        return self._capped(pairs)

    def _target_mode(self) -> str:
        """"focal", "scored" or "all": what targets="default" means for this scene, checked against it."""
        scene, targets = self.scene, self.options.targets
        if targets == "default":
            targets = "focal" if scene.focal_id is not None else "all"
        if targets == "focal" and scene.focal_id is None:
            raise ValueError(f"{scene.path or scene.scene_id}: targets='focal' but the {scene.source} scene has no "
                             f"focal track; use targets='all'")
        if targets == "scored" and scene.focal_id is None and not scene.scored_ids:
            raise ValueError(f"{scene.path or scene.scene_id}: targets='scored' but the {scene.source} scene has no "
                             f"focal or scored tracks; use targets='all'")
        return targets

    def _required(self, targets: str) -> list[int]:
        """The tracks that must be targets at the source's own step: the focal track, the scored ones."""
        scene, tr = self.scene, self.scene.tracks
        focal = [] if scene.focal_id is None else [tr.index(scene.focal_id)]
        return focal + ([tr.index(i) for i in scene.scored_ids] if targets == "scored" else [])

    def _current_steps(self, targets: str) -> list[int]:
        """The candidate current steps: the source's own, or every step on the stride."""
        scene, opts = self.scene, self.options
        last = scene.tracks.num_steps - 1
        if opts.steps != "all" and scene.default_current_step is not None:
            step = scene.default_current_step
        elif opts.steps == "present" or (opts.steps == "default" and not scene.has_future):
            step = last  # the present of a scene that ends there
        else:
            step = None
        if step is not None:
            if targets in ("focal", "scored"):
                for track in self._required(targets):
                    reason = self.why_not(track, step)
                    if reason is not None:
                        which = "focal" if scene.tracks.ids[track] == scene.focal_id else "scored"
                        raise ValueError(f"{scene.path or scene.scene_id}: the {which} track cannot be the target "
                                         f"at the default step: {reason}")
            return [step]
        offset = self.config.history_steps - 1
        return [c for c in range(scene.tracks.num_steps) if (c - offset) % opts.step_stride == 0]

    def _targets_at(self, step: int, targets: str) -> list[int]:
        """The eligible targets at `step`: the focal track alone, it and the scored ones, or all
        of them; focal first."""
        scene, eligible = self.scene, self.eligible()
        focal = scene.tracks.index(scene.focal_id) if scene.focal_id is not None else -1
        if targets in ("focal", "scored"):
            return [a for a in self._required(targets) if eligible[a, step]]
        tracks = np.flatnonzero(eligible[:, step]).tolist()
        if focal in tracks:
            tracks.remove(focal)
            tracks.insert(0, focal)
        return tracks

    def _capped(self, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """At most `max_samples_per_scene` pairs, evenly spaced over the selection."""
        m = self.options.max_samples_per_scene
        if m is None or len(pairs) <= m:
            return pairs
        keep = np.unique(np.linspace(0, len(pairs) - 1, m).round().astype(int))
        return [pairs[k] for k in keep]

    # ---- one sample ------------------------------------------------------------------
    def sample(self, track: int | str, step: int, *, lane_indices: np.ndarray | None = None) -> Sample:
        """The sample of `track` (index or id) at current `step`. `lane_indices`: the nearest
        lanes when already computed (`iter_samples` computes them for all pairs at once)."""
        scene, tr = self.scene, self.scene.tracks
        i = self._track_index(track)
        step = int(step)
        reason = self.why_not(i, step)
        if reason is not None:
            raise ValueError(f"{scene.path or scene.scene_id}: cannot encode {reason}")
        origin = tr.states[i, step, :2].copy()
        frame = Frame((origin[0], origin[1]), float(tr.states[i, step, 4]))
        slots = self._agent_slots(i, step, origin)
        agents, agents_mask, agent_ids = self._histories(slots, step, frame)
        if lane_indices is None:
            lane_indices = scene.lane_map.nearest(origin, self.config.num_lanes)[0]
        lanes, attributes, lanes_mask, lane_ids = self._lanes(lane_indices, frame)
        future = (frame.points_to_local(tr.states[i, step + 1: step + 1 + self.config.future_steps, :2])  # (T_f, 2)
                  if self.with_future else None)
        return Sample(agents=agents, agents_mask=agents_mask, lanes=lanes, lane_attributes=attributes,
                      lanes_mask=lanes_mask, future=future, scene_id=scene.scene_id, source=scene.source,
                      target_id=tr.ids[i], current_step=step, origin=origin, heading=frame.heading,
                      agent_ids=agent_ids, lane_ids=lane_ids)

    def _track_index(self, track: int | str) -> int:
        """A track id or index -> its index, refusing indices outside the scene."""
        tr = self.scene.tracks
        i = tr.index(track) if isinstance(track, str) else int(track)
        if not 0 <= i < tr.num_tracks:  # a negative index would silently pick a track from the end
            raise ValueError(f"{self.scene.path or self.scene.scene_id}: track index {track!r} is outside 0 .. "
                             f"{tr.num_tracks - 1} (pass a track id as a string, such as {tr.ids[0]!r})")
        return i

    def _agent_slots(self, target: int, step: int, origin: np.ndarray) -> np.ndarray:
        """Track indices of the agent slots: the target, then the neighbours observed at `step`,
        of a neighbour type, within the radius, nearest first (ties by track order). (n,)"""
        tr, config = self.scene.tracks, self.config
        near = tr.present[:, step] & self._neighbour_type
        near[target] = False
        dist = np.hypot(tr.states[:, step, 0] - origin[0], tr.states[:, step, 1] - origin[1])  # (A,)
        near &= dist <= config.neighbour_radius
        cand = np.flatnonzero(near)
        cand = cand[np.lexsort((cand, dist[cand]))][: config.max_neighbours]
        return np.concatenate([[target], cand]).astype(np.int64)

    def _histories(self, slots: np.ndarray, step: int,
                   frame: Frame) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """The slots' states over steps step - T_h + 1 .. step in the target frame, zero where
        missing; the agents mask and the slot ids ("" for padding)."""
        tr, t_h, n_max = self.scene.tracks, self.config.history_steps, self.config.num_agents
        window = np.arange(step - t_h + 1, step + 1)  # (T_h,)
        inside = window >= 0
        w = np.clip(window, 0, None)
        seen = tr.present[slots][:, w] & inside[None, :]  # (n, T_h)
        local = frame.states_to_local(tr.states[slots][:, w])  # (n, T_h, 5)
        agents = np.zeros((n_max, t_h, 5))  # (N, T_h, 5)
        agents[: len(slots)] = np.where(seen[..., None], local, 0.0)
        agents_mask = np.zeros(n_max, dtype=bool)
        agents_mask[: len(slots)] = True
        agent_ids = tuple(tr.ids[k] for k in slots) + ("",) * (n_max - len(slots))
        return agents, agents_mask, agent_ids

    def _lanes(self, idx: np.ndarray,
               frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
        """Lanes `idx` resampled to W waypoints in the target frame, their attributes, mask and
        ids; padding slots zero, attributes -1, id ""."""
        lane_set = self.scene.lane_map
        l_max, n_wp = self.config.num_lanes, self.config.waypoints_per_lane
        lanes = np.zeros((l_max, n_wp, 3))  # (L, W, 3)
        attributes = np.full((l_max, 3), -1, dtype=np.int64)
        lanes_mask = np.zeros(l_max, dtype=bool)
        if len(idx):
            wp, dirs = lane_set.waypoints(n_wp, idx)  # (M, W, 2), (M, W)
            lanes[: len(idx), :, :2] = frame.points_to_local(wp[idx])
            lanes[: len(idx), :, 2] = frame.angles_to_local(dirs[idx])
            attributes[: len(idx)] = lane_set.attributes[idx]
            lanes_mask[: len(idx)] = True
        lane_ids = tuple(lane_set.ids[k] for k in idx) + ("",) * (l_max - len(idx))
        return lanes, attributes, lanes_mask, lane_ids

    def iter_samples(self, pairs: Sequence[tuple[int, int]] | None = None) -> Iterator[Sample]:
        """The samples of `pairs` (default `selection()`), one at a time: a consumer that writes
        them out holds one sample, not the scene's thousands. The nearest lanes of all pairs
        are found at once, up front."""
        pairs = self.selection() if pairs is None else list(pairs)
        states = self.scene.tracks.states
        points = np.array([states[a, c, :2] for a, c in pairs]).reshape(-1, 2)
        lanes = self.scene.lane_map.nearest_many(points, self.config.num_lanes)
        for (a, c), idx in zip(pairs, lanes):
            yield self.sample(a, c, lane_indices=idx)

    def samples(self) -> list[Sample]:
        return list(self.iter_samples())


def encode_scene(scene: Scene, config: Config, options: EncodingOptions | None = None) -> list[Sample]:
    """Every sample `options` selects from `scene`."""
    return SceneEncoder(scene, config, options).samples()


def encode_sample(scene: Scene, config: Config, target: int | str | None = None, step: int | None = None,
                  options: EncodingOptions | None = None) -> Sample:
    """One sample: `target` (track id or index; default the focal track) at `step` (default the
    scene's current step; the last step of a scene without a future). Raises ValueError, saying
    why, when that target cannot be encoded."""
    if target is None:
        if scene.focal_id is None:
            raise ValueError(f"{scene.scene_id}: no target given and the scene has no focal track")
        target = scene.focal_id
    if step is None:
        if scene.default_current_step is None and scene.has_future:
            raise ValueError(f"{scene.scene_id}: no step given and the {scene.source} scene has no default step")
        step = scene.default_current_step if scene.default_current_step is not None else scene.tracks.num_steps - 1
    return SceneEncoder(scene, config, options).sample(target, step)


__all__ = [
    "EncodingOptions", "FUTURE_MODES", "Sample", "SceneEncoder", "WINDOWS", "check_config", "encode_sample",
    "encode_scene", "sample_meta", "stack_samples", "windows_config",
]

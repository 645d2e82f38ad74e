"""Predictions in the city frame: JSON lines, and the Argoverse 2 motion-forecasting submission parquet.

The model predicts in the target frame (origin at the target's current position, x along its
heading). Every prediction is taken back to the city frame with the sample's own frame,

    P_city = R(heading) P + origin,    R(h) = [[cos h, -sin h], [sin h, cos h]]

(`mmtp.torch_impl.predictor.to_city`, float64): predictions left in the target frame are the
classic cause of leaderboard errors in the hundreds of metres. A test compares the round trip
with the raw scenario rows (to 1e-6 m). Samples with or without a future predict alike.

JSON lines (`write_jsonl`): one line per sample, every (track, step) a sensor log encodes
included: scenario_id, track_id, current_step, probabilities (K,), trajectories (K, T_f, 2).

Submission parquet (`write_submission`; the columns av2's `ChallengeSubmission.from_parquet`
reads, av2 0.2.x and 0.3.x):

    scenario_id               string        the scenario (Argoverse 2: its uuid; a sensor log: the log id)
    track_id                  string        the target track
    probability               double        this mode's probability; a track's rows sum to 1
    predicted_trajectory_x    list<double>  T_f = 60 city-frame x (Argoverse 2 windows)
    predicted_trajectory_y    list<double>  T_f = 60 city-frame y

one row set per (scenario, track), one row per mode, at most six modes. How av2 0.3's reader
builds its arrays decides the rest: it sorts all rows by descending probability (pandas'
default sort, not stable), groups them by scenario, then by track, and keeps ONE probability
vector per scenario: the rows of the scenario's last track (in sorted track-id order). So

- single-agent layout (the default): one track per scenario, its modes as rows. A scenario
  with several tracks is refused (the reader would keep one track's probabilities for all).
- multi-agent layout (`layout="multi-agent"`): a scenario's tracks share one probability
  vector over K joint "worlds". World k is each track's k-th most probable mode, and its
  probability the mean over the tracks of their k-th largest probabilities (which sums to 1
  and is non-increasing). Every track of the scenario writes the same K probabilities, so the
  vector av2 keeps is the one written.
- in both, each track's rows are written in descending probability (stable on ties), and
  probabilities that are exactly equal are separated by a few ulps (`np.nextafter`, upwards),
  so that av2's unstable sort reads every track's modes back in the written order (and the
  joint worlds stay aligned across tracks). The probabilities are the model's softmax in
  float64, renormalised so each track's sum is 1 to rounding (av2 checks np.isclose(sum, 1)).

A sensor log encodes every track at every step; a submission holds one prediction per track.
`latest_per_track` (`mmtp predict --latest-per-track`) keeps each track's sample at its
latest current step, the one a challenge would score; without it a track given twice is
refused with a message naming that flag.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import WINDOWS, Config
from mmtp.spec.files import atomic_path, atomic_write

from ..predictor import Predictor, normalised, to_city
from .data import as_dataset
from .evaluate import iterate_batches

AV2_FUTURE_STEPS = WINDOWS["av2"][1]  # the challenge's horizon: 6 s at 10 Hz
AV2_MAX_MODES = 6  # the challenge scores at most six trajectories per track
SUBMISSION_COLUMNS = ("scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y")
LAYOUTS = ("single-agent", "multi-agent")
LATEST_FLAG = "--latest-per-track"
ROWS_PER_GROUP = 8192


def predictions(predictor, data, config: Config, batch_size: int = 256) -> Iterator[dict[str, Any]]:
    """One record per sample, in data order: scenario_id, track_id, current_step, probabilities
    (K,) float64 summing to 1, trajectories (K, T_f, 2) float64 in the city frame.

    `predictor`: a `mmtp.torch_impl.Predictor`, or any batch -> (trajectories, probabilities)
    in the target frame (`evaluate.Predictor`: a baseline, an oracle)."""
    forward = predictor.target_frame if isinstance(predictor, Predictor) else predictor
    data = as_dataset(data, config)
    for batch in iterate_batches(data, batch_size):
        traj, prob = forward(batch)
        prob = normalised(prob)  # [B, K] exactly normalised in float64
        city = to_city(traj, np.asarray(batch["origin"], np.float64), np.asarray(batch["heading"], np.float64))
        for b in range(len(city)):
            yield {"scenario_id": str(batch["scene_id"][b]), "track_id": str(batch["target_id"][b]),
                   "current_step": int(batch["current_step"][b]), "probabilities": prob[b], "trajectories": city[b]}


def _scenarios(records: Iterable[dict[str, Any]]) -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """The records grouped by scenario: each scenario's are contiguous in data order (one cache
    file holds one scenario); one that appears again after another is refused."""
    done: set[str] = set()
    for scenario_id, group in itertools.groupby(records, key=lambda r: r["scenario_id"]):
        if scenario_id in done:
            raise ValueError(f"records: scenario {scenario_id!r} appears in two places of the data (two folders "
                             f"holding it, or one folder given twice?); predict each scenario once")
        done.add(scenario_id)
        yield scenario_id, list(group)


def latest_per_track(records: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    """Per scenario, each track's record at its latest current step (the sample a challenge
    scores: the scenario's present), tracks in the order they first appear."""
    for _, group in _scenarios(records):
        latest: dict[str, dict[str, Any]] = {}
        for r in group:
            kept = latest.get(r["track_id"])
            if kept is None or r["current_step"] > kept["current_step"]:
                latest[r["track_id"]] = r
        yield from latest.values()


def write_jsonl(records, path: str | Path) -> int:
    """One JSON line per record (arrays as nested lists). Returns the number written."""
    n = 0
    with atomic_write(path, what="predictions") as f:
        for r in records:
            f.write((json.dumps({"scenario_id": r["scenario_id"], "track_id": r["track_id"],
                                 "current_step": r["current_step"], "probabilities": r["probabilities"].tolist(),
                                 "trajectories": r["trajectories"].tolist()}) + "\n").encode("utf-8"))
            n += 1
    return n


def strictly_decreasing(probabilities: np.ndarray) -> np.ndarray:
    """A non-increasing (K,) vector with every exact tie broken upwards by ulps (np.nextafter):
    p[k] > p[k + 1] for all k, each value moved by at most K - 1 ulps (module docstring)."""
    p = np.array(probabilities, dtype=np.float64)
    for k in range(len(p) - 2, -1, -1):
        if p[k] <= p[k + 1]:
            p[k] = np.nextafter(p[k + 1], np.inf)
    return p


def _check_record(scenario_id: str, r: dict[str, Any], require_av2_horizon: bool) -> tuple[np.ndarray, np.ndarray]:
    """A record's (trajectories (K, T, 2), probabilities (K,)), checked for the challenge."""
    traj, prob = np.asarray(r["trajectories"], np.float64), np.asarray(r["probabilities"], np.float64)
    where = f"scenario {scenario_id!r} track {r['track_id']!r}"
    if traj.ndim != 3 or traj.shape[2] != 2 or prob.shape != traj.shape[:1]:
        raise ValueError(f"{where}: expected trajectories (K, T, 2) and probabilities (K,), got {traj.shape} and "
                         f"{prob.shape}")
    if require_av2_horizon and traj.shape[1] != AV2_FUTURE_STEPS:
        raise ValueError(f"trajectories: the Argoverse 2 challenge scores {AV2_FUTURE_STEPS} future steps, these have "
                         f"{traj.shape[1]}; encode and train with Argoverse 2 windows (--windows av2), write .jsonl, or "
                         f"pass --any-horizon (a parquet to inspect, not to submit)")
    if require_av2_horizon and len(prob) > AV2_MAX_MODES:
        raise ValueError(f"{where}: {len(prob)} modes; the Argoverse 2 challenge scores at most {AV2_MAX_MODES}")
    if not (np.all(np.isfinite(traj)) and np.all(np.isfinite(prob)) and np.all(prob >= 0)):
        raise ValueError(f"{where}: trajectories and probabilities must be finite and probabilities >= 0")
    if not np.isclose(prob.sum(), 1.0):
        raise ValueError(f"probabilities of {where}: sum {prob.sum()}, expected 1")
    return traj, prob


def _check_one_per_track(scenario_id: str, group: list[dict[str, Any]]) -> None:
    steps: dict[str, list[int]] = {}
    for r in group:
        steps.setdefault(r["track_id"], []).append(int(r["current_step"]))
    for track_id, at in steps.items():
        if len(at) == 1:
            continue
        if len(set(at)) < len(at):
            raise ValueError(f"records: scenario {scenario_id!r} track {track_id!r} at step {at[0]} is given "
                             f"{at.count(at[0])} times (the same data passed twice?)")
        shown = ", ".join(map(str, sorted(at)[:5])) + (", ..." if len(at) > 5 else "")
        raise ValueError(f"records: scenario {scenario_id!r} track {track_id!r} is predicted at {len(at)} steps "
                         f"({shown}); a submission holds one prediction per track: pass {LATEST_FLAG} to keep each "
                         f"track's latest step (the sample the challenge would score), or write .jsonl for one "
                         f"prediction per (track, step)")


def _scenario_rows(scenario_id: str, group: list[dict[str, Any]], layout: str,
                   require_av2_horizon: bool) -> Iterator[tuple[str, float, np.ndarray]]:
    """(track_id, probability, trajectory (T, 2)) rows of one scenario, in the order written."""
    _check_one_per_track(scenario_id, group)
    if layout == "single-agent" and len(group) > 1:
        tracks = [r["track_id"] for r in group]
        raise ValueError(f"records: scenario {scenario_id!r} holds {len(tracks)} tracks ({', '.join(tracks[:5])}"
                         f"{', ...' if len(tracks) > 5 else ''}); a single-agent submission holds one track per "
                         f"scenario (av2's reader keeps one probability vector per scenario): pass --layout "
                         f"multi-agent (one joint probability vector per scenario), or encode one target per "
                         f"scenario (--targets focal, where the source has a focal track)")
    tracks = []
    for r in group:
        traj, prob = _check_record(scenario_id, r, require_av2_horizon)
        order = np.argsort(-prob, kind="stable")  # [K] descending probability
        tracks.append((r["track_id"], traj[order], prob[order]))
    if layout == "multi-agent":
        modes = {len(p) for _, _, p in tracks}
        if len(modes) != 1:
            raise ValueError(f"records: scenario {scenario_id!r} mixes tracks of {sorted(modes)} modes; the "
                             f"multi-agent layout needs one number of worlds per scenario")
        world = strictly_decreasing(np.mean([p for _, _, p in tracks], axis=0))  # [K] the joint worlds' probabilities
        tracks = [(t, traj, world) for t, traj, _ in tracks]
    for track_id, traj, prob in tracks:
        prob = strictly_decreasing(prob)
        for k in range(len(prob)):
            yield track_id, float(prob[k]), traj[k]


def write_submission(records, path: str | Path, *, layout: str = "single-agent",
                     require_av2_horizon: bool = True) -> int:
    """The Argoverse 2 submission parquet (module docstring), written atomically and streamed
    (row groups of `ROWS_PER_GROUP` rows). Returns the number of (scenario, track) row sets.

    Raises ValueError for a horizon other than av2's 60 steps or more than six modes (unless
    `require_av2_horizon` is False), for a track given twice (naming `--latest-per-track`
    where it was given at several steps), for several tracks in a scenario of the
    single-agent layout, and for probabilities that do not sum to 1.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if layout not in LAYOUTS:
        raise ValueError(f"layout (--layout): expected one of {LAYOUTS}, got {layout!r}")
    schema = pa.schema([("scenario_id", pa.string()), ("track_id", pa.string()), ("probability", pa.float64()),
                        ("predicted_trajectory_x", pa.list_(pa.float64())),
                        ("predicted_trajectory_y", pa.list_(pa.float64()))])
    count = 0
    with atomic_path(path, what="submission") as tmp, pq.ParquetWriter(tmp, schema) as writer:
        rows: list[tuple[str, str, float, np.ndarray]] = []
        for scenario_id, group in _scenarios(records):
            for track_id, prob, traj in _scenario_rows(scenario_id, group, layout, require_av2_horizon):
                rows.append((scenario_id, track_id, prob, traj))
            count += len(group)
            if len(rows) >= ROWS_PER_GROUP:
                writer.write_table(_rows_table(rows, schema))
                rows = []
        if rows or count == 0:  # the last rows; an empty file still has the schema
            writer.write_table(_rows_table(rows, schema))
    return count


def _rows_table(rows: list[tuple[str, str, float, np.ndarray]], schema):
    """(scenario_id, track_id, probability, trajectory (T, 2)) rows as one table of `schema`."""
    import pyarrow as pa

    if not rows:
        return schema.empty_table()
    points = np.stack([r[3] for r in rows])  # [R, T, 2]
    offsets = pa.array(np.arange(len(rows) + 1, dtype=np.int32) * points.shape[1])
    columns = [pa.array([r[0] for r in rows], pa.string()), pa.array([r[1] for r in rows], pa.string()),
               pa.array([r[2] for r in rows], pa.float64()),
               pa.ListArray.from_arrays(offsets, pa.array(points[:, :, 0].reshape(-1))),
               pa.ListArray.from_arrays(offsets, pa.array(points[:, :, 1].reshape(-1)))]
    return pa.Table.from_arrays(columns, schema=schema)


def read_submission(path: str | Path) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A submission parquet read as av2's `ChallengeSubmission.from_parquet` builds it:
    {scenario_id: {track_id: (trajectories (K, T, 2), probabilities (K,))}}, each track's modes
    in descending probability (stable here; pandas' default sort is not, for equal probabilities,
    which `write_submission` never writes). av2 keeps one probability vector per scenario (its
    last track's); here each track keeps its own rows' (the same in a multi-agent layout)."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    missing = [c for c in SUBMISSION_COLUMNS if c not in table.column_names]
    if missing:
        raise ValueError(f"{path}: not a submission parquet, missing columns {missing}")
    d = table.to_pydict()
    order = np.argsort(-np.asarray(d["probability"], dtype=np.float64), kind="stable")
    out: dict[str, dict[str, list]] = {}
    for i in order:
        entry = out.setdefault(d["scenario_id"][i], {}).setdefault(d["track_id"][i], [[], []])
        entry[0].append(np.stack([d["predicted_trajectory_x"][i], d["predicted_trajectory_y"][i]], axis=-1))
        entry[1].append(d["probability"][i])
    return {s: {t: (np.stack(v[0]), np.asarray(v[1])) for t, v in tracks.items()} for s, tracks in out.items()}


__all__ = ["AV2_FUTURE_STEPS", "AV2_MAX_MODES", "LAYOUTS", "SUBMISSION_COLUMNS", "latest_per_track", "predictions",
           "read_submission", "strictly_decreasing", "to_city", "write_jsonl", "write_submission"]

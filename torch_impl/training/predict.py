"""Predictions in the city frame: JSON lines, and the Argoverse 2 motion-forecasting submission parquet.

The model predicts in the target frame (origin at the target's current position, x along its
heading). Every prediction is taken back to the city frame with the sample's own frame,

    P_city = R(heading) P + origin,    R(h) = [[cos h, -sin h], [sin h, cos h]]

(`mmtp.scenes.frame.points_to_city`, float64): predictions left in the target frame are the
classic cause of leaderboard errors in the hundreds of metres. A test compares the round trip
with the raw scenario rows (to 1e-6 m).

Submission parquet (the columns av2's `ChallengeSubmission.from_parquet` reads, av2 0.2.x and 0.3.x):

    scenario_id               string     the scenario (Argoverse 2: the scenario's uuid)
    track_id                  string     the target track
    probability               double     this mode's probability; a track's rows sum to 1
    predicted_trajectory_x    list<double>  T_f = 60 city-frame x (Argoverse 2 windows)
    predicted_trajectory_y    list<double>  T_f = 60 city-frame y

one row per (scenario, track, mode), modes in the model's order. The probabilities are the
model's softmax in float64, renormalised so each track's sum is 1 to rounding (av2 checks
np.isclose(sum, 1)). The reader sorts all rows by descending probability before grouping, so the
modes it scores are in that order, not ours (see `evaluate.argoverse2_order`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.scenes.frame import points_to_city
from mmtp.spec import WINDOWS, Config
from mmtp.spec.files import atomic_path, atomic_write

from .data import as_dataset
from .evaluate import Predictor, iterate_batches

AV2_FUTURE_STEPS = WINDOWS["av2"][1]  # the challenge's horizon: 6 s at 10 Hz
SUBMISSION_COLUMNS = ("scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y")


def to_city(trajectories: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(B, K, T, 2) target-frame points -> city frame, sample b by its (origin (B, 2), heading (B,))."""
    out = np.empty(np.shape(trajectories), dtype=np.float64)
    for b in range(len(out)):
        out[b] = points_to_city(np.asarray(trajectories[b], dtype=np.float64), origin[b], float(heading[b]))
    return out


def predictions(predictor: Predictor, data, config: Config, batch_size: int = 256) -> Iterator[dict[str, Any]]:
    """One record per sample, in data order: scenario_id, track_id, current_step, probabilities
    (K,) float64 summing to 1, trajectories (K, T_f, 2) float64 in the city frame."""
    data = as_dataset(data, config)
    for batch in iterate_batches(data, batch_size):
        traj, prob = predictor(batch)
        prob = np.asarray(prob, dtype=np.float64)
        prob = prob / prob.sum(axis=1, keepdims=True)  # [B, K] exactly normalised in float64
        city = to_city(traj, np.asarray(batch["origin"], np.float64), np.asarray(batch["heading"], np.float64))
        for b in range(len(city)):
            yield {"scenario_id": str(batch["scene_id"][b]), "track_id": str(batch["target_id"][b]),
                   "current_step": int(batch["current_step"][b]), "probabilities": prob[b], "trajectories": city[b]}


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


def write_submission(records, path: str | Path, *, require_av2_horizon: bool = True) -> int:
    """The Argoverse 2 submission parquet (module docstring). Returns the number of tracks.

    Raises ValueError for a horizon other than av2's 60 steps (unless `require_av2_horizon`
    is False), for a (scenario, track) given twice, and for probabilities that do not sum to 1.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: dict[str, list] = {c: [] for c in SUBMISSION_COLUMNS}
    seen = set()
    for r in records:
        traj, prob = r["trajectories"], r["probabilities"]
        if require_av2_horizon and traj.shape[1] != AV2_FUTURE_STEPS:
            raise ValueError(f"trajectories: the Argoverse 2 challenge scores {AV2_FUTURE_STEPS} future steps, these "
                             f"have {traj.shape[1]}; train with Argoverse 2 windows (--windows av2)")
        key = (r["scenario_id"], r["track_id"])
        if key in seen:
            raise ValueError(f"records: scenario {key[0]!r} track {key[1]!r} predicted twice; a submission holds one "
                             f"prediction per track (encode the focal track at the scenario's current step)")
        seen.add(key)
        if not np.isclose(prob.sum(), 1.0):
            raise ValueError(f"probabilities of {key}: sum {prob.sum()}, expected 1")
        for m in range(len(prob)):
            cols["scenario_id"].append(key[0])
            cols["track_id"].append(key[1])
            cols["probability"].append(float(prob[m]))
            cols["predicted_trajectory_x"].append(traj[m, :, 0].tolist())
            cols["predicted_trajectory_y"].append(traj[m, :, 1].tolist())
    schema = pa.schema([("scenario_id", pa.string()), ("track_id", pa.string()), ("probability", pa.float64()),
                        ("predicted_trajectory_x", pa.list_(pa.float64())),
                        ("predicted_trajectory_y", pa.list_(pa.float64()))])
    with atomic_path(path, what="submission") as tmp:
        pq.write_table(pa.table(cols, schema=schema), tmp)
    return len(seen)


def read_submission(path: str | Path) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A submission parquet read as av2's `ChallengeSubmission.from_parquet` builds it:
    {scenario_id: {track_id: (trajectories (K, T, 2), probabilities (K,))}}, each track's modes
    in descending probability (stable here; pandas' default sort is not, for equal probabilities)."""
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


__all__ = ["AV2_FUTURE_STEPS", "SUBMISSION_COLUMNS", "predictions", "read_submission", "to_city", "write_jsonl",
           "write_submission"]

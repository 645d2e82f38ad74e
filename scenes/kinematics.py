"""Velocities and headings for sources that do not record them.

Where each source's headings and velocities come from:

    Argoverse 2 scenarios   the dataset's `heading` and `velocity_x/y` columns, as they are
    Argoverse 2 sensor logs heading: the yaw of the cuboid's rotation in the city frame
                            (R_city = R_ego R_object); velocity: `velocities_from_positions`
    Argoverse 1 CSVs        heading: `headings_from_displacement`; velocity: as sensor logs
    synthetic scenes        the generator's own (lane tangent, speed along it)

A heading from displacement breaks for a stationary agent: the displacement is tracker noise,
its direction random. So `headings_from_displacement` trusts a step only when the agent has
moved at least 0.5 m from one of its positions in the last 10 steps (1 s; the most recent such
position is used, so a car at 5 m/s or more is trusted from one step back), holds the last
trusted heading through slower steps and gaps, and leaves NaN before the first trusted step;
the Argoverse 1 loader then fills those with the direction of the nearest lane, or 0 without a
map. With 3 cm of position noise a 0.5 m baseline errs by about 5 deg.
Everything is causal: a step's heading never depends on a later step.

Velocities are backward differences over the true time between consecutive observed steps,
v_t = (p_t - p_{t-1}) / (time_t - time_{t-1}); the first step of each run of consecutive
observations takes the forward difference (the one non-causal case, touching only that step),
and a run of a single step gets velocity 0. Differences never cross a gap.
"""

from __future__ import annotations

import numpy as np

MIN_HEADING_DISPLACEMENT_M = 0.5
MAX_HEADING_LOOKBACK = 10


def velocities_from_positions(positions: np.ndarray, present: np.ndarray, times: np.ndarray | None = None,
                              step_seconds: float = 0.1) -> np.ndarray:
    """(A, T, 2) positions, (A, T) present, (T,) or (A, T) times in seconds -> (A, T, 2) velocities."""
    p = np.asarray(positions, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    a, t = present.shape
    if times is None:
        times = np.arange(t) * step_seconds
    times = np.broadcast_to(np.asarray(times, dtype=np.float64), (a, t))
    v = np.zeros_like(p)
    if t < 2:
        return v
    pair = present[:, 1:] & present[:, :-1]  # (A, T-1): steps k and k+1 both observed
    dt = times[:, 1:] - times[:, :-1]
    if np.any(pair & (dt <= 0)):
        i, k = np.argwhere(pair & (dt <= 0))[0]
        raise ValueError(f"velocities: time does not increase between steps {k} and {k + 1} of track {i}")
    diff = (p[:, 1:] - p[:, :-1]) / np.where(pair, dt, 1.0)[..., None]  # (A, T-1, 2)
    backward = np.zeros((a, t), dtype=bool)
    backward[:, 1:] = pair  # step k has an observed step k-1
    forward = np.zeros((a, t), dtype=bool)
    forward[:, :-1] = pair & ~backward[:, :-1]  # first step of a run, with a next step
    v[:, 1:] = np.where(backward[:, 1:, None], diff, 0.0)
    v[:, :-1] = np.where(forward[:, :-1, None], diff, v[:, :-1])
    return v


def headings_from_displacement(positions: np.ndarray, present: np.ndarray,
                               min_displacement: float = MIN_HEADING_DISPLACEMENT_M,
                               max_lookback: int = MAX_HEADING_LOOKBACK) -> np.ndarray:
    """(A, T, 2), (A, T) -> (A, T) headings (rad), NaN before the first trusted displacement.

    Step t is trusted when, for some k in 1 .. max_lookback with step t - k observed,
    |p_t - p_{t-k}| >= min_displacement; its heading is the direction of p_t - p_{t-k} for the
    smallest such k (the most recent motion long enough to outweigh tracker noise). Every other
    observed step holds the heading of the last trusted step at or before it. Missing steps
    are NaN.
    """
    p = np.asarray(positions, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    a, t = present.shape
    raw = np.full((a, t), np.nan)
    trusted = np.zeros((a, t), dtype=bool)
    for k in range(1, min(max_lookback, t - 1) + 1):
        d = p[:, k:] - p[:, :-k]
        ok = present[:, k:] & present[:, :-k] & (np.hypot(d[..., 0], d[..., 1]) >= min_displacement)
        new = ok & ~trusted[:, k:]
        raw[:, k:] = np.where(new, np.arctan2(d[..., 1], d[..., 0]), raw[:, k:])
        trusted[:, k:] |= new
    idx = np.where(trusted, np.arange(t)[None, :], -1)
    idx = np.maximum.accumulate(idx, axis=1)
    held = np.where(idx >= 0, np.take_along_axis(raw, np.maximum(idx, 0), axis=1), np.nan)
    return np.where(present, held, np.nan)


__all__ = ["MAX_HEADING_LOOKBACK", "MIN_HEADING_DISPLACEMENT_M", "headings_from_displacement", "velocities_from_positions"]

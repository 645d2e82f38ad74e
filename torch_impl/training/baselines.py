"""Physics baselines on NumPy batches (the layout of `mmtp.spec.batch`, target frame).

Every baseline is a function `batch -> (trajectories (B, K, T_f, 2), probabilities (B, K))`,
the same signature as a wrapped model (`evaluate.ModelPredictor`), so the metrics, tables and
submissions treat them alike. They read only the target's current state, row
agents[:, 0, -1] = (x, y, v_x, v_y, heading) (at the origin, heading 0, in its own frame), and the
yaw rate from its last two headings.

Constant velocity (one mode):

    Y[t] = p_0 + v * t dt,    t = 1 .. T_f,  dt = 0.1 s

Constant speed and turn rate, at a speed scaling s and a yaw rate w (the CTRV model): with speed
|v|, initial course theta_0 = atan2(v_y, v_x),

    Y[t] = p_0 + s |v| int_0^{t dt} (cos(theta_0 + w u), sin(theta_0 + w u)) du
         = p_0 + s |v| t dt * sinc(w t dt / 2) * (cos(theta_0 + w t dt / 2), sin(theta_0 + w t dt / 2))

(sinc(x) = sin(x) / x, exact and finite at w = 0, where it is constant velocity.)

The six-mode physics baseline (`PHYSICS_MODES`), w_obs = wrap(h[-1] - h[-2]) / dt the observed
yaw rate, clipped to +-0.5 rad/s (a tracker's heading jitter otherwise spins the car):

    0 "cv"           s = 1,    w = 0            constant velocity
    1 "ctrv"         s = 1,    w = w_obs        keep turning as now
    2 "brake"        s = 0.6,  w = w_obs        slowing
    3 "accelerate"   s = 1.3,  w = w_obs        speeding up
    4 "left"         s = 0.8,  w = +0.3 rad/s   a left turn (about 50 deg in 3 s)
    5 "right"        s = 0.8,  w = -0.3 rad/s   a right turn

Its mode probabilities are fitted on the training split (`fit_physics_probabilities`): the
fraction of training samples on which each mode has the smallest final displacement error (first
mode on ties), with add-one smoothing, one fixed vector for every sample.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

DT = 0.1
MAX_OBSERVED_YAW_RATE = 0.5
PHYSICS_MODES = (  # (name, speed scaling, yaw rate: "observed" or rad/s)
    ("cv", 1.0, 0.0),
    ("ctrv", 1.0, "observed"),
    ("brake", 0.6, "observed"),
    ("accelerate", 1.3, "observed"),
    ("left", 0.8, 0.3),
    ("right", 0.8, -0.3),
)


def _current(batch: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position (B, 2), velocity (B, 2), observed yaw rate (B,)) of the target at the current step."""
    agents = np.asarray(batch["agents"], dtype=np.float64)
    if agents.ndim != 4 or agents.shape[-1] < 5:
        raise ValueError(f"batch['agents']: expected (B, N, T_h, 5), got shape {agents.shape}")
    now = agents[:, 0, -1]  # [B, 5]
    if agents.shape[2] >= 2:
        dh = np.arctan2(np.sin(now[:, 4] - agents[:, 0, -2, 4]), np.cos(now[:, 4] - agents[:, 0, -2, 4]))
        previous_present = np.any(agents[:, 0, -2] != 0, axis=-1)  # a zero row is a missing step
        yaw = np.where(previous_present, np.clip(dh / DT, -MAX_OBSERVED_YAW_RATE, MAX_OBSERVED_YAW_RATE), 0.0)
    else:
        yaw = np.zeros(len(agents))
    return now[:, 0:2], now[:, 2:4], yaw


def turn_rate_trajectory(position: np.ndarray, velocity: np.ndarray, yaw_rate: np.ndarray, speed_scale: float,
                         future_steps: int) -> np.ndarray:
    """The CTRV rollout of the module docstring: (B, 2), (B, 2), (B,) -> (B, T_f, 2)."""
    t = DT * np.arange(1, future_steps + 1)[None, :]  # [1, T_f] seconds
    speed = speed_scale * np.hypot(velocity[:, 0], velocity[:, 1])[:, None]  # [B, 1]
    course = np.arctan2(velocity[:, 1], velocity[:, 0])[:, None]  # [B, 1]
    half = 0.5 * yaw_rate[:, None] * t  # [B, T_f]
    arc = speed * t * np.sinc(half / np.pi)  # [B, T_f] chord length; np.sinc(x) = sin(pi x) / (pi x)
    mid = course + half  # [B, T_f]
    return position[:, None, :] + np.stack([arc * np.cos(mid), arc * np.sin(mid)], axis=-1)  # [B, T_f, 2]


def constant_velocity(batch: Mapping[str, np.ndarray],
                      future_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Y[t] = p_0 + v t dt: (B, 1, T_f, 2) and probabilities (B, 1) = 1. `future_steps`
    defaults to batch['future']'s length."""
    future_steps = _steps(batch, future_steps)
    p, v, _ = _current(batch)
    t = DT * np.arange(1, future_steps + 1)  # [T_f]
    traj = p[:, None, :] + v[:, None, :] * t[None, :, None]  # [B, T_f, 2]
    return traj[:, None], np.ones((len(p), 1))


def physics_trajectories(batch: Mapping[str, np.ndarray], future_steps: int | None = None) -> np.ndarray:
    """The six modes of `PHYSICS_MODES`: (B, 6, T_f, 2)."""
    future_steps = _steps(batch, future_steps)
    p, v, observed = _current(batch)
    modes = []
    for _, scale, yaw in PHYSICS_MODES:
        w = observed if yaw == "observed" else np.full(len(p), float(yaw))
        modes.append(turn_rate_trajectory(p, v, w, scale, future_steps))
    return np.stack(modes, axis=1)  # [B, 6, T_f, 2]


class PhysicsBaseline:
    """The six-mode physics baseline with fixed mode probabilities (uniform until fitted)."""

    def __init__(self, probabilities: np.ndarray | None = None, future_steps: int | None = None) -> None:
        k = len(PHYSICS_MODES)
        self.future_steps = future_steps
        p = np.full(k, 1.0 / k) if probabilities is None else np.asarray(probabilities, dtype=np.float64)
        if p.shape != (k,) or not np.all(np.isfinite(p)) or np.any(p < 0) or not np.isclose(p.sum(), 1.0):
            raise ValueError(f"probabilities: expected {k} non-negative numbers summing to 1, got {p!r}")
        self.probabilities = p

    def __call__(self, batch: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        traj = physics_trajectories(batch, self.future_steps)
        return traj, np.broadcast_to(self.probabilities, traj.shape[:2]).copy()

    def to_dict(self) -> dict:
        return {"modes": [m[0] for m in PHYSICS_MODES], "probabilities": self.probabilities.tolist()}


def fit_physics_probabilities(batches: Iterable[Mapping[str, np.ndarray]]) -> np.ndarray:
    """p_m = (1 + #{samples whose best mode by FDE is m}) / (M + #samples), over `batches`
    (each with a 'future'). -> (6,)"""
    counts = np.zeros(len(PHYSICS_MODES))
    for batch in batches:
        traj = physics_trajectories(batch)
        future = np.asarray(batch["future"], dtype=np.float64)
        fde = np.hypot(*(traj[:, :, -1, :] - future[:, None, -1, :]).transpose(2, 0, 1))  # [B, 6]
        counts += np.bincount(np.argmin(fde, axis=1), minlength=len(PHYSICS_MODES))
    return (counts + 1.0) / (counts.sum() + len(PHYSICS_MODES))


def _steps(batch, future_steps):
    if future_steps is not None:
        return int(future_steps)
    if "future" not in batch:
        raise ValueError("future_steps: give it, or a batch with 'future' to take its length from")
    return int(np.shape(batch["future"])[1])


__all__ = ["DT", "PHYSICS_MODES", "PhysicsBaseline", "constant_velocity", "fit_physics_probabilities",
           "physics_trajectories", "turn_rate_trajectory"]

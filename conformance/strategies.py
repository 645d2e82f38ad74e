"""hypothesis strategies for valid inputs, importable by any project:

    from hypothesis import given
    from mmtp.conformance.strategies import batches, predictions
    from mmtp.spec import small_config

    @given(batches(small_config()))
    def test_my_model(batch): ...

A drawn input is described by a small frozen dataclass (`BatchSpec`, `PredictionSpec`)
whose fields hypothesis draws and shrinks (batch size, numbers of slots, padding,
coordinate regime, a NumPy seed) and whose `build()` makes the arrays, deterministically.
The spec's repr is the falsifying example hypothesis reports, and it rebuilds the arrays:

    BatchSpec(batch_size=2, agent_slots=4, lane_slots=0, ...).build(config)

`batches` / `predictions` give the arrays directly; `batch_specs` / `prediction_specs` the specs.

Batches (`mmtp.spec.batch` layout): 1 to 4 samples; 0 to 10 neighbours and 0 to 40
lanes (slot counts: padding may leave fewer present); padding anywhere except the target's
slot (none, some, most, or all of the neighbours / lanes); partial histories (leading steps
missing); coordinates realistic (metres around the target), tiny (1e-4 of that), zero
(everything 0) or far (x100: kilometres). See `mmtp.conformance.batches.build_batch`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from hypothesis import strategies as st

from mmtp.spec import Config
from mmtp.reference.layers import softmax

from .batches import SCALES, build_batch

# The first entry of each sampled list is where hypothesis shrinks to.
PADDINGS = (0.3, 0.0, 0.6, 1.0)
_SCALE_CHOICES = ("realistic", "realistic", "realistic", "tiny", "zero", "far")


@dataclass(frozen=True)
class BatchSpec:
    batch_size: int
    agent_slots: int  # N, the target included
    lane_slots: int  # L, may be 0
    waypoints: int  # W
    agent_padding: float  # probability that a neighbour slot is padded
    lane_padding: float  # probability that a lane slot is padded
    scale: str  # one of mmtp.conformance.batches.SCALES
    partial_histories: bool
    seed: int

    def build(self, config: Config) -> dict[str, np.ndarray]:
        return build_batch(config, batch_size=self.batch_size, num_agents=self.agent_slots,
                           num_lanes=self.lane_slots, waypoints=self.waypoints,
                           agent_padding=self.agent_padding, lane_padding=self.lane_padding,
                           scale=self.scale, partial_histories=self.partial_histories, seed=self.seed)

    def replace(self, **changes) -> "BatchSpec":
        return BatchSpec(**{**asdict(self), **changes})


@st.composite
def batch_specs(draw, config: Config, *, min_batch_size: int = 1, max_batch_size: int = 4,
                min_neighbours: int = 0, max_neighbours: int = 10, min_lanes: int = 0, max_lanes: int = 40,
                waypoints: int | None = None, scales=_SCALE_CHOICES, paddings=PADDINGS) -> BatchSpec:
    """Specs of valid batches for `config` (see the module docstring)."""
    scales = tuple(scales)
    unknown = sorted(set(scales) - set(SCALES))
    if unknown:
        raise ValueError(f"scales: unknown {unknown}; known are {SCALES}")
    return BatchSpec(
        batch_size=draw(st.integers(min_batch_size, max_batch_size)),
        agent_slots=1 + draw(st.integers(min_neighbours, max_neighbours)),
        lane_slots=draw(st.integers(min_lanes, max_lanes)),
        waypoints=config.waypoints_per_lane if waypoints is None else waypoints,
        agent_padding=draw(st.sampled_from(paddings)),
        lane_padding=draw(st.sampled_from(paddings)),
        scale=draw(st.sampled_from(scales)),
        partial_histories=draw(st.booleans()),
        seed=draw(st.integers(0, 2**32 - 1)),
    )


def batches(config: Config, **kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Valid batches (dicts of arrays, with a "future") for `config`; keywords as `batch_specs`."""
    return batch_specs(config, **kwargs).map(lambda spec: spec.build(config))


# ---- predictions, for the loss and the metrics ------------------------------------------------

PREDICTION_SCALES = ("realistic", "tiny", "far")
TIES = ("none", "fde", "probability", "duplicate", "all")
_PREDICTION_SCALE_FACTOR = {"realistic": 1.0, "tiny": 1e-3, "far": 100.0}
THRESHOLD_DELTA = 2.0**-18  # exact next to 2.0 in float32 and float64, 16 float32 ulps away


@dataclass(frozen=True)
class PredictionSpec:
    batch_size: int
    num_modes: int  # M
    steps: int  # T
    scale: str  # one of PREDICTION_SCALES
    ties: str  # one of TIES: which exact ties to plant
    near_threshold: bool  # put each sample's best FDE at 2 - d, 2 or 2 + d exactly (d = 2^-18)
    seed: int

    def build(self) -> dict[str, np.ndarray]:
        """{"trajectories" (B, M, T, 2), "scores" (B, M), "probabilities" (B, M), "future" (B, T, 2)}.

        Ties are exact in float32 and float64: "fde" gives two modes the same final point
        (different paths, so different ADEs), "duplicate" two identical modes, "probability"
        two modes the same score, "all" every mode the same final point and score.
        """
        rng = np.random.default_rng(self.seed)
        b, m, t = self.batch_size, self.num_modes, self.steps
        f = _PREDICTION_SCALE_FACTOR[self.scale]
        start = rng.uniform(-50.0, 50.0, (b, 1, 2))
        future = start + np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)  # [B, T, 2]
        spread = rng.uniform(0.3, 4.0, (b, m, 1, 1)) * np.linspace(0.1, 1.0, t)[None, None, :, None]
        trajectories = future[:, None] + spread * rng.normal(0.0, 1.0, (b, m, t, 2))  # [B, M, T, 2]
        future, trajectories = future * f, trajectories * f
        scores = rng.normal(0.0, 2.0, (b, m))
        if self.near_threshold:
            # the future's end on a 1/4 grid near 0, so that end +- 2 (+- d) is exact in float32
            end = np.round(rng.uniform(-1.5, 1.5, (b, 2)) * 4) / 4
            future[:, -1] = end
            offsets = rng.choice([2.0 - THRESHOLD_DELTA, 2.0, 2.0 + THRESHOLD_DELTA], size=b)
            axis = rng.integers(0, 2, b)
            sign = rng.choice([-1.0, 1.0], size=b)
            for i in range(b):
                away = rng.normal(0.0, 1.0, (m, 2))
                away = 3.0 * away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9)
                trajectories[i, :, -1] = end[i] + np.round(away * 4) / 4  # others >= ~2.9 m away
                final = end[i].copy()
                final[axis[i]] += sign[i] * offsets[i]
                trajectories[i, rng.integers(0, m), -1] = final
        if m >= 2 and self.ties in ("fde", "duplicate", "probability", "all"):
            for i in range(b):
                a, c = rng.choice(m, size=2, replace=False)
                if self.ties == "fde":
                    trajectories[i, c, -1] = trajectories[i, a, -1]
                elif self.ties == "duplicate":
                    trajectories[i, c] = trajectories[i, a]
                elif self.ties == "probability":
                    scores[i, c] = scores[i, a]
                else:
                    trajectories[i, :, -1] = trajectories[i, a, -1]
                    scores[i, :] = scores[i, a]
        return {"trajectories": trajectories, "scores": scores, "probabilities": softmax(scores, axis=-1),
                "future": future}


@st.composite
def prediction_specs(draw, *, min_batch_size: int = 1, max_batch_size: int = 4, min_modes: int = 1,
                     max_modes: int = 8, min_steps: int = 1, max_steps: int = 30, scales=PREDICTION_SCALES,
                     ties=TIES, near_threshold=None) -> PredictionSpec:
    """Specs of predictions and ground truths; `near_threshold` None draws it, True/False fixes it."""
    return PredictionSpec(
        batch_size=draw(st.integers(min_batch_size, max_batch_size)),
        num_modes=draw(st.integers(min_modes, max_modes)),
        steps=draw(st.integers(min_steps, max_steps)),
        scale=draw(st.sampled_from(tuple(scales))),
        ties=draw(st.sampled_from(tuple(ties))),
        near_threshold=draw(st.booleans()) if near_threshold is None else bool(near_threshold),
        seed=draw(st.integers(0, 2**32 - 1)),
    )


def predictions(**kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Predictions with ground truth (dicts of arrays); keywords as `prediction_specs`."""
    return prediction_specs(**kwargs).map(lambda spec: spec.build())


__all__ = ["BatchSpec", "PADDINGS", "PREDICTION_SCALES", "PredictionSpec", "THRESHOLD_DELTA", "TIES",
           "batch_specs", "batches", "prediction_specs", "predictions"]

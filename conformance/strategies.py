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
With `vary_shapes=True` (the model checks): W drawn apart from the configuration's, slot
counts past the paper's with present slots at high indices, B equal to K, N, L or W, frames
not centred on the target; `constructed_batch_specs` builds each of those rare shapes.

Predictions (`PredictionSpec`): exact ties planted on demand (FDE, duplicates, probability,
all, and at the top-K cut), best FDEs exactly at t - 2^-18, t or t + 2^-18 m for a drawn
miss threshold t, probabilities a softmax, unnormalised confidences or with exact zeros,
logit spreads up to 1000, and the loss's alpha and beta drawn with them.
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
    frame: str = "centred"  # one of mmtp.conformance.batches.FRAMES
    slots: str = "anywhere"  # one of mmtp.conformance.batches.SLOTS

    def build(self, config: Config) -> dict[str, np.ndarray]:
        return build_batch(config, batch_size=self.batch_size, num_agents=self.agent_slots,
                           num_lanes=self.lane_slots, waypoints=self.waypoints,
                           agent_padding=self.agent_padding, lane_padding=self.lane_padding,
                           scale=self.scale, partial_histories=self.partial_histories, seed=self.seed,
                           frame=self.frame, slots=self.slots)

    def replace(self, **changes) -> "BatchSpec":
        return BatchSpec(**{**asdict(self), **changes})


@st.composite
def batch_specs(draw, config: Config, *, min_batch_size: int = 1, max_batch_size: int = 4,
                min_neighbours: int = 0, max_neighbours: int = 10, min_lanes: int = 0, max_lanes: int = 40,
                waypoints: int | None = None, scales=_SCALE_CHOICES, paddings=PADDINGS,
                vary_shapes: bool = False) -> BatchSpec:
    """Specs of valid batches for `config` (see the module docstring).

    With `vary_shapes`, also (each with a fixed probability, so that every run sees them):
    W independent of the configuration (1, one fewer, two more), slot counts past the
    paper's (11 to 14 neighbours, 41 to 48 lanes) with the present slots at high indices,
    a size that coincides with the batch size (B = K, or N, L or W set to B), and a frame
    that is not centred on the target.
    """
    scales = tuple(scales)
    unknown = sorted(set(scales) - set(SCALES))
    if unknown:
        raise ValueError(f"scales: unknown {unknown}; known are {SCALES}")
    w = config.waypoints_per_lane if waypoints is None else waypoints
    frame, slots = "centred", "anywhere"
    if vary_shapes and waypoints is None:
        w = draw(st.sampled_from((w, w, 1, max(1, w - 1), w + 2)))
    if vary_shapes and draw(st.integers(0, 3)) == 3:  # 1 in 4; shrinks towards the paper's sizes
        neighbours, lanes, slots = draw(st.integers(11, 14)), draw(st.integers(41, 48)), "high"
    else:
        neighbours, lanes = draw(st.integers(min_neighbours, max_neighbours)), draw(st.integers(min_lanes, max_lanes))
    batch_size = draw(st.integers(min_batch_size, max_batch_size))
    if vary_shapes:
        coincide = draw(st.sampled_from(("none", "none", "modes", "agents", "lanes", "waypoints")))
        if coincide == "modes":
            batch_size = config.num_modes
        elif coincide == "agents" and batch_size >= 1 + min_neighbours:
            neighbours = batch_size - 1
        elif coincide == "lanes" and batch_size >= min_lanes:
            lanes = batch_size
        elif coincide == "waypoints" and waypoints is None:
            w = batch_size
        frame = draw(st.sampled_from(("centred", "centred", "moved")))
    return BatchSpec(
        batch_size=batch_size,
        agent_slots=1 + neighbours,
        lane_slots=lanes,
        waypoints=w,
        agent_padding=draw(st.sampled_from(paddings)),
        lane_padding=draw(st.sampled_from(paddings)),
        scale=draw(st.sampled_from(scales)),
        partial_histories=draw(st.booleans()),
        seed=draw(st.integers(0, 2**32 - 1)),
        frame=frame,
        slots=slots,
    )


def constructed_batch_specs(config: Config, scales=("realistic",)) -> list[BatchSpec]:
    """The rare shapes, built rather than hoped for (the explicit examples of the model checks):
    B equal to K, N, L and W; W = 1 and W past the configuration's; slot counts past the
    paper's with only high-index slots present; a frame not centred on the target."""
    k, w = config.num_modes, config.waypoints_per_lane
    base = BatchSpec(batch_size=k, agent_slots=4, lane_slots=5, waypoints=w, agent_padding=0.3, lane_padding=0.3,
                     scale=scales[0], partial_histories=True, seed=11)
    return [
        base,  # B = K
        base.replace(batch_size=3, agent_slots=3, lane_slots=3, waypoints=3, seed=12),  # B = N = L = W
        base.replace(batch_size=2, waypoints=1, seed=13),
        base.replace(batch_size=2, waypoints=w + 3, seed=14),
        base.replace(batch_size=2, agent_slots=15, lane_slots=45, slots="high", seed=15),
        base.replace(batch_size=2, frame="moved", seed=16),
    ]


def batches(config: Config, **kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Valid batches (dicts of arrays, with a "future") for `config`; keywords as `batch_specs`."""
    return batch_specs(config, **kwargs).map(lambda spec: spec.build(config))


# ---- predictions, for the loss and the metrics ------------------------------------------------

PREDICTION_SCALES = ("realistic", "tiny", "far")
TIES = ("none", "fde", "probability", "duplicate", "all", "cut")
CONFIDENCES = ("softmax", "unnormalised", "zeros")
MISS_THRESHOLDS = (2.0, 0.5, 1.0, 1.5, 3.0, 4.0)  # on a 1/4 grid: t +- 2^-18 exact in float32
LOGIT_SCALES = (1.0, 1.0, 1.0, 100.0, 1000.0)
ALPHAS = (0.5, 0.0, 0.3, 1.0, 2.5)
BETAS = (1.0, 0.01, 0.1, 0.5, 3.0, 30.0)  # smooth-L1's beta, far from 1 both ways
_PREDICTION_SCALE_FACTOR = {"realistic": 1.0, "tiny": 1e-3, "far": 100.0}
THRESHOLD_DELTA = 2.0**-18  # exact next to 2.0 in float32 and float64, 16 float32 ulps away


@dataclass(frozen=True)
class PredictionSpec:
    batch_size: int
    num_modes: int  # M
    steps: int  # T
    scale: str  # one of PREDICTION_SCALES
    ties: str  # one of TIES: which exact ties to plant
    near_threshold: bool  # put each sample's best FDE at t - d, t or t + d exactly (d = 2^-18)
    seed: int
    miss_threshold: float = 2.0  # t, one of MISS_THRESHOLDS
    confidences: str = "softmax"  # one of CONFIDENCES: what "probabilities" holds
    logit_scale: float = 1.0  # scores times this (spreads of 100 to 1000 with LOGIT_SCALES)
    k: int = 6  # the K at whose cut "cut" ties are planted (the metrics' k)
    alpha: float = 0.5  # the loss's arguments, drawn with the predictions (ALPHAS, BETAS)
    beta: float = 1.0

    def build(self) -> dict[str, np.ndarray]:
        """{"trajectories" (B, M, T, 2), "scores" (B, M), "probabilities" (B, M), "future" (B, T, 2)}.

        "probabilities" is softmax(scores) ("softmax"), non-negative confidences in [0, 1]
        that do not sum to one ("unnormalised"), or those with exact zeros in some modes,
        never all ("zeros"). Ties "cut": with M > k >= 1, the k-th and (k+1)-th ranked
        probabilities are equal, and a second tied group sits elsewhere in the ranking where
        M allows, so that pruning to the top k must break a tie by submitted order.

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
        scores = rng.normal(0.0, 2.0, (b, m)) * self.logit_scale
        threshold = self.miss_threshold
        if self.near_threshold:
            # the future's end on a 1/4 grid near 0, so that end +- 2 (+- d) is exact in float32
            end = np.round(rng.uniform(-1.5, 1.5, (b, 2)) * 4) / 4
            future[:, -1] = end
            offsets = rng.choice([threshold - THRESHOLD_DELTA, threshold, threshold + THRESHOLD_DELTA], size=b)
            axis = rng.integers(0, 2, b)
            sign = rng.choice([-1.0, 1.0], size=b)
            for i in range(b):
                away = rng.normal(0.0, 1.0, (m, 2))
                away = (threshold + 1.0) * away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9)
                trajectories[i, :, -1] = end[i] + np.round(away * 4) / 4  # others >= ~2.9 m away
                final = end[i].copy()
                final[axis[i]] += sign[i] * offsets[i]
                trajectories[i, rng.integers(0, m), -1] = final
        probabilities = softmax(scores, axis=-1)
        if self.confidences != "softmax":
            probabilities = rng.uniform(0.05, 1.0, (b, m))
            if self.confidences == "zeros" and m >= 2:
                zero = rng.random((b, m)) < 0.4
                zero[np.arange(b), rng.integers(0, m, b)] = False  # never all
                probabilities[zero] = 0.0
        if self.ties == "cut" and m > self.k >= 1:
            probabilities = _cut_ties(rng, b, m, self.k)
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
                if self.ties in ("probability", "all"):
                    if self.confidences == "softmax":
                        probabilities[i] = softmax(scores[i])
                    elif self.ties == "all":
                        probabilities[i, :] = probabilities[i, a]
                    else:
                        probabilities[i, c] = probabilities[i, a]
        probabilities[~np.any(probabilities > 0, axis=1)] = 1.0  # a tie with a zero made a row all zero
        return {"trajectories": trajectories, "scores": scores, "probabilities": probabilities, "future": future}

    def replace(self, **changes) -> "PredictionSpec":
        return PredictionSpec(**{**asdict(self), **changes})


def _cut_ties(rng: np.random.Generator, b: int, m: int, k: int) -> np.ndarray:
    """Probabilities (B, M) whose ranks k and k + 1 (1-based) are tied, plus a second tied pair
    (ranks 1-2 or k+2 - k+3 where M allows), the values placed on modes in random order."""
    out = np.zeros((b, m))
    for i in range(b):
        levels = np.sort(rng.uniform(0.05, 1.0, m))[::-1].copy()  # descending, distinct
        levels[k] = levels[k - 1]  # ranks k and k + 1 tie at the cut
        if k + 3 <= m:
            levels[k + 2] = levels[k + 1]
        elif k >= 3:
            levels[1] = levels[0]
        out[i] = levels[rng.permutation(m)]
    return out / out.sum(axis=1, keepdims=True)


@st.composite
def prediction_specs(draw, *, min_batch_size: int = 1, max_batch_size: int = 4, min_modes: int = 1,
                     max_modes: int = 8, min_steps: int = 1, max_steps: int = 30, scales=PREDICTION_SCALES,
                     ties=TIES, near_threshold=None, thresholds=(2.0,), confidences=("softmax",),
                     logit_scales=(1.0,), k=6, alphas=(0.5,), betas=(1.0,)) -> PredictionSpec:
    """Specs of predictions and ground truths; `near_threshold` None draws it, True/False fixes it;
    the miss threshold, the kind of confidences and the logit scale are drawn from the given
    choices (MISS_THRESHOLDS, CONFIDENCES, LOGIT_SCALES list them all); `k` is the metrics' K
    ("cut" ties are planted at it)."""
    return PredictionSpec(
        batch_size=draw(st.integers(min_batch_size, max_batch_size)),
        num_modes=draw(st.integers(min_modes, max_modes)),
        steps=draw(st.integers(min_steps, max_steps)),
        scale=draw(st.sampled_from(tuple(scales))),
        ties=draw(st.sampled_from(tuple(ties))),
        near_threshold=draw(st.booleans()) if near_threshold is None else bool(near_threshold),
        seed=draw(st.integers(0, 2**32 - 1)),
        miss_threshold=draw(st.sampled_from(tuple(thresholds))),
        confidences=draw(st.sampled_from(tuple(confidences))),
        logit_scale=draw(st.sampled_from(tuple(logit_scales))),
        k=k,
        alpha=draw(st.sampled_from(tuple(alphas))),
        beta=draw(st.sampled_from(tuple(betas))),
    )


def predictions(**kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Predictions with ground truth (dicts of arrays); keywords as `prediction_specs`."""
    return prediction_specs(**kwargs).map(lambda spec: spec.build())


__all__ = ["ALPHAS", "BETAS", "BatchSpec", "CONFIDENCES", "LOGIT_SCALES", "MISS_THRESHOLDS", "PADDINGS", "constructed_batch_specs", "PREDICTION_SCALES", "PredictionSpec", "THRESHOLD_DELTA", "TIES",
           "batch_specs", "batches", "prediction_specs", "predictions"]

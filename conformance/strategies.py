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

import contextlib
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np
from hypothesis import strategies as st

from mmtp.spec import Config, domains
from mmtp.spec.domains import (ANGLE_CONVENTIONS, ATTRIBUTE_VALUES, CONFIG_FIELDS, DIMENSIONS, HISTORY_GAPS, INPUT_DTYPES,
                               INT_DTYPES, LAYOUTS, MODEL_FIELDS, REAL_DTYPES, SLOT_PATTERNS, arrange, as_dtype,
                               value_key)
from mmtp.reference.layers import softmax

from .batches import SCALES, build_batch

# The first entry of each sampled list is where hypothesis shrinks to.
PADDINGS = (0.3, 0.0, 0.6, 1.0)
_SCALE_CHOICES = ("realistic", "realistic", "realistic", "tiny", "zero", "far")


# ---- what was drawn: the counts behind `mmtp conform --stats` and the domain-coverage test ----------

class Drawn:
    """Counts of 'dimension=value' (`mmtp.spec.domains.DIMENSIONS`) over the examples built, apart for
    the examples hypothesis generated ("drawn") and the explicit, constructed ones ("constructed")."""

    def __init__(self) -> None:
        self.counts = {"drawn": Counter(), "constructed": Counter()}
        self.phase = "drawn"

    def record(self, dimension: str, value) -> None:
        self.counts[self.phase][f"{dimension}={value_key(value)}"] += 1

    @contextlib.contextmanager
    def phase_of(self, phase: str):
        before, self.phase = self.phase, phase
        try:
            yield
        finally:
            self.phase = before

    def reset(self) -> None:
        self.__init__()

    def snapshot(self) -> dict[str, dict[str, int]]:
        return {phase: dict(sorted(c.items())) for phase, c in self.counts.items()}


DRAWN = Drawn()
record = DRAWN.record
OFFERED: dict[str, set[str]] = {}
"""{dimension: the values a strategy offered hypothesis for it}: every draw of a declared dimension
goes through `choice`, so a test can see that each is drawn from all of its declared values."""


def choice(draw, dimension: str, values=None, canonical: bool = False):
    """Draw a value of `dimension` (`mmtp.spec.domains.DIMENSIONS`): from all its declared values, or
    from `values` where a check restricts them; with `canonical`, None (the canonical form) half the time."""
    values = tuple(DIMENSIONS[dimension].values if values is None else values)
    OFFERED.setdefault(dimension, set()).update(value_key(v) for v in values)
    return draw(st.sampled_from(((None,) * len(values) if canonical else ()) + values))


def _pairs(value) -> dict:
    return dict(value) if value else {}


@dataclass(frozen=True)
class BatchSpec:
    batch_size: int
    agent_slots: int  # N, the target included
    lane_slots: int  # L, may be 0
    waypoints: int  # W
    agent_padding: float  # probability that a neighbour slot is padded (agent_pattern "random")
    lane_padding: float  # probability that a lane slot is padded (lane_pattern "random")
    scale: str  # one of mmtp.conformance.batches.SCALES
    partial_histories: bool  # gaps in the histories (of the kind `gaps` names)
    seed: int
    frame: str = "centred"  # one of mmtp.conformance.batches.FRAMES
    slots: str = "anywhere"  # one of mmtp.conformance.batches.SLOTS
    gaps: str = "leading"  # one of mmtp.spec.domains.HISTORY_GAPS
    agent_pattern: str = "random"  # domains.SLOT_PATTERNS, for the neighbour slots
    lane_pattern: str = "random"  # domains.SLOT_PATTERNS
    headings: str = "wrapped"  # domains.ANGLE_CONVENTIONS
    directions: str = "wrapped"  # domains.ANGLE_CONVENTIONS, of the lanes
    attributes: str = "any"  # domains.ATTRIBUTE_VALUES
    dtypes: tuple = ()  # ((input name, dtype name), ...) where not the canonical float64 / int64 / bool
    layouts: tuple = ()  # ((input name, layout), ...) where not "C" (domains.LAYOUTS)

    def build(self, config: Config) -> dict[str, np.ndarray]:
        batch = build_batch(config, batch_size=self.batch_size, num_agents=self.agent_slots,
                            num_lanes=self.lane_slots, waypoints=self.waypoints,
                            agent_padding=self.agent_padding, lane_padding=self.lane_padding,
                            scale=self.scale, partial_histories=self.partial_histories, seed=self.seed,
                            frame=self.frame, slots=self.slots, gaps=self.gaps, agent_pattern=self.agent_pattern,
                            lane_pattern=self.lane_pattern, headings=self.headings, directions=self.directions,
                            attributes=self.attributes)
        dtypes, layouts = _pairs(self.dtypes), _pairs(self.layouts)
        out = {}
        for key, a in batch.items():
            if key in dtypes:
                a = as_dtype(a, dtypes[key])
            out[key] = arrange(a, layouts[key]) if key in layouts else a
        self._record(config, dtypes, layouts)
        return out

    def _record(self, config: Config, dtypes: dict, layouts: dict) -> None:
        canonical = {"agents": "float64", "lanes": "float64", "future": "float64", "lane_attributes": "int64"}
        for key, dtype in canonical.items():
            record(f"{key}.dtype", dtypes.get(key, dtype))
        for key in INPUT_DTYPES:
            record(f"{key}.layout", layouts.get(key, "C"))
        record("agents.history_gaps", self.gaps if self.partial_histories else "none")
        if self.scale != "zero":
            if config.agent_state_dim > 4:
                record("agents.angles", self.headings)
            if config.waypoint_dim > 2 and self.lane_slots:
                record("lanes.angles", self.directions)
        if self.agent_slots > 1:
            record("agents_mask.pattern", self.agent_pattern)
        if self.lane_slots:
            record("lanes_mask.pattern", self.lane_pattern)
            record("lane_attributes.values", self.attributes)
        record("batch.scale", self.scale)
        record("batch.frame", self.frame)
        for case in shape_cases(self, config):
            record("batch.shape", case)

    def replace(self, **changes) -> "BatchSpec":
        return BatchSpec(**{**asdict(self), **changes})


def shape_cases(spec: BatchSpec, config: Config) -> list[str]:
    """The `domains.BATCH_SHAPES` a spec's sizes fall under."""
    b, n, l, w = spec.batch_size, spec.agent_slots, spec.lane_slots, spec.waypoints
    cases = [name for name, hit in (
        ("target_alone", n == 1), ("no_lanes", l == 0), ("one_waypoint", w == 1),
        ("more_waypoints", w > config.waypoints_per_lane), ("past_paper", n > 11 or l > 40),
        ("coinciding", b == config.num_modes or b in (n, l, w))) if hit]
    return cases or ["typical"]


def _forms_table(size: int = 64) -> list[tuple[tuple, tuple]]:
    """(dtypes, layouts) combinations of a BatchSpec: entry 0 the canonical forms, entry i gives input
    j (in a fixed order) a non-canonical dtype and layout where bit j of i is set, the value cycling
    through everything the contract admits, so that the table holds every value of every input."""
    dtype_keys, layout_keys = ("agents", "lanes", "future", "lane_attributes"), tuple(INPUT_DTYPES)
    table = []
    for i in range(size):
        dtypes = tuple((key, (INT_DTYPES if key == "lane_attributes" else REAL_DTYPES)[
            (i + 3 * j) % len(INT_DTYPES if key == "lane_attributes" else REAL_DTYPES)])
            for j, key in enumerate(dtype_keys) if (i >> j) & 1)
        layouts = tuple((key, LAYOUTS[(i + j) % len(LAYOUTS)]) for j, key in enumerate(layout_keys)
                        if (i >> (j % 6)) & 1 and (i + j) % 3)
        table.append((dtypes, layouts))
    return table


FORMS = _forms_table()


def _forms(draw) -> tuple[tuple, tuple]:
    """(dtypes, layouts) of a BatchSpec: one draw into FORMS (hypothesis shrinks to entry 0, the
    canonical forms); what FORMS offers is noted for each input's dtype and layout dimension."""
    for key in INPUT_DTYPES:
        for kind, index in (("dtype", 0), ("layout", 1)):
            if f"{key}.{kind}" in DIMENSIONS:
                OFFERED.setdefault(f"{key}.{kind}", set()).update(
                    value_key(v) for entry in FORMS for k, v in entry[index] if k == key)
    return FORMS[draw(st.integers(0, len(FORMS) - 1))]


@st.composite
def batch_specs(draw, config: Config, *, min_batch_size: int = 1, max_batch_size: int = 4,
                min_neighbours: int = 0, max_neighbours: int = 10, min_lanes: int = 0, max_lanes: int = 40,
                waypoints: int | None = None, scales=_SCALE_CHOICES, paddings=PADDINGS,
                vary_shapes: bool = False, forms: bool = True) -> BatchSpec:
    """Specs of valid batches for `config` (see the module docstring).

    With `vary_shapes`, also (each with a fixed probability, so that every run sees them):
    W independent of the configuration (1, one fewer, two more), slot counts past the
    paper's (11 to 14 neighbours, 41 to 48 lanes) with the present slots at high indices,
    a size that coincides with the batch size (B = K, or N, L or W set to B), and a frame
    that is not centred on the target.

    Every other dimension of `mmtp.spec.domains` is drawn too: history gaps anywhere, slot
    patterns, angle conventions, attribute values, and (with `forms`, the default) dtypes and
    memory layouts other than the canonical ones.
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
        frame = choice(draw, "batch.frame")
    dtypes, layouts = _forms(draw) if forms else ((), ())
    agent_pattern = choice(draw, "agents_mask.pattern")
    lane_pattern = choice(draw, "lanes_mask.pattern")
    gaps = choice(draw, "agents.history_gaps", HISTORY_GAPS[1:] + HISTORY_GAPS[:1])  # shrinks to "leading"
    if lane_pattern == "none_present" and min_lanes > 0:
        lane_pattern = "random"  # a check that needs a lane slot may still have every one padded (padding 1.0)
    return BatchSpec(
        batch_size=batch_size,
        agent_slots=1 + neighbours,
        lane_slots=lanes,
        waypoints=w,
        agent_padding=draw(st.sampled_from(paddings)),
        lane_padding=draw(st.sampled_from(paddings)),
        scale=choice(draw, "batch.scale", scales),
        partial_histories=gaps != "none",
        seed=draw(st.integers(0, 2**32 - 1)),
        frame=frame,
        slots=slots,
        gaps="leading" if gaps == "none" else gaps,
        agent_pattern=agent_pattern,
        lane_pattern=lane_pattern,
        headings=choice(draw, "agents.angles"),
        directions=choice(draw, "lanes.angles"),
        attributes=choice(draw, "lane_attributes.values"),
        dtypes=dtypes,
        layouts=layouts,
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


def domain_batch_specs(config: Config, scales=("realistic", "tiny")) -> list[BatchSpec]:
    """Every value of every batch dimension of `mmtp.spec.domains`, constructed (a covering set:
    spec i takes the i-th value of each dimension, cyclically), so that no verdict depends on a
    draw: each admitted dtype and layout of every input, every history gap pattern, slot
    pattern, angle convention and attribute case."""
    float_keys, n = ("agents", "lanes", "future"), max(len(REAL_DTYPES), len(LAYOUTS), len(HISTORY_GAPS))
    specs = []
    for i in range(n):
        dtypes = tuple((key, REAL_DTYPES[(i + 4 * j) % len(REAL_DTYPES)]) for j, key in enumerate(float_keys))
        dtypes += (("lane_attributes", INT_DTYPES[i % len(INT_DTYPES)]),)
        layouts = tuple((key, LAYOUTS[(i + j) % len(LAYOUTS)]) for j, key in enumerate(INPUT_DTYPES))
        specs.append(BatchSpec(
            batch_size=2 + i % 2, agent_slots=5, lane_slots=5, waypoints=config.waypoints_per_lane,
            agent_padding=0.3, lane_padding=0.3, scale=scales[i % len(scales)], partial_histories=True,
            seed=100 + i, frame=("centred", "moved")[i % 2], gaps=HISTORY_GAPS[i % len(HISTORY_GAPS)],
            agent_pattern=SLOT_PATTERNS[i % len(SLOT_PATTERNS)], lane_pattern=SLOT_PATTERNS[(i + 2) % len(SLOT_PATTERNS)],
            headings=ANGLE_CONVENTIONS[i % 3], directions=ANGLE_CONVENTIONS[(i + 1) % 3],
            attributes=ATTRIBUTE_VALUES[i % 3], dtypes=dtypes, layouts=layouts))
    return specs


def writable(batch: dict) -> dict[str, np.ndarray]:
    """A copy of `batch` a check may write to: each array in its layout, writeable."""
    out = {}
    for key, a in batch.items():
        copy = domains.copy_in_layout(a)
        if not copy.flags.writeable:
            copy = np.array(copy)
        out[key] = copy
    return out


def batches(config: Config, **kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Valid batches (dicts of arrays, with a "future") for `config`; keywords as `batch_specs`."""
    return batch_specs(config, **kwargs).map(lambda spec: spec.build(config))


# ---- configurations ---------------------------------------------------------------------------------

def constructed_configs(base: Config) -> list[Config]:
    """`base` with every field the model reads set to its second probe, and to its third
    (`mmtp.spec.domains.CONFIG_FIELDS`): two configurations in which every such field differs
    from the small configuration's (layer_norm_eps, the lane attribute classes, the state and
    waypoint widths, decoder depths, a kernel as long as the history, one mode, one head, ...)."""
    return [base.replace(**{name: CONFIG_FIELDS[name].probes[i] for name in MODEL_FIELDS}) for i in (1, 2)]


@st.composite
def configs(draw, base: Config) -> Config:
    """`base` with each field the model reads drawn from its probes (a kernel no longer than the history)."""
    values = {name: choice(draw, f"config.{name}") for name in MODEL_FIELDS}
    if values["conv_kernel"] > values["history_steps"]:
        values["conv_kernel"] = values["history_steps"]
    return base.replace(**values)


def record_config(config: Config) -> None:
    for name in MODEL_FIELDS:
        record(f"config.{name}", getattr(config, name))


# ---- predictions, for the loss and the metrics ------------------------------------------------

PREDICTION_SCALES = domains.PREDICTION_SCALES
TIES = domains.TIES
CONFIDENCES = domains.CONFIDENCES
MISS_THRESHOLDS = domains.MISS_THRESHOLDS  # on a 1/4 grid: t +- 2^-18 exact in float32
LOGIT_SCALES = (1.0, 1.0) + domains.LOGIT_SCALES  # weighted towards 1
ALPHAS = domains.ALPHAS
BETAS = domains.BETAS  # smooth-L1's beta, far from 1 both ways
_PREDICTION_SCALE_FACTOR = {"realistic": 1.0, "tiny": 1e-3, "far": 100.0, "kilometres": 1.0}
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
    mode_order: str = "as_drawn"  # domains.MODE_ORDERS
    sample_order: str = "as_drawn"  # domains.SAMPLE_ORDERS
    dtype: str = "float64"  # domains.PREDICTION_DTYPES: of trajectories, future and scores as handed over
    layout: str = "C"  # domains.LAYOUTS, of every array handed over
    number_type: str = "python"  # domains.NUMBER_TYPES: of alpha, beta, k and the miss threshold

    def number(self, name: str):
        """The scalar argument `name` ("alpha", "beta", "k", "miss_threshold") as it is handed over."""
        return domains.as_number_type(getattr(self, name), self.number_type)

    def build(self) -> dict[str, np.ndarray]:
        """{"trajectories" (B, M, T, 2), "scores" (B, M), "probabilities" (B, M), "future" (B, T, 2)}, float64.

        "probabilities" is softmax(scores) ("softmax"), non-negative confidences in [0, 1]
        that do not sum to one ("unnormalised"), or those with exact zeros in some modes,
        never all ("zeros"), one mode at 1 and the others 0 ("one_hot"), all equal ("uniform").
        Ties "cut": with M > k >= 1, the k-th and (k+1)-th ranked
        probabilities are equal, and a second tied group sits elsewhere in the ranking where
        M allows, so that pruning to the top k must break a tie by submitted order.

        Ties are exact in float32 and float64: "fde" gives two modes the same final point
        (different paths, so different ADEs), "duplicate" two identical modes, "probability"
        two modes the same score, "all" every mode the same final point and score. Scale
        "kilometres" moves every mode 800 m to 3 km away from the ground truth (FDEs past
        745 m, where exp(-FDE) underflows in float64). The modes and samples are then put in
        `mode_order` and `sample_order`. `handed` gives them in `dtype` and `layout`.
        """
        rng = np.random.default_rng(self.seed)
        b, m, t = self.batch_size, self.num_modes, self.steps
        f = _PREDICTION_SCALE_FACTOR[self.scale]
        start = rng.uniform(-50.0, 50.0, (b, 1, 2))
        future = start + np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)  # [B, T, 2]
        spread = rng.uniform(0.3, 4.0, (b, m, 1, 1)) * np.linspace(0.1, 1.0, t)[None, None, :, None]
        trajectories = future[:, None] + spread * rng.normal(0.0, 1.0, (b, m, t, 2))  # [B, M, T, 2]
        future, trajectories = future * f, trajectories * f
        extra = np.random.default_rng([self.seed, 7])  # the stream of the newer dimensions
        if self.scale == "kilometres":
            away = extra.normal(0.0, 1.0, (b, m, 1, 2))
            away *= extra.uniform(800.0, 3000.0, (b, m, 1, 1)) / np.linalg.norm(away, axis=-1, keepdims=True)
            trajectories = trajectories + away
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
        if self.confidences in ("unnormalised", "zeros"):
            probabilities = rng.uniform(0.05, 1.0, (b, m))
            if self.confidences == "zeros" and m >= 2:
                zero = rng.random((b, m)) < 0.4
                zero[np.arange(b), rng.integers(0, m, b)] = False  # never all
                probabilities[zero] = 0.0
        elif self.confidences == "one_hot":
            probabilities = np.zeros((b, m))
            probabilities[np.arange(b), extra.integers(0, m, b)] = 1.0
        elif self.confidences == "uniform":
            probabilities = np.full((b, m), extra.choice([1.0 / m, 0.5, 1.0]))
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
        out = {"trajectories": trajectories, "scores": scores, "probabilities": probabilities, "future": future}
        out = _reorder(out, self.mode_order, self.sample_order)
        self._record()
        return out

    def _record(self) -> None:
        for name in ("scale", "ties", "confidences", "logit_scale", "mode_order", "sample_order", "near_threshold"):
            record(f"predictions.{name}", getattr(self, name))

    def handed(self, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """`arrays` (float64, already rounded to the implementation's precision) as an implementation
        is handed them: trajectories, future and scores in `dtype` (probabilities in it where it is a
        float dtype, else float64), every array in `layout`. The values are those `arrays` hold after
        that rounding (the brute force reads the handed arrays too)."""
        out = {}
        for key, a in arrays.items():
            dtype = self.dtype
            if key == "probabilities" and np.dtype(dtype).kind != "f":
                dtype = "float64"
            out[key] = arrange(as_dtype(a, dtype), self.layout)
        record("predictions.dtype", self.dtype)
        record("predictions.layout", self.layout)
        return out

    def replace(self, **changes) -> "PredictionSpec":
        return PredictionSpec(**{**asdict(self), **changes})


def _reorder(arrays: dict[str, np.ndarray], mode_order: str, sample_order: str) -> dict[str, np.ndarray]:
    """The modes in `mode_order` (`domains.MODE_ORDERS`), the samples in `sample_order`."""
    p = arrays["probabilities"]
    b, m = p.shape
    if mode_order == "by_probability":
        order = np.argsort(-p, axis=1, kind="stable")
    elif mode_order == "reversed":
        order = np.broadcast_to(np.arange(m)[::-1], (b, m))
    else:
        order = np.broadcast_to(np.arange(m), (b, m))
    rows = np.arange(b)[:, None]
    out = {k: (v[rows, order] if k != "future" else v) for k, v in arrays.items()}
    if sample_order == "reversed":
        out = {k: v[::-1].copy() for k, v in out.items()}
    return out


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
                     logit_scales=(1.0,), k=6, alphas=(0.5,), betas=(1.0,), forms=True) -> PredictionSpec:
    """Specs of predictions and ground truths; `near_threshold` None draws it, True/False fixes it;
    the miss threshold, the kind of confidences and the logit scale are drawn from the given
    choices (MISS_THRESHOLDS, CONFIDENCES, LOGIT_SCALES list them all); `k` is the metrics' K
    ("cut" ties are planted at it). The order of modes and samples, the dtype and layout of the
    arrays (with `forms`) and the type of the scalar arguments are drawn too."""
    return PredictionSpec(
        batch_size=draw(st.integers(min_batch_size, max_batch_size)),
        num_modes=draw(st.integers(min_modes, max_modes)),
        steps=draw(st.integers(min_steps, max_steps)),
        scale=choice(draw, "predictions.scale", scales),
        ties=choice(draw, "predictions.ties", ties),
        near_threshold=choice(draw, "predictions.near_threshold") if near_threshold is None else bool(near_threshold),
        seed=draw(st.integers(0, 2**32 - 1)),
        miss_threshold=choice(draw, "metrics.miss_threshold", thresholds),
        confidences=choice(draw, "predictions.confidences", confidences),
        logit_scale=choice(draw, "predictions.logit_scale", logit_scales),
        k=k,
        alpha=choice(draw, "loss.alpha", alphas),
        beta=choice(draw, "loss.beta", betas),
        mode_order=choice(draw, "predictions.mode_order"),
        sample_order=choice(draw, "predictions.sample_order"),
        dtype=(choice(draw, "predictions.dtype", canonical=True) or "float64") if forms else "float64",
        layout=(choice(draw, "predictions.layout", canonical=True) or "C") if forms else "C",
        number_type=choice(draw, "arguments.number_type"),
    )


def predictions(**kwargs) -> st.SearchStrategy[dict[str, np.ndarray]]:
    """Predictions with ground truth (dicts of arrays); keywords as `prediction_specs`."""
    return prediction_specs(**kwargs).map(lambda spec: spec.build())


__all__ = ["ALPHAS", "BETAS", "BatchSpec", "CONFIDENCES", "DRAWN", "Drawn", "OFFERED", "choice", "LOGIT_SCALES", "MISS_THRESHOLDS", "PADDINGS",
           "PREDICTION_SCALES", "PredictionSpec", "THRESHOLD_DELTA", "TIES", "batch_specs", "batches", "configs",
           "constructed_batch_specs", "constructed_configs", "domain_batch_specs", "prediction_specs", "predictions",
           "record", "record_config", "shape_cases", "writable"]

"""The domain of the contract: what every input, argument and configuration field admits.

The checks (`batch.validate_batch`, `arguments`, `Config`) refuse what lies outside it; an
implementation must accept everything inside it and agree with the reference there. This
module declares that domain once, as data, so that the conformance suite can draw all of
it (`mmtp.conformance.strategies` is generated from these declarations, in the way
array-api-tests derives its strategies from the standard's signatures) and measure that it
did:

    Dimension(name, values, doc)    one way in which valid inputs differ, with every case the
                                    contract admits (categories of it where it is continuous)
    DIMENSIONS                      all of them by name; the suite counts what it draws of each
                                    value (`mmtp conform --stats`) and a test fails when a
                                    declared value is never drawn in the CI profile
    INPUT_DTYPES, LAYOUTS           the dtypes each array may have, the memory layouts any array
                                    may arrive in
    arrange / copy_in_layout        how each layout is made, and a private copy that keeps one
    missing_steps, present_slots,   how a history gap pattern, a slot pattern and an angle
    represent_angles                convention are made
    CONFIG_FIELDS                   each Config field's rule (`Config` checks it), the parts of
                                    the program that read it, and the values the suite sets it to

NumPy only, like the rest of the contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .arguments import CONVENTIONS


@dataclass(frozen=True)
class Dimension:
    """A way in which valid inputs differ: every value in `values` is admitted by the contract,
    and the conformance suite's CI profile draws each of them."""

    name: str
    values: tuple
    doc: str


# ---- dtypes and layouts ------------------------------------------------------------------------

FLOAT_DTYPES = ("float64", "float32", "float16")
INT_DTYPES = ("int64", "int32", "int16", "int8", "uint64", "uint32", "uint16", "uint8")
REAL_DTYPES = FLOAT_DTYPES + INT_DTYPES
"""The dtypes of a real-valued array the contract accepts: IEEE floats of at most 64 bits and
integers of at most 64 bits. Wider types (NumPy's longdouble) are refused: no array library
an implementation is written in (torch, ONNX, JAX, TensorFlow) holds them."""

INPUT_DTYPES = {
    "agents": REAL_DTYPES,  # integer coordinates are real numbers too
    "agents_mask": ("bool",),
    "lanes": REAL_DTYPES,
    "lane_attributes": INT_DTYPES,  # unsigned ones cannot hold -1 (unknown); they are admitted all the same
    "lanes_mask": ("bool",),
    "future": REAL_DTYPES,
}
PREDICTION_DTYPES = ("float64", "float32", "float16", "int64", "int32")
"""The dtypes the suite draws for trajectories, futures and scores (every one of REAL_DTYPES is
admitted; these are the distinct cases: both float widths below float64, and integers)."""


def accepted_dtype(name: str, dtype, accepted=REAL_DTYPES) -> None:
    """Refuse a dtype outside `accepted` (REAL_DTYPES by default), naming the array `name`."""
    dtype = np.dtype(dtype)
    if dtype.name not in accepted:
        raise ValueError(f"{name}: dtype {dtype} is not accepted; expected one of {', '.join(accepted)}")


LAYOUTS = ("C", "F", "strided", "reversed", "readonly")
"""Memory layouts any array may arrive in; an implementation reads values, not buffers:

    C         C-contiguous (NumPy's default)
    F         Fortran-contiguous (axes reversed in memory)
    strided   not contiguous: every other element of a buffer twice as long on the last axis
    reversed  negative strides on every axis (a view of a reversed copy)
    readonly  C-contiguous and not writeable (an implementation must never write to its inputs)
"""


def arrange(a, layout: str) -> np.ndarray:
    """The values of `a` in memory layout `layout` (one of LAYOUTS)."""
    a = np.asarray(a)
    if layout == "C":
        return np.ascontiguousarray(a).copy()
    if layout == "F":
        return np.asfortranarray(a).copy(order="F")
    if layout == "strided":
        if a.ndim == 0:
            return a.copy()
        wide = np.zeros(a.shape[:-1] + (2 * a.shape[-1],), dtype=a.dtype)
        wide[..., ::2] = a
        return wide[..., ::2]
    if layout == "reversed":
        axes = tuple(range(a.ndim))
        return np.flip(np.flip(a, axis=axes).copy(), axis=axes)
    if layout == "readonly":
        out = np.ascontiguousarray(a).copy()
        out.flags.writeable = False
        return out
    raise ValueError(f"layout: expected one of {LAYOUTS}, got {layout!r}")


def layout_of(a: np.ndarray) -> str:
    """The name in LAYOUTS that describes `a`'s memory (C-contiguous read-only arrays are "readonly")."""
    if not a.flags.writeable and a.flags.c_contiguous:
        return "readonly"
    if a.flags.c_contiguous:
        return "C"
    if a.flags.f_contiguous:
        return "F"
    if a.ndim and all(s < 0 for s in a.strides if s):
        return "reversed"
    return "strided"


def copy_in_layout(a) -> np.ndarray:
    """A private copy of `a` with the same shape, dtype, strides and writeable flag: what an
    implementation is handed keeps the layout its caller gave it."""
    a = np.asarray(a)
    if a.size == 0 or a.ndim == 0:
        out = a.copy()
    elif a.flags.c_contiguous:
        out = a.copy(order="C")
    elif a.flags.f_contiguous:
        out = a.copy(order="F")
    else:
        low = sum(min(0, (n - 1) * s) for n, s in zip(a.shape, a.strides))
        high = sum(max(0, (n - 1) * s) for n, s in zip(a.shape, a.strides)) + a.itemsize
        buffer = np.zeros((high - low) // a.itemsize, dtype=a.dtype)
        start = buffer[-low // a.itemsize:]
        out = np.lib.stride_tricks.as_strided(start, shape=a.shape, strides=a.strides, writeable=True)
        out[...] = a
    if not a.flags.writeable:
        out.flags.writeable = False
    return out


def as_dtype(a: np.ndarray, dtype: str) -> np.ndarray:
    """`a`'s values in `dtype`: rounded to integers and clipped to an integer dtype's range (so that
    the result is the nearest valid value, never a wrapped one), rounded to a float dtype."""
    dtype = np.dtype(dtype)
    a = np.asarray(a)
    if dtype.kind in "iu":
        info = np.iinfo(dtype)
        with np.errstate(invalid="ignore"):
            return np.clip(np.round(a.astype(np.float64)), float(info.min), float(info.max)).astype(dtype)
    if dtype.kind == "f":
        finfo = np.finfo(dtype)
        return np.clip(a, -float(finfo.max), float(finfo.max)).astype(dtype)
    return a.astype(dtype)


# ---- the model's inputs: the value dimensions of a batch -----------------------------------------

HISTORY_GAPS = ("none", "leading", "middle", "trailing", "scattered", "all")
"""Which steps of a present agent's history may be missing (a missing step is all zeros; the
model has no per-step mask, so any subset is valid): none; the first ones; a run in the middle;
the last ones (the current step included); a scattered subset; every step."""


def missing_steps(pattern: str, steps: int, rng: np.random.Generator) -> np.ndarray:
    """(steps,) bool, True where the step is missing, for the gap pattern `pattern`."""
    out = np.zeros(steps, dtype=bool)
    if pattern == "none" or (steps < 2 and pattern != "all"):
        return out
    if pattern == "all":
        out[:] = True
    elif pattern == "leading":
        out[:rng.integers(1, steps)] = True
    elif pattern == "trailing":
        out[steps - rng.integers(1, steps):] = True
    elif pattern == "middle":
        if steps < 3:
            out[0] = True
            return out
        start = rng.integers(1, steps - 1)
        out[start:rng.integers(start + 1, steps)] = True
    elif pattern == "scattered":
        out = rng.random(steps) < 0.4
        out[rng.integers(0, steps)] = False  # not every step
    else:
        raise ValueError(f"history gaps: expected one of {HISTORY_GAPS}, got {pattern!r}")
    return out


SLOT_PATTERNS = ("random", "all_present", "prefix", "suffix", "none_present")
"""Which agent slots (besides the target's, always present) or lane slots may be present: any
subset, drawn as a random subset, all, the first ones (the data's usual order), the last ones
only, or none."""


def present_slots(pattern: str, slots: int, rng: np.random.Generator, padding: float = 0.3) -> np.ndarray:
    """(slots,) bool, True where the slot is present, for the slot pattern `pattern` (`padding`:
    the probability that a slot is padded under "random")."""
    if pattern == "random":
        return rng.random(slots) >= padding
    if pattern == "all_present":
        return np.ones(slots, dtype=bool)
    if pattern == "none_present":
        return np.zeros(slots, dtype=bool)
    if pattern in ("prefix", "suffix"):
        count = int(rng.integers(1, slots + 1)) if slots else 0
        out = np.arange(slots) < count
        return out if pattern == "prefix" else out[::-1].copy()
    raise ValueError(f"slot pattern: expected one of {SLOT_PATTERNS}, got {pattern!r}")


ANGLE_CONVENTIONS = ("wrapped", "boundary", "unwrapped")
"""Headings (agents' state) and lane directions are angles in radians: any finite number, read as
it is (the model wraps nothing). Drawn: in [-pi, pi]; with some exactly +-pi; and with some moved
by a nonzero whole number of turns (2 pi k, |k| <= 3)."""


def represent_angles(angles: np.ndarray, convention: str, rng: np.random.Generator) -> np.ndarray:
    """Angles in [-pi, pi] (any shape), represented under `convention`."""
    a = np.array(angles, dtype=np.float64)
    if convention == "wrapped" or a.size == 0:
        return a
    pick = rng.random(a.shape) < 0.5
    if convention == "boundary":
        return np.where(pick, np.where(rng.random(a.shape) < 0.5, math.pi, -math.pi), a)
    if convention == "unwrapped":
        turns = rng.choice(np.array([-3, -2, -1, 1, 2, 3]), size=a.shape)
        return np.where(pick, a + 2.0 * math.pi * turns, a)
    raise ValueError(f"angles: expected one of {ANGLE_CONVENTIONS}, got {convention!r}")


ATTRIBUTE_VALUES = ("any", "unknown", "top_class")
"""Lane attributes of present lanes: any category or -1 (unknown); every one unknown; every one
at its highest category (C - 1: the edge of the one-hot encoding)."""

BATCH_SCALES = ("realistic", "tiny", "zero", "far")
FRAMES = ("centred", "moved")
BATCH_SHAPES = ("typical", "target_alone", "no_lanes", "one_waypoint", "more_waypoints", "past_paper", "coinciding")
"""B >= 1, N >= 1, L >= 0 and W >= 1 are free: a typical batch; the target alone (N = 1); no lane
slot (L = 0); one waypoint per lane; more waypoints than the configuration's; more slots than
the paper's (N > 11, L > 40); a size equal to another (B = K, or N, L or W equal to B)."""

# ---- predictions, and the arguments of the loss and the metrics -----------------------------------

PREDICTION_SCALES = ("realistic", "tiny", "far", "kilometres")
"""Coordinates of predictions: metres; 1e-3 of that; x100; and every mode more than a kilometre
from the ground truth's end (FDEs past 745 m: exp(-FDE) underflows even in float64, so a soft
target softmax(-FDE) computed without its max-shift is 0 / 0)."""
TIES = ("none", "fde", "probability", "duplicate", "all", "cut")
CONFIDENCES = ("softmax", "unnormalised", "zeros", "one_hot", "uniform")
"""What probabilities hold: a softmax of the scores; confidences in [0, 1] not summing to one;
those with exact zeros (never all); exactly one mode at 1, the others 0; all modes equal."""
MODE_ORDERS = ("as_drawn", "by_probability", "reversed")
"""The order modes arrive in: any. As drawn; sorted by probability, highest first (as av2's reader
hands them); reversed."""
SAMPLE_ORDERS = ("as_drawn", "reversed")
LOGIT_SCALES = (1.0, 100.0, 1000.0)
MISS_THRESHOLDS = (2.0, 0.5, 1.0, 1.5, 3.0, 4.0, 0.0)
"""miss_threshold: any finite number >= 0 (metres); drawn on a 1/4 grid (t +- 2^-18 is exact in
float32) and 0 (every FDE above 0 is a miss)."""
ALPHAS = (0.5, 0.0, 0.3, 1.0, 2.5, 10.0)
"""alpha, the weight of L_traj: any finite number >= 0."""
BETAS = (1.0, 0.01, 0.1, 0.5, 3.0, 30.0)
"""beta, smooth-L1's transition: any finite number > 0, drawn far from 1 both ways."""
KS = (6, 1, 2, 3, 4, 5, 7, 8)
K_RELATIONS = ("M<K", "M=K", "M>K")
NUMBER_TYPES = ("python", "numpy")
"""Scalar arguments (alpha, beta, k, miss_threshold) arrive as Python numbers or NumPy scalars
(np.float32, np.int64, ...): both are numbers to the contract."""


def as_number_type(value, number_type: str):
    """`value` as a Python number or as a NumPy scalar of the same value."""
    if number_type == "python":
        return value
    if isinstance(value, (bool, np.bool_)):
        return value
    if isinstance(value, (int, np.integer)):
        return np.int64(value) if int(value) % 2 else np.int32(value)
    # a float that float32 holds exactly stays float32, others float64
    return np.float32(value) if float(np.float32(value)) == float(value) else np.float64(value)


# ---- the configuration ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FieldDomain:
    """A Config field: its rule, what reads it, and the values the suite sets it to.

    kind: "int" (minimum `low`), "float" (finite, >= low, or > low when `open_low`; < high when
    `high` is set), "ints" (a non-empty tuple of ints >= 1). `reads`: "model", "loss", "metrics",
    "training", "encoding". `probes`: values the conformance suite runs the model at, the small
    configuration's first (empty for fields the model does not read)."""

    name: str
    kind: str
    reads: tuple[str, ...]
    low: float = 1
    open_low: bool = False
    high: float | None = None
    probes: tuple = ()
    doc: str = ""

    def check(self, value) -> None:
        """Refuse `value` with a ValueError naming `Config.<name>` and the rule."""
        where = f"Config.{self.name}"
        if self.kind == "int":
            if not isinstance(value, int) or isinstance(value, bool) or value < self.low:
                raise ValueError(f"{where}: expected an int >= {int(self.low)}, got {value!r}")
        elif self.kind == "ints":
            if (not isinstance(value, tuple) or len(value) < 1
                    or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value)):
                raise ValueError(f"{where}: expected a non-empty tuple of ints >= 1, got {value!r}")
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            ok = ok and (value > self.low if self.open_low else value >= self.low)
            ok = ok and (self.high is None or value < self.high)
            if not ok:
                bound = f"> {self.low:g}" if self.open_low else f">= {self.low:g}"
                bound += f" and < {self.high:g}" if self.high is not None else ""
                raise ValueError(f"{where}: expected a finite number {bound}, got {value!r}")


def _int(name, reads, probes=(), low=1, doc=""):
    return FieldDomain(name, "int", reads, low=low, probes=probes, doc=doc)


def _float(name, reads, probes=(), low=0.0, open_low=False, high=None, doc=""):
    return FieldDomain(name, "float", reads, low=low, open_low=open_low, high=high, probes=probes, doc=doc)


_MODEL = ("model",)
CONFIG_FIELDS: dict[str, FieldDomain] = {f.name: f for f in [
    # the task; probes: the small configuration's value first, then two others (run together as
    # the suite's constructed configurations: `mmtp.conformance.strategies.constructed_configs`)
    _int("history_steps", ("model", "encoding"), (8, 5, 12), doc="T_h"),
    _int("future_steps", ("model", "loss", "encoding"), (6, 1, 9), doc="T_f"),
    _int("num_modes", ("model", "metrics"), (3, 1, 4), doc="K, and the multi-modal attention's heads"),
    _int("max_neighbours", ("encoding",), low=0, doc="N - 1 the encoder keeps; the model takes any N"),
    _float("neighbour_radius", ("encoding",)),
    _int("num_lanes", ("encoding",), doc="L the encoder keeps; the model takes any L"),
    _int("waypoints_per_lane", ("encoding",), doc="W the encoder writes; the model takes any W"),
    _int("agent_state_dim", _MODEL, (5, 2, 7), low=2, doc="S: x, y first"),
    _int("waypoint_dim", _MODEL, (3, 2, 5), low=2, doc="D: x, y first"),
    FieldDomain("lane_attribute_classes", "ints", ("model", "encoding"), probes=((3, 2, 2), (4,), (2, 3, 1, 5))),
    # the network
    _int("embed_dim", _MODEL, (16, 12, 8)),
    _int("ffn_dim", _MODEL, (24, 8, 40)),
    _int("num_heads", _MODEL, (2, 1, 3)),
    _int("head_dim", _MODEL, (5, 3, 8)),
    _int("conv_channels", _MODEL, (6, 1, 9)),
    _int("conv_kernel", _MODEL, (3, 1, 12), doc="<= history_steps (a valid convolution)"),
    _int("waypoint_hidden", _MODEL, (7, 1, 12)),
    _int("lane_attribute_hidden", _MODEL, (4, 1, 9)),
    FieldDomain("decoder_hidden", "ints", _MODEL, probes=((20, 12, 8), (10,), (16, 16, 12, 8))),
    _float("dropout", ("model", "training"), (0.1, 0.0, 0.5), high=1.0, doc="training only; inference ignores it"),
    _float("layer_norm_eps", _MODEL, (1e-3, 1e-5, 0.25), open_low=True),
    # the objective and the recipe
    _float("loss_alpha", ("training",), doc="the training loss's alpha"),
    _float("smooth_l1_beta", ("training",), open_low=True, doc="the training loss's beta"),
    _float("learning_rate", ("training",)),
    _int("lr_halving_epochs", ("training",)),
    _float("gradient_clip_norm", ("training",)),
    _int("batch_size", ("training",)),
    _int("epochs", ("training",)),
    # evaluation
    _float("miss_threshold", ("metrics", "training")),
]}
"""Every field of `mmtp.spec.Config` (a test checks that none is missing). Cross-field rule:
conv_kernel <= history_steps."""


def check_config_fields(config) -> None:
    """Every field of `config` against its FieldDomain, then the cross-field rule."""
    for name, field in CONFIG_FIELDS.items():
        field.check(getattr(config, name))
    if config.conv_kernel > config.history_steps:
        raise ValueError(f"Config.conv_kernel: expected <= history_steps ({config.history_steps}) for a valid "
                         f"convolution, got {config.conv_kernel}")


MODEL_FIELDS = tuple(name for name, f in CONFIG_FIELDS.items() if f.probes)
"""The fields the model reads, each run at every one of its probes by the suite."""

# ---- every dimension, by name ------------------------------------------------------------------------

_DIMENSIONS = [
    *[Dimension(f"{key}.dtype", dtypes, f"the dtype of batch[{key!r}]")
      for key, dtypes in INPUT_DTYPES.items() if len(dtypes) > 1],
    *[Dimension(f"{key}.layout", LAYOUTS, f"the memory layout of batch[{key!r}]") for key in INPUT_DTYPES],
    Dimension("agents.history_gaps", HISTORY_GAPS, "which steps of present agents' histories are missing"),
    Dimension("agents.angles", ANGLE_CONVENTIONS, "how headings are represented"),
    Dimension("lanes.angles", ANGLE_CONVENTIONS, "how lane directions are represented"),
    Dimension("agents_mask.pattern", SLOT_PATTERNS, "which neighbour slots are present"),
    Dimension("lanes_mask.pattern", SLOT_PATTERNS, "which lane slots are present"),
    Dimension("lane_attributes.values", ATTRIBUTE_VALUES, "the categories of present lanes"),
    Dimension("batch.scale", BATCH_SCALES, "the coordinates' regime"),
    Dimension("batch.frame", FRAMES, "the frame: centred on the target, or any other"),
    Dimension("batch.shape", BATCH_SHAPES, "the free sizes B, N, L, W"),
    Dimension("predictions.dtype", PREDICTION_DTYPES, "the dtype of trajectories, future and scores"),
    Dimension("predictions.layout", LAYOUTS, "the memory layout of the loss's and metrics' arrays"),
    Dimension("predictions.scale", PREDICTION_SCALES, "the predictions' coordinates"),
    Dimension("predictions.ties", TIES, "the exact ties planted"),
    Dimension("predictions.confidences", CONFIDENCES, "what probabilities hold"),
    Dimension("predictions.logit_scale", LOGIT_SCALES, "the spread of the scores"),
    Dimension("predictions.mode_order", MODE_ORDERS, "the order modes arrive in"),
    Dimension("predictions.sample_order", SAMPLE_ORDERS, "the order samples arrive in"),
    Dimension("predictions.near_threshold", (False, True), "best FDEs at t - 2^-18, t, t + 2^-18 exactly"),
    Dimension("loss.alpha", ALPHAS, "the loss's alpha"),
    Dimension("loss.beta", BETAS, "the loss's beta"),
    Dimension("metrics.k", KS, "the metrics' K"),
    Dimension("metrics.k_relation", K_RELATIONS, "fewer, as many or more modes than K"),
    Dimension("metrics.miss_threshold", MISS_THRESHOLDS, "the metrics' miss threshold"),
    Dimension("metrics.convention", CONVENTIONS, "Argoverse 1's or 2's rules"),
    Dimension("metrics.probabilities", (True, False), "with or without probabilities"),
    Dimension("arguments.number_type", NUMBER_TYPES, "Python numbers or NumPy scalars as arguments"),
    *[Dimension(f"config.{name}", CONFIG_FIELDS[name].probes, f"Config.{name}") for name in MODEL_FIELDS],
]
DIMENSIONS: dict[str, Dimension] = {d.name: d for d in _DIMENSIONS}


def value_key(value) -> str:
    """How a drawn value is counted: its repr (tuples, floats and bools alike)."""
    return repr(value)


def undrawn(counts) -> list[str]:
    """The declared 'dimension=value' pairs that `counts` ({"dimension=value": n}) never saw."""
    return [f"{d.name}={value_key(v)}" for d in DIMENSIONS.values() for v in d.values
            if counts.get(f"{d.name}={value_key(v)}", 0) == 0]


__all__ = [
    "ALPHAS", "ANGLE_CONVENTIONS", "ATTRIBUTE_VALUES", "BATCH_SCALES", "BATCH_SHAPES", "BETAS", "CONFIDENCES",
    "CONFIG_FIELDS", "CONVENTIONS", "DIMENSIONS", "Dimension", "FLOAT_DTYPES", "FRAMES", "FieldDomain", "HISTORY_GAPS",
    "INPUT_DTYPES", "INT_DTYPES", "KS", "K_RELATIONS", "LAYOUTS", "LOGIT_SCALES", "MISS_THRESHOLDS", "MODEL_FIELDS",
    "MODE_ORDERS", "NUMBER_TYPES", "PREDICTION_DTYPES", "PREDICTION_SCALES", "REAL_DTYPES", "SAMPLE_ORDERS",
    "SLOT_PATTERNS", "TIES", "accepted_dtype", "arrange", "as_dtype", "as_number_type", "check_config_fields",
    "copy_in_layout", "layout_of", "missing_steps", "present_slots", "represent_angles", "undrawn", "value_key",
]

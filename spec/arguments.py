"""Argument checks for the loss and the metrics, written once for every implementation.

Each check takes plain Python values, shapes, or NumPy arrays, and raises a ValueError
that names the argument and says what was expected. An implementation in another array
library (torch, JAX, ...) names its dtypes with the kinds of `dtype_kind` and hands the
values over as NumPy arrays (a CPU tensor's `.numpy()` is a view, not a copy).

The rules:
    trajectories (B, M, T, 2), future (B, T, 2), scores (B, M), probabilities (B, M):
        real numbers (not bool, complex or strings), finite, B, M, T >= 1
    alpha: finite, >= 0          beta: finite, > 0           temperature: finite, > 0   (the loss)
    k: an int >= 1               miss_threshold: finite, >= 0
    convention: "argoverse1" | "argoverse2"                  (the metrics)
    probabilities: >= 0; under Argoverse 2 also <= 1 and M <= k; the modes scored must
        have a positive, representable sum to be renormalised
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

CONVENTIONS = ("argoverse1", "argoverse2")
_REAL_KINDS = ("float", "int")


def dtype_kind(dtype) -> str:
    """"float", "int", "bool", "complex" or "other" for a NumPy dtype."""
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return "bool"
    if np.issubdtype(dtype, np.complexfloating):
        return "complex"
    if np.issubdtype(dtype, np.floating):
        return "float"
    if np.issubdtype(dtype, np.integer):
        return "int"
    return "other"


def check_real_kind(name: str, kind: str, dtype_name: str) -> None:
    """Refuse a dtype that is not a real number: bool, complex, strings and objects."""
    if kind not in _REAL_KINDS:
        raise ValueError(f"{name}: expected a real numeric array, got dtype {dtype_name}")


def real_array(name: str, value, dtype=np.float64) -> np.ndarray:
    """`value` as a float array of `dtype`, or a ValueError naming `name`.

    Strings are not parsed, booleans are not numbers here, and complex values are refused
    rather than silently losing their imaginary part.
    """
    from .domains import accepted_dtype  # (domains imports this module)

    a = np.asarray(value)
    check_real_kind(name, dtype_kind(a.dtype), str(a.dtype))
    accepted_dtype(name, a.dtype)  # no longdouble
    return a.astype(dtype)


def exact_integers(name: str, value, dtype=np.int64) -> np.ndarray:
    """`value`, an integer array, in the integer `dtype`, or a ValueError naming `name` for a value
    that `dtype` cannot hold: a cast never wraps (a uint64 2**64 - 1 is not int64's -1, 300 is not
    int8's 44). Booleans, floats and strings are not integers here."""
    a = np.asarray(value)
    if dtype_kind(a.dtype) != "int":
        raise ValueError(f"{name}: expected an integer array, got dtype {a.dtype}")
    info = np.iinfo(dtype)
    if a.size:
        low, high = int(a.min()), int(a.max())  # Python ints: exact for every integer dtype
        if low < info.min or high > info.max:
            bad = low if low < info.min else high
            where = np.argwhere(a == bad)[0].tolist() if a.ndim else []
            raise ValueError(f"{name}: value {bad} at {where} does not fit {np.dtype(dtype)} "
                             f"({info.min} .. {info.max})")
    return a.astype(dtype)


def is_real_number(value) -> bool:
    """A finite int or float (bool excluded)."""
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(value))


def check_finite(name: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values, found NaN or inf")


def prediction_shapes(trajectories: Sequence[int], future: Sequence[int], scores: Sequence[int] | None = None,
                      probabilities: Sequence[int] | None = None) -> tuple[int, int, int]:
    """Check the shapes of predictions against each other; return (B, M, T)."""
    trajectories, future = tuple(trajectories), tuple(future)
    if len(trajectories) != 4 or trajectories[-1] != 2 or min(trajectories) < 1:
        raise ValueError(f"trajectories: expected shape (B, M, T, 2) with B, M, T >= 1, got {trajectories}")
    b, m, t, _ = trajectories
    if future != (b, t, 2):
        raise ValueError(f"future: expected shape ({b}, {t}, 2) to match trajectories, got {future}")
    for name, shape in (("scores", scores), ("probabilities", probabilities)):
        if shape is not None and tuple(shape) != (b, m):
            raise ValueError(f"{name}: expected shape ({b}, {m}) to match trajectories, got {tuple(shape)}")
    return b, m, t


def loss_arguments(alpha, beta) -> tuple[float, float]:
    """alpha (the weight of L_traj) finite and >= 0; beta (the smooth-L1 transition) finite and > 0."""
    if not (is_real_number(alpha) and alpha >= 0):
        raise ValueError(f"alpha: expected a finite number >= 0, got {alpha!r}")
    if not (is_real_number(beta) and beta > 0):
        raise ValueError(f"beta: expected a finite number > 0, got {beta!r}")
    return float(alpha), float(beta)


def temperature_argument(temperature) -> float:
    """temperature (tau of the soft targets softmax(-FDE / tau), `Config.score_temperature`) finite and > 0."""
    if not (is_real_number(temperature) and temperature > 0):
        raise ValueError(f"temperature: expected a finite number > 0 (metres; the paper's is 1), got {temperature!r}")
    return float(temperature)


def metric_arguments(k, miss_threshold, convention, num_modes: int) -> tuple[int, float, str]:
    """k an int >= 1, miss_threshold finite and >= 0, a known convention; Argoverse 2 scores
    at most k of the `num_modes` submitted modes."""
    if not isinstance(k, (int, np.integer)) or isinstance(k, (bool, np.bool_)) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if not (is_real_number(miss_threshold) and miss_threshold >= 0):
        raise ValueError(f"miss_threshold: expected a finite number >= 0, got {miss_threshold!r}")
    if not isinstance(convention, str) or convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    if convention == "argoverse2" and num_modes > k:
        raise ValueError(f"trajectories: Argoverse 2 scores at most k = {k} modes, got {num_modes}")
    return int(k), float(miss_threshold), convention


def check_probabilities(p: np.ndarray, convention: str) -> None:
    """Finite and >= 0; in [0, 1] under Argoverse 2."""
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError("probabilities: expected finite values >= 0")
    if convention == "argoverse2" and np.any(p > 1):
        raise ValueError("probabilities: Argoverse 2 expects values in [0, 1]")


def check_renormalisable(totals: np.ndarray) -> None:
    """The scored modes' probability sums, one per sample: each must be > 0 and finite."""
    totals = np.asarray(totals).reshape(-1)
    if np.any(totals <= 0):
        bad = np.flatnonzero(totals <= 0).tolist()
        raise ValueError(f"probabilities: the scored modes' probabilities sum to 0 in samples {bad}; cannot renormalise")
    if not np.all(np.isfinite(totals)):
        bad = np.flatnonzero(~np.isfinite(totals)).tolist()
        raise ValueError(f"probabilities: the scored modes' probabilities sum to more than the largest float "
                         f"in samples {bad}; cannot renormalise")


def prediction_arrays(trajectories, future, scores=None, probabilities=None):
    """NumPy inputs of the loss or the metrics, checked (dtype kind, shapes, finiteness) and
    converted to float64: (trajectories, future, scores or None, probabilities or None)."""
    trajectories, future = real_array("trajectories", trajectories), real_array("future", future)
    scores = None if scores is None else real_array("scores", scores)
    probabilities = None if probabilities is None else real_array("probabilities", probabilities)
    prediction_shapes(trajectories.shape, future.shape, None if scores is None else scores.shape,
                      None if probabilities is None else probabilities.shape)
    for name, a in (("trajectories", trajectories), ("future", future), ("scores", scores)):
        if a is not None:
            check_finite(name, a)
    return trajectories, future, scores, probabilities


__all__ = ["CONVENTIONS", "check_finite", "check_probabilities", "check_real_kind", "check_renormalisable",
           "dtype_kind", "is_real_number", "loss_arguments", "temperature_argument", "metric_arguments", "prediction_arrays",
           "prediction_shapes", "real_array"]

"""Helpers shared by the loss and metrics sections: dtype-rounded inputs, best-mode and
hand-worked examples, rigid motions, and the unique-best precondition of the invariance checks."""

from __future__ import annotations

import math

import numpy as np

from mmtp.spec.schema import SAMPLE_MIN_FDE

from .. import brute_force
from ..compare import Comparison, compare_exact
from .base import Context, Example


def inputs(ctx: Context, spec_or_example) -> dict[str, np.ndarray]:
    """The arrays of an example as the implementation is handed them: rounded to its precision,
    then (a `PredictionSpec`) in the drawn dtype and memory layout (`PredictionSpec.handed`). The
    brute force reads the same arrays, so both sides see the same numbers."""
    if isinstance(spec_or_example, Example):
        return {k: ctx.cast(v) for k, v in spec_or_example.data.items()}
    return spec_or_example.handed({k: ctx.cast(v) for k, v in spec_or_example.build().items()})


def number(spec_or_example, name: str, value):
    """A scalar argument as handed over: the spec's type of number (Python or NumPy), `value` for
    hand-worked examples; recorded (`strategies.record`)."""
    from ..strategies import record

    out = spec_or_example.number(name) if hasattr(spec_or_example, "number") else value
    if name != "k":  # the metrics record k with its relation to M
        record("arguments.number_type", "python" if type(out) in (int, float) else "numpy")
    return out


def best_mode_comparison(ctx: Context, name: str, actual, expected, fdes: np.ndarray, kind="brute_force") -> Comparison:
    """Exact agreement of mode indices, except on near ties (FDEs within tolerance, not equal)."""
    actual, expected = np.asarray(actual).astype(np.int64), np.asarray(expected).astype(np.int64)
    if actual.shape != expected.shape:
        return compare_exact(name, actual, expected)
    tol = ctx.tol(kind, SAMPLE_MIN_FDE)
    ok = actual == expected
    for b in np.flatnonzero(~ok):
        a, e = int(actual[b]), int(expected[b])
        if 0 <= a < fdes.shape[1]:
            fa, fe = fdes[b, a], fdes[b, e]
            if fa != fe and abs(fa - fe) <= tol.atol + tol.rtol * abs(fe):
                ok[b] = True  # a near tie: rounding may break it either way
    return compare_exact(name, np.where(ok, expected, actual), expected,
                         "first mode with the smallest FDE (near ties within tolerance excused)")


def hand_worked_losses() -> list[Example]:
    """Cases worked by hand: a tie in FDE with different paths (the first mode wins)."""
    future = np.zeros((1, 2, 2))
    future[0, :, 0] = [1.0, 2.0]  # along +x
    y = np.zeros((1, 3, 2, 2))
    y[0, 0] = [[0.0, 1.0], [2.0, 1.0]]  # FDE 1
    y[0, 1] = [[1.0, 0.0], [2.0, -1.0]]  # FDE 1 too, but ADE 0.5 (the ADE-best)
    y[0, 2] = [[1.0, 0.0], [5.0, 0.0]]  # FDE 3
    scores = np.array([[0.0, 1.0, -1.0]])
    return [Example("FDE tie between modes 0 and 1, mode 1 closer on average",
                    {"trajectories": y, "scores": scores, "future": future,
                     "probabilities": np.exp(scores) / np.exp(scores).sum()})]


def rotate(a: np.ndarray, angle: float, shift: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    return a @ r.T + shift


def unique_best(trajectories: np.ndarray, future: np.ndarray, rel: float = 1e-6) -> bool:
    """No two modes with different final points within `rel` of the smallest FDE: a rotation's
    rounding could break such a tie either way (identical final points stay tied)."""
    fdes = brute_force.all_fdes(trajectories, future)
    for b in range(fdes.shape[0]):
        j = int(np.argmin(fdes[b]))
        close = np.abs(fdes[b] - fdes[b, j]) <= rel * (1.0 + fdes[b, j])
        finals = trajectories[b, :, -1]
        if np.any(close & np.any(finals != finals[j], axis=-1)):
            return False
    return True


__all__ = ["best_mode_comparison", "hand_worked_losses", "inputs", "number", "rotate", "unique_best"]

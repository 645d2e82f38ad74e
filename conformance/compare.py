"""Comparisons: how each check measures an error and decides against its tolerance.

Every comparison is by name, and checks, in this order: shape, then dtype kind, then that
the non-finite values sit in the same places, then the values, with

    |actual - expected| <= atol + rtol * |expected|      element by element

A `Comparison` records the maximum absolute error, the maximum relative error
(|actual - expected| / |expected| over the elements where expected != 0), the worst error
as a fraction of its tolerance (`ratio`: > 1 fails), where the worst element is, and the
actual and expected values there. `CheckFailure` carries the failed comparisons.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .tolerances import Tolerance


@dataclass
class Comparison:
    quantity: str  # what was compared: "trajectories", "map_attention (permuted along L)", ...
    passed: bool
    max_abs: float
    max_rel: float
    ratio: float  # worst |actual - expected| / (atol + rtol |expected|); 0/0 = 0, x/0 = inf
    atol: float
    rtol: float
    reason: str  # why this tolerance (from the table)
    detail: str = ""  # shape or finiteness problems; the worst element: index, actual, expected
    size: int = 0  # how many elements were compared

    def to_dict(self) -> dict:
        return {k: _json_number(v) for k, v in asdict(self).items()}

    def line(self) -> str:
        verdict = "ok" if self.passed else "FAILED"
        return (f"{self.quantity}: {verdict}: max abs {_fmt(self.max_abs)}, max rel {_fmt(self.max_rel)}, "
                f"tolerance atol {_fmt(self.atol)} + rtol {_fmt(self.rtol)} |ref| ({self.reason}), "
                f"err/tol {_fmt(self.ratio)}" + (f"; {self.detail}" if self.detail else ""))


def _json_number(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    return v


def _fmt(v: float) -> str:
    if isinstance(v, (int, np.integer)):
        return str(v)
    if v == 0:
        return "0"
    if not math.isfinite(v):
        return str(v)
    return f"{v:.2e}"


class CheckFailure(AssertionError):
    """A check's comparisons did not hold. `comparisons` are all those of the failing example."""

    def __init__(self, comparisons: list[Comparison], message: str = ""):
        self.comparisons = comparisons
        failed = [c for c in comparisons if not c.passed]
        text = message or "; ".join(c.line() for c in failed)
        super().__init__(text)


def _fail(quantity: str, tol: Tolerance, detail: str, size: int = 0) -> Comparison:
    return Comparison(quantity, False, math.inf, math.inf, math.inf, tol.atol, tol.rtol, tol.reason, detail, size)


def compare(quantity: str, actual, expected, tol: Tolerance, where=None) -> Comparison:
    """Compare `actual` with `expected` element by element (optionally only where `where` is True)."""
    a, e = np.asarray(actual), np.asarray(expected)
    if a.shape != e.shape:
        return _fail(quantity, tol, f"shape {a.shape}, expected {e.shape}")
    if e.dtype.kind in "fc" and a.dtype.kind not in "fiub":
        return _fail(quantity, tol, f"dtype {a.dtype}, expected a real number")
    a64, e64 = a.astype(np.float64), e.astype(np.float64)
    if where is not None:
        where = np.broadcast_to(np.asarray(where, dtype=bool), a.shape)
        a64, e64 = a64[where], e64[where]
        index_of = np.argwhere(where)
    else:
        a64, e64 = a64.reshape(-1), e64.reshape(-1)
        index_of = None
    size = int(a64.size)
    if size == 0:
        return Comparison(quantity, True, 0.0, 0.0, 0.0, tol.atol, tol.rtol, tol.reason, "nothing to compare", 0)

    a_all, e_all = a64, e64  # the compared elements, before the non-finite ones are set aside

    def at(i: int) -> str:
        idx = tuple(int(v) for v in (index_of[i] if index_of is not None else np.unravel_index(i, a.shape)))
        return f"at {list(idx)}: actual {float(a_all[i])!r}, expected {float(e_all[i])!r}"

    fa, fe = np.isfinite(a64), np.isfinite(e64)
    same = (a64 == e64) | (np.isnan(a64) & np.isnan(e64))
    bad = (fa != fe) | (~fa & ~fe & ~same)
    if np.any(bad):
        return _fail(quantity, tol, f"non-finite mismatch {at(int(np.flatnonzero(bad)[0]))}", size)
    finite_index = np.flatnonzero(fa)
    a64, e64 = a64[fa], e64[fa]
    if a64.size == 0:
        return Comparison(quantity, True, 0.0, 0.0, 0.0, tol.atol, tol.rtol, tol.reason, "all non-finite, equal", size)
    diff = np.abs(a64 - e64)
    scale = np.abs(e64)
    bound = tol.atol + tol.rtol * scale
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(diff == 0, 0.0, np.where(bound > 0, diff / np.where(bound > 0, bound, 1.0), math.inf))
        rel = diff[scale > 0] / scale[scale > 0]  # relative error where the expected value is nonzero
    worst = int(np.argmax(ratios)) if np.any(ratios > 0) else int(np.argmax(diff))
    ratio = float(ratios[worst])
    return Comparison(quantity, bool(ratio <= 1.0), float(diff.max()), float(rel.max()) if rel.size else 0.0, ratio,
                      tol.atol, tol.rtol,
                      tol.reason, at(int(finite_index[worst])), size)


def compare_exact(quantity: str, actual, expected, reason: str = "must be equal") -> Comparison:
    """Equality of integers or booleans (mode indices, misses): max abs = the largest difference."""
    a, e = np.asarray(actual), np.asarray(expected)
    tol = Tolerance(0.0, 0.0, reason)
    if a.shape != e.shape:
        return _fail(quantity, tol, f"shape {a.shape}, expected {e.shape}")
    if a.size == 0:
        return Comparison(quantity, True, 0.0, 0.0, 0.0, 0.0, 0.0, reason, "nothing to compare", 0)
    differs = a != e
    if not np.any(differs):
        return Comparison(quantity, True, 0.0, 0.0, 0.0, 0.0, 0.0, reason, "", int(a.size))
    idx = np.argwhere(differs)[0]
    diff = float(np.max(np.abs(a.astype(np.float64) - e.astype(np.float64))))
    return Comparison(quantity, False, diff, math.inf, math.inf, 0.0, 0.0, reason,
                      f"{int(differs.sum())} of {a.size} differ; first at {idx.tolist()}: actual "
                      f"{a[tuple(idx)]!r}, expected {e[tuple(idx)]!r}", int(a.size))


@dataclass
class Worst:
    """The worst comparison seen for each quantity over a check's examples."""

    by_quantity: dict[str, Comparison] = field(default_factory=dict)

    def add(self, comparisons: list[Comparison]) -> None:
        for c in comparisons:
            seen = self.by_quantity.get(c.quantity)
            if seen is None or _key(c) > _key(seen):
                self.by_quantity[c.quantity] = c

    def worst(self) -> Comparison | None:
        if not self.by_quantity:
            return None
        return max(self.by_quantity.values(), key=_key)


def _key(c: Comparison) -> tuple:
    return (not c.passed, c.ratio if not math.isnan(c.ratio) else math.inf, c.max_abs)


__all__ = ["CheckFailure", "Comparison", "Worst", "compare", "compare_exact", "condition", "missing"]


def missing(quantity: str, tol: Tolerance, what: str = "not returned") -> Comparison:
    """A failed comparison for an output that is absent."""
    return _fail(quantity, tol, what)


def condition(quantity: str, holds, detail_if_not: str = "", reason: str = "must hold") -> Comparison:
    """A boolean property per element (True = holds) as a comparison: ratio 0 or inf."""
    h = np.asarray(holds, dtype=bool)
    if h.size == 0 or bool(np.all(h)):
        return Comparison(quantity, True, 0.0, 0.0, 0.0, 0.0, 0.0, reason, "", int(h.size))
    idx = np.argwhere(~h)[0].tolist()
    return Comparison(quantity, False, math.inf, math.inf, math.inf, 0.0, 0.0, reason,
                      f"{int((~h).sum())} of {h.size} fail; first at {idx}" + (f"; {detail_if_not}" if detail_if_not else ""),
                      int(h.size))

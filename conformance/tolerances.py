"""Every tolerance of the suite, in one table.

A comparison passes where |actual - expected| <= atol + rtol * |expected|, element by element.
Tolerances are looked up by (kind, dtype, quantity): an override for the quantity if the
table has one, else the kind's default for the dtype. Each loosened entry carries its reason.

Kinds:
    reference    the implementation against the NumPy reference (float64) on the same weights
    self         the implementation against itself on an equivalent input (padded slots
                 refilled, slots permuted, the sample moved to another batch): only the
                 order of floating-point operations may differ
    brute_force  the implementation's loss / metrics / loss gradients against the loop
                 definitions of `mmtp.conformance.brute_force` on the same (dtype-rounded) inputs
    invariance   metrics after translating and rotating predictions and ground truth together:
                 the rotation itself rounds the coordinates
    exact        must hold bit for bit (determinism; gradients that must be exactly zero)
    padding      attention weight on a padded key: must be 0; the tolerance admits an
                 additive mask of -1e9 (exp(-1e9) is 0 in either precision) and nothing larger

The float64 defaults are what summation order can explain. The float32 ones were measured
on the built-in torch float32 model over the thorough profile (small and paper
configurations; see docs/conformance.md): the worst error stays below half of each
tolerance, most below a tenth. float32 is not compared at the "far" coordinate scale
where the order of operations differs (see `checks._common.FLOAT32_SCALES`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tolerance:
    atol: float
    rtol: float
    reason: str = "default"


F32, F64 = "float32", "float64"

DEFAULTS: dict[tuple[str, str], Tolerance] = {
    ("reference", F64): Tolerance(1e-10, 1e-8, "float64 default: summation order"),
    ("reference", F32): Tolerance(2e-5, 2e-4, "float32 default: single-precision rounding through ~12 layers"),
    ("self", F64): Tolerance(1e-11, 1e-9, "float64 default: summation order"),
    ("self", F32): Tolerance(1e-5, 1e-4, "float32 default: summation order in single precision"),
    ("brute_force", F64): Tolerance(1e-12, 1e-10, "float64 default: a few rounded operations"),
    ("brute_force", F32): Tolerance(1e-5, 1e-5, "float32 default: a few single-precision operations"),
    ("invariance", F64): Tolerance(1e-9, 1e-9, "float64: rotating coordinates of up to ~250 m rounds them"),
    ("invariance", F32): Tolerance(1e-4, 1e-4, "float32: rotating coordinates of up to ~250 m rounds them by ~1e-5 m"),
    ("exact", F64): Tolerance(0.0, 0.0, "must hold bit for bit"),
    ("exact", F32): Tolerance(0.0, 0.0, "must hold bit for bit"),
    ("finite_difference", F64): Tolerance(1e-8, 1e-5, "float64: central differences of the reference, step 1e-5 "
                                          "along a unit direction: truncation and rounding ~1e-9 (measured < 1e-8 rel)"),
    ("finite_difference", F32): Tolerance(1e-5, 2e-3, "float32 gradients against float64 differences: single-precision "
                                          "rounding of a ~10-layer backward pass (torch float32 measured 2e-5 rel)"),
    ("padding", F64): Tolerance(1e-300, 0.0, "a padded key gets no attention (exp(-1e9) underflows to 0)"),
    ("padding", F32): Tolerance(1e-38, 0.0, "a padded key gets no attention (exp(-1e9) underflows to 0)"),
}

# (kind, dtype, quantity) -> tolerance, with the reason beside each.
OVERRIDES: dict[tuple[str, str, str], Tolerance] = {
    # map_heads: each head's output is a weighted sum of value vectors that cancel to ~1e-2 of
    # their size before the residual and the layer norm, so summation-order rounding shows
    # ~100x larger there than downstream (which the norm then absorbs)
    ("self", F32, "map_heads"): Tolerance(
        5e-5, 1e-4, "float32: head outputs cancel to ~1e-2 of the summed values (measured 1.4e-5)"),
    ("reference", F32, "map_heads"): Tolerance(
        1e-4, 2e-4, "float32: head outputs cancel to ~1e-2 of the summed values; with the scaled weights (seed 3) "
        "torch float32 reached 1.6e-4 abs, 0.46 of the former 5e-5 atol, over the thorough profile (issue 15)"),
    ("self", F64, "map_heads"): Tolerance(
        1e-10, 1e-9, "float64: head outputs cancel, and at the km scale logits of ~1e6 carry rounding of "
                     "~1e-10 (measured 3e-11)"),
    ("reference", F32, "map_attention"): Tolerance(
        1e-6, 2e-4, "float32: attention weights over up to 400 waypoints, down to ~1e-6: tighter than "
                    "the default's absolute floor, which would pass any error in the small weights"),
    ("reference", F32, "agent_attention"): Tolerance(
        1e-6, 2e-4, "float32: attention weights over the agents: as map_attention"),
    ("brute_force", F32, "d loss / d scores"): Tolerance(
        1e-7, 1e-4, "float32: the difference of two softmaxes, divided by B (values ~1e-2 to 1e-8)"),
    ("brute_force", F32, "d score_loss / d scores"): Tolerance(
        1e-7, 1e-4, "float32: the difference of two softmaxes, divided by B (values ~1e-2 to 1e-8)"),
}


def dtype_name(dtype) -> str:
    name = np.dtype(dtype).name
    if name not in (F32, F64):
        raise ValueError(f"tolerances are defined for float32 and float64, not {name}")
    return name


def tolerance(kind: str, dtype, quantity: str) -> Tolerance:
    """The tolerance for `quantity` under `kind` at `dtype` (override, else default)."""
    d = dtype_name(dtype)
    base = quantity.split(" [")[0].split(" (")[0]  # "trajectories (permuted)" -> "trajectories"
    for key in ((kind, d, quantity), (kind, d, base)):
        if key in OVERRIDES:
            return OVERRIDES[key]
    if (kind, d) not in DEFAULTS:
        raise KeyError(f"no tolerance of kind {kind!r} for {d}")
    return DEFAULTS[(kind, d)]


def table() -> list[dict]:
    """The whole table as rows (for the docs and the JSON report)."""
    rows = [{"kind": k, "dtype": d, "quantity": "*", "atol": t.atol, "rtol": t.rtol, "reason": t.reason}
            for (k, d), t in DEFAULTS.items()]
    rows += [{"kind": k, "dtype": d, "quantity": q, "atol": t.atol, "rtol": t.rtol, "reason": t.reason}
             for (k, d, q), t in OVERRIDES.items()]
    return rows


__all__ = ["DEFAULTS", "OVERRIDES", "Tolerance", "dtype_name", "table", "tolerance"]

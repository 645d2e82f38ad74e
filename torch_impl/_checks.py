"""Torch-side adapters to the contract's argument checks (`mmtp.spec.arguments`).

The checks themselves are written once, in the contract; here torch dtypes are named with
the contract's kinds and values are handed over as NumPy arrays, so the torch loss and
metrics refuse exactly what the reference refuses.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from mmtp.spec.arguments import check_finite, check_real_kind


def torch_kind(dtype: torch.dtype) -> str:
    """The contract's name for a torch dtype's kind (see `mmtp.spec.arguments.dtype_kind`)."""
    if dtype == torch.bool:
        return "bool"
    if dtype.is_complex:
        return "complex"
    if dtype.is_floating_point:
        return "float"
    return "int"


def as_float_tensor(name: str, x) -> Tensor:
    """`x` as a floating-point tensor; NumPy arrays and lists are converted (float64 for ints).

    Bool, complex, string and object inputs are refused by the contract's rule."""
    if not isinstance(x, Tensor):
        a = np.asarray(x)
        from mmtp.spec.arguments import dtype_kind

        check_real_kind(name, dtype_kind(a.dtype), str(a.dtype))
        x = torch.as_tensor(a if all(s >= 0 for s in a.strides) else a.copy())  # torch refuses negative strides
    check_real_kind(name, torch_kind(x.dtype), str(x.dtype))
    return x if x.dtype.is_floating_point else x.to(torch.float64)


def as_numpy(x: Tensor) -> np.ndarray:
    """The values of a tensor for a contract check (a view on the CPU, a copy elsewhere)."""
    x = x.detach()
    if x.dtype in (torch.bfloat16, torch.float16):
        x = x.to(torch.float32)
    return x.cpu().numpy()


def check_finite_tensor(name: str, x: Tensor) -> None:
    check_finite(name, as_numpy(x))


def decision_dtype(device: torch.device) -> torch.dtype:
    """The dtype of discrete decisions (best mode, ranking, misses): float64 as in the reference,
    so that float32 predictions get the reference's decisions on the same numbers (a float32
    FDE can tie where the float64 one does not); float32 only where a device has no float64."""
    return torch.float32 if device.type == "mps" else torch.float64


def hypot_norm(d: Tensor) -> Tensor:
    """|| d ||_2 over the last axis (of size 2) as `hypot`: never squares, so it is exact at
    1e-300 and finite at 1e200 (the reference's `np.hypot`)."""
    return torch.hypot(d[..., 0], d[..., 1])

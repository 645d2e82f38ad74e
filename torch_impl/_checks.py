"""Argument checks shared by the loss and the metrics: every error names the argument."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def as_float_tensor(name: str, x, like: Tensor | None = None) -> Tensor:
    """`x` as a floating-point tensor (NumPy arrays are converted; `like` gives dtype and device)."""
    if not isinstance(x, Tensor):
        try:
            x = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"{name}: expected a tensor or array of numbers ({exc})") from exc
    if like is not None:
        if not (x.dtype.is_floating_point or x.dtype in (torch.int8, torch.int16, torch.int32, torch.int64,
                                                         torch.uint8)):
            raise ValueError(f"{name}: expected a real numeric tensor, got dtype {x.dtype}")
        return x.to(dtype=like.dtype, device=like.device)
    if not x.dtype.is_floating_point:
        if x.dtype in (torch.bool,) or x.dtype.is_complex:
            raise ValueError(f"{name}: expected a real numeric tensor, got dtype {x.dtype}")
        x = x.to(torch.float64)
    return x


def check_finite(name: str, x: Tensor) -> None:
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: expected finite values, found NaN or inf")


def check_trajectories_future(trajectories: Tensor, future: Tensor) -> None:
    """trajectories (B, M, T, 2) and future (B, T, 2) with B, M, T >= 1 (a mean over no
    sample would be NaN: the reference refuses an empty batch too)."""
    if trajectories.dim() != 4 or trajectories.shape[-1] != 2:
        raise ValueError(f"trajectories: expected shape (B, M, T, 2), got {tuple(trajectories.shape)}")
    b, m, t, _ = trajectories.shape
    if tuple(future.shape) != (b, t, 2):
        raise ValueError(f"future: expected shape ({b}, {t}, 2) to match trajectories, got {tuple(future.shape)}")
    if b < 1 or m < 1 or t < 1:
        raise ValueError(f"trajectories: expected B, M, T >= 1, got {tuple(trajectories.shape)}")


def decision_dtype(device: torch.device) -> torch.dtype:
    """The dtype of discrete decisions (best mode, ranking, misses): float64 as in the reference,
    so that float32 predictions get the reference's decisions on the same numbers (a float32
    FDE can tie where the float64 one does not); float32 only where a device has no float64."""
    return torch.float32 if device.type == "mps" else torch.float64

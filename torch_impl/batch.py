"""NumPy batches (the layout of `mmtp.spec.batch`) to torch tensors."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor

from mmtp.spec import FUTURE_KEY, INPUT_KEYS, Config, validate_batch
from mmtp.spec.arguments import exact_integers
from mmtp.spec.batch import check_working_range

OPTIONAL_KEYS = (FUTURE_KEY,)
# The NumPy dtype whose range a torch float dtype has (bfloat16's range is float32's).
_RANGE_OF = {torch.float16: np.float16, torch.bfloat16: np.float32, torch.float32: np.float32,
             torch.float64: np.float64}


def batch_to_tensors(batch: Mapping[str, np.ndarray], dtype: torch.dtype = torch.float32, device="cpu",
                     config: Config | None = None) -> dict[str, Tensor]:
    """Convert a batch to tensors on `device`: agents, lanes and future as `dtype`, masks as bool,
    lane_attributes as int64.

    Without `config` the arrays are converted as they are (padded slots keep whatever they
    hold; the model zeroes them), after checks of the keys and dtypes. With `config` the batch
    is first validated and cleaned by the contract's `mmtp.spec.validate_batch` (shapes, finite
    present slots, attribute ranges, a present target; padded slots zeroed), in the range of
    `dtype`, so a coordinate that float32 cannot hold is refused rather than becoming inf;
    present values beyond the dtype's working range (`mmtp.spec.batch.WORKING_RANGE`: 1e15 m
    for float32, past which its forward can overflow to NaN; 1e100 m for float64) are refused.

    Raises ValueError naming the key for a missing or unknown key or a wrong dtype.
    """
    if not isinstance(batch, Mapping):
        raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
    if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise ValueError(f"dtype: expected a floating-point torch.dtype, got {dtype!r}")
    missing = [k for k in INPUT_KEYS if k not in batch]
    unknown = sorted(k for k in batch if k not in INPUT_KEYS + OPTIONAL_KEYS)
    if missing or unknown:
        raise ValueError(f"batch: missing keys {missing}, unknown keys {unknown}; a batch holds "
                         f"{list(INPUT_KEYS)} and optionally {list(OPTIONAL_KEYS)}")
    if config is not None:
        batch = validate_batch(batch, config, dtype=_RANGE_OF.get(dtype, np.float64))
        check_working_range(batch, _RANGE_OF.get(dtype, np.float64))
    out = {}
    for key in batch:
        a = np.array(batch[key], order="C")  # a copy with positive strides (torch refuses negative ones)
        if key.endswith("_mask"):
            if a.dtype != np.bool_:
                raise ValueError(f"batch[{key!r}]: expected dtype bool, got {a.dtype}")
            out[key] = torch.tensor(a, dtype=torch.bool, device=device)
        elif key == "lane_attributes":
            out[key] = torch.tensor(exact_integers(f"batch[{key!r}]", a), dtype=torch.int64, device=device)
        else:
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise ValueError(f"batch[{key!r}]: expected a real numeric array, got dtype {a.dtype}")
            out[key] = torch.tensor(a, dtype=dtype, device=device)
    return out


__all__ = ["batch_to_tensors"]

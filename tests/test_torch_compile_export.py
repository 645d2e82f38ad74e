"""`torch.compile` and `torch.export` trace the whole model and agree with eager.

Compilation is slow on this CPU (~20 s cold, a few seconds with Inductor's cache warm), so
only the small configuration is compiled, once, in float32 (the deployment dtype).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmtp.conformance.batches import random_batch
from mmtp.spec import init_weights, small_config
from mmtp.spec import INPUT_KEYS as INPUTS  # the model's positional inputs, in order
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

# The exported graph runs the same ops as eager (observed: bit-identical); Inductor fuses and
# reorders float32 arithmetic, so the compiled model agrees to rounding. Errors are relative
# to each output's scale, as in test_torch_forward.
TOLERANCE = {torch.float32: 1e-5, torch.float64: 1e-12}
pytestmark = [pytest.mark.slow,  # minutes: torch.compile builds C++ (it needs a C++ compiler)
              pytest.mark.filterwarnings("ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")]


def model_and_args(dtype, batch_size=4, seed=0, **sizes):
    config = small_config()
    model = MultiModalTransformer(config).to(dtype).load_canonical(init_weights(config, 1)).eval()
    batch = random_batch(config, batch_size, seed, **sizes)
    for key in ("agents", "lanes"):  # padded slots hold NaN: the traced graphs must zero them too
        batch[key][~batch[key + "_mask" if key == "lanes" else "agents_mask"]] = np.nan
    x = batch_to_tensors(batch, dtype=dtype)
    return model, tuple(x[k] for k in INPUTS)


def assert_close(actual: dict, expected: dict, dtype):
    assert set(actual) == set(expected)
    for key, value in expected.items():
        got = actual[key].detach()
        assert got.shape == value.shape and got.dtype == value.dtype, key
        assert torch.isfinite(got).all(), key
        scale = max(float(value.abs().max()), 1e-30) if value.numel() else 1.0
        err = float((got - value).abs().max()) / scale if value.numel() else 0.0
        assert err <= TOLERANCE[dtype], f"{key}: {err:.2e}"


def test_torch_compile_fullgraph_agrees_with_eager():
    model, args = model_and_args(torch.float32)
    with torch.no_grad():
        eager = model(*args)
        compiled = torch.compile(model, fullgraph=True)  # fullgraph: no graph breaks anywhere
        assert_close(compiled(*args), eager, torch.float32)
        # same shapes, other values: the compiled graph is reused, not specialised on data
        _, other = model_and_args(torch.float32, seed=5)
        assert_close(compiled(*other), model(*other), torch.float32)


@pytest.mark.parametrize("dtype, num_lanes", [(torch.float32, None), (torch.float64, None), (torch.float32, 0)],
                         ids=["float32", "float64", "float32-no-lanes"])
def test_torch_export_agrees_with_eager(dtype, num_lanes):
    model, args = model_and_args(dtype, num_lanes=num_lanes)
    program = torch.export.export(model, args)
    with torch.no_grad():
        assert_close(program.module()(*args), model(*args), dtype)


def test_torch_export_with_dynamic_batch_agents_and_lanes():
    model, args = model_and_args(torch.float32)
    b, n, l = (torch.export.Dim(name, min=1, max=4096) for name in ("B", "N", "L"))
    dynamic = ({0: b, 1: n}, {0: b, 1: n}, {0: b, 1: l}, {0: b, 1: l}, {0: b, 1: l})
    program = torch.export.export(model, args, dynamic_shapes=dynamic)
    _, other = model_and_args(torch.float32, batch_size=7, seed=3, num_agents=6, num_lanes=11)
    with torch.no_grad():
        out = program.module()(*other)
        assert out["map_attention"].shape == (7, 3, 11, 4)
        assert_close(out, model(*other), torch.float32)

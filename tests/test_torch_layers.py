"""The torch layers on their own: masked softmax, both attention formulations, the LSTM."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmtp.reference.layers import lstm as reference_lstm
from mmtp.reference.layers import masked_softmax as reference_masked_softmax
from mmtp.reference.layers import multi_head_attention as reference_multi_head_attention
from mmtp.torch_impl.layers import LSTM, MultiHeadAttention, MultiModalAttention, masked_softmax


def test_masked_softmax_matches_reference_and_ignores_masked_scores():
    rng = np.random.default_rng(0)
    scores = rng.normal(0, 3, (4, 3, 7))
    mask = rng.random((4, 3, 7)) > 0.4
    mask[1, 2] = False  # an all-masked row
    ref = reference_masked_softmax(scores, mask)
    dirty = scores.copy()
    dirty[~mask] = np.nan
    dirty[0, 0, ~mask[0, 0]] = np.inf
    s = torch.tensor(dirty, requires_grad=True)
    out = masked_softmax(s, torch.from_numpy(mask))
    assert np.array_equal(out.detach().numpy() == 0, ref == 0)
    assert np.allclose(out.detach().numpy(), ref, rtol=1e-14, atol=1e-16)
    assert torch.equal(out[1, 2], torch.zeros(7, dtype=torch.float64))
    (out * torch.randn(4, 3, 7, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(s.grad).all() and (s.grad[torch.from_numpy(~mask)] == 0).all()
    empty = masked_softmax(torch.zeros(2, 0), torch.zeros(2, 0, dtype=torch.bool))
    assert empty.shape == (2, 0)


def test_masked_softmax_gradient():
    s = torch.randn(3, 5, dtype=torch.float64, requires_grad=True)
    mask = torch.tensor([[1, 1, 0, 1, 0], [0, 0, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    assert torch.autograd.gradcheck(lambda x: masked_softmax(x, mask), (s,))


@pytest.mark.filterwarnings("ignore:Anomaly Detection has been enabled:UserWarning")
def test_masked_softmax_never_overflows_at_masked_positions():
    """Present scores far below 0 (km-scale logits): nothing masked is exponentiated into inf,
    so the backward pass has no 0 * inf = NaN anywhere, even in branches it discards
    (`detect_anomaly` checks every backward function's output)."""
    scores = torch.tensor([[-1000.0, -1001.0, 5.0, float("nan")]], requires_grad=True)
    mask = torch.tensor([[True, True, False, False]])
    with torch.autograd.detect_anomaly():
        out = masked_softmax(scores, mask)
        (out * torch.tensor([[1.0, 2.0, 3.0, 4.0]])).sum().backward()
    p = 1.0 / (1.0 + np.exp(-1.0))  # softmax of (-1000, -1001) = (sigmoid(1), sigmoid(-1))
    assert np.allclose(out.detach().numpy(), [[p, 1.0 - p, 0.0, 0.0]], rtol=1e-6, atol=0)
    # d/ds_0 of (1 a_0 + 2 a_1) = a_0 (1 - (a_0 + 2 a_1)), d/ds_1 = a_1 (2 - (a_0 + 2 a_1))
    mean = p + 2.0 * (1.0 - p)
    assert np.allclose(scores.grad.numpy(), [[p * (1.0 - mean), (1.0 - p) * (2.0 - mean), 0.0, 0.0]], rtol=1e-5)


@pytest.mark.parametrize("formulation", ["fast", "literal"])
def test_multi_head_attention_matches_reference(formulation):
    torch.manual_seed(0)
    attention = MultiHeadAttention(embed_dim=8, num_heads=3, head_dim=5, formulation=formulation).double()
    for p in attention.parameters():  # non-zero biases everywhere, the key bias included
        torch.nn.init.uniform_(p, -0.5, 0.5)
    query, keys = torch.randn(4, 2, 8, dtype=torch.float64), torch.randn(4, 6, 8, dtype=torch.float64)
    mask = torch.rand(4, 6) > 0.3
    mask[2] = False
    params = {f"{n}.{k}": (v.T if v.dim() == 2 else v).detach().numpy()
              for n in ("query", "key", "value", "output") for k, v in getattr(attention, n).named_parameters()}
    ref_out, ref_w = reference_multi_head_attention(query.numpy(), keys.numpy(), mask.numpy(), params, 3)
    out, weights = attention(query, keys, mask)
    assert np.allclose(out.detach().numpy(), ref_out, rtol=1e-12, atol=1e-13)
    assert np.allclose(weights.detach().numpy(), ref_w, rtol=1e-12, atol=1e-15)


def test_fast_multi_modal_attention_keeps_the_zero_output_of_an_all_masked_query():
    """The fast formulation adds (sum_i a_i) b_V: zero, not b_V, when every key is masked."""
    torch.manual_seed(1)
    out = {}
    for formulation in ("fast", "literal"):
        torch.manual_seed(1)
        attention = MultiModalAttention(embed_dim=6, num_modes=4, formulation=formulation).double()
        torch.nn.init.uniform_(attention.value.bias, 1.0, 2.0)
        query, keys = torch.randn(3, 6, dtype=torch.float64), torch.randn(3, 9, 6, dtype=torch.float64)
        mask = torch.rand(3, 9) > 0.5
        mask[0] = False
        out[formulation] = attention(query, keys, mask)
    for f in ("fast", "literal"):
        assert torch.equal(out[f][0][0], torch.zeros(4, 6, dtype=torch.float64))
        assert torch.equal(out[f][1][0], torch.zeros(4, 9, dtype=torch.float64))
    assert torch.allclose(out["fast"][0], out["literal"][0], rtol=1e-12, atol=1e-14)
    assert torch.allclose(out["fast"][1], out["literal"][1], rtol=1e-12, atol=1e-15)


def test_lstm_matches_reference_and_gradients_match_finite_differences():
    torch.manual_seed(0)
    cell = LSTM(input_size=5, hidden_size=7).double()
    x = torch.randn(4, 6, 5, dtype=torch.float64, requires_grad=True)
    outputs, last = cell(x)
    ref_outputs, ref_last = reference_lstm(x.detach().numpy(), cell.weight_ih.detach().numpy().T,
                                           cell.weight_hh.detach().numpy().T, cell.bias.detach().numpy())
    assert np.allclose(outputs.detach().numpy(), ref_outputs, rtol=1e-13, atol=1e-15)
    assert np.array_equal(last.detach().numpy(), outputs[:, -1].detach().numpy())
    assert np.allclose(last.detach().numpy(), ref_last, rtol=1e-13, atol=1e-15)
    assert torch.autograd.gradcheck(lambda a: cell(a)[0], (x[:2, :3],))
    assert [n for n, _ in cell.named_parameters()] == ["weight_ih", "weight_hh", "bias"]  # one bias


# The LSTM's two computations (fused in inference, stepwise when autograd records) round
# differently; the bound is the documented one (torch_impl/layers/lstm.py), measured 4.4e-7 / 1.3e-15.
LSTM_PATHS_AGREE = {torch.float32: 1e-6, torch.float64: 1e-13}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("sizes", [(6, 16, 6), (64, 256, 16)], ids=["small", "paper"])
def test_lstm_fused_and_stepwise_agree_with_the_reference(dtype, sizes):
    """Both computations against the float64 reference, on 1, 3 and 40 sequences; and
    against each other within the documented bound."""
    c, h, t = sizes
    torch.manual_seed(0)
    cell = LSTM(input_size=c, hidden_size=h).to(dtype)
    args = [p.detach().double().numpy().T for p in (cell.weight_ih, cell.weight_hh)] + [cell.bias.detach().double().numpy()]
    for sequences in (1, 3, 40):
        x = torch.randn(sequences, t, c, dtype=dtype) * 3
        ref_outputs, ref_last = reference_lstm(x.double().numpy(), *args)
        with torch.no_grad():
            fused_outputs, fused_last = cell(x)
        stepwise_outputs, stepwise_last = cell(x)  # parameters require grad: the stepwise path
        assert stepwise_last.requires_grad and not fused_last.requires_grad
        for outputs, last in ((fused_outputs, fused_last), (stepwise_outputs.detach(), stepwise_last.detach())):
            assert np.abs(outputs.double().numpy() - ref_outputs).max() <= LSTM_PATHS_AGREE[dtype]
            assert np.abs(last.double().numpy() - ref_last).max() <= LSTM_PATHS_AGREE[dtype]
            assert torch.equal(last, outputs[:, -1])
        assert float((fused_outputs - stepwise_outputs.detach()).abs().max()) <= LSTM_PATHS_AGREE[dtype]


def test_lstm_runs_fused_only_where_autograd_records_nothing(monkeypatch):
    cell = LSTM(input_size=4, hidden_size=5)
    calls = []
    for path in ("_fused", "_stepwise"):
        real = getattr(LSTM, path)
        monkeypatch.setattr(LSTM, path, lambda self, x, seq, _real=real, _p=path: (calls.append(_p), _real(self, x, seq))[1])
    x = torch.randn(2, 3, 4)
    with torch.no_grad():
        cell(x)
    with torch.inference_mode():
        cell(x)
    cell(x)  # grad mode, parameters require grad
    cell.requires_grad_(False)
    cell(x)  # grad mode, nothing requires grad
    cell(x.requires_grad_(True))  # an input that requires grad
    assert calls == ["_fused", "_fused", "_stepwise", "_fused", "_stepwise"]
    outputs, last = cell(x.detach(), return_sequences=False)
    assert outputs is None and last.shape == (2, 5)

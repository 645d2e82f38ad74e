"""Each reference layer against an independent formulation (tests/independent.py), in float64."""

import math

import numpy as np
import pytest

from mmtp.reference import layers as L
from mmtp.reference.layers.attention import split_heads

import independent as ind


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def test_linear_matches_explicit_sum(rng):
    x, w, b = rng.normal(size=(3, 5)), rng.normal(size=(5, 4)), rng.normal(size=4)
    got = L.linear(x, w, b)
    assert got.shape == (3, 4)
    for r in range(3):
        np.testing.assert_allclose(got[r], ind.linear_loop(x[r], w, b), rtol=1e-13, atol=1e-13)


def test_elu_matches_scalar_definition_and_never_overflows():
    x = np.array([-1e4, -50.0, -1.0, -1e-12, 0.0, 1e-12, 2.5, 1e4])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        got = L.elu(x)
    np.testing.assert_allclose(got, [ind.elu_scalar(v) for v in x], rtol=1e-15, atol=1e-15)
    assert got[0] == -1.0 and got[-1] == 1e4


def test_sigmoid_is_stable_at_extremes():
    x = np.array([-1000.0, -30.0, 0.0, 30.0, 1000.0])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        got = L.sigmoid(x)
    np.testing.assert_allclose(got, [ind.sigmoid_scalar(v) for v in x], rtol=1e-15, atol=0)


def test_softmax_sums_to_one_and_is_shift_invariant(rng):
    x = rng.normal(size=(4, 7)) * 50
    p = L.softmax(x)
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(L.softmax(x + 1e3), p, rtol=1e-12)
    manual = np.exp(x[0] - x[0].max()) / np.exp(x[0] - x[0].max()).sum()
    np.testing.assert_allclose(p[0], manual, rtol=1e-14)


def test_layer_norm_matches_formula(rng):
    x = rng.normal(size=(2, 3, 8)) * 3 + 1
    gamma, beta = rng.normal(size=8), rng.normal(size=8)
    got = L.layer_norm(x, gamma, beta, 1e-5)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(got[idx], ind.layer_norm_loop(list(x[idx]), gamma, beta, 1e-5), rtol=1e-12, atol=1e-12)
    # with gamma = 1 and beta = 0 the output has mean 0 and (nearly) unit biased variance
    unit = L.layer_norm(x, np.ones(8), np.zeros(8), 1e-12)
    np.testing.assert_allclose(unit.mean(-1), 0.0, atol=1e-12)
    np.testing.assert_allclose(unit.var(-1), 1.0, rtol=1e-9)


def test_dropout_is_identity_at_inference_and_inverted_in_training(rng):
    x = rng.normal(size=(200, 300))
    assert L.dropout(x, 0.1) is x
    y = L.dropout(x, 0.25, np.random.default_rng(0))
    dropped = y == 0.0
    assert abs(dropped.mean() - 0.25) < 0.01
    np.testing.assert_allclose(y[~dropped], x[~dropped] / 0.75, rtol=1e-15)


def test_conv1d_matches_triple_loop(rng):
    x, w, b = rng.normal(size=(2, 9, 3)), rng.normal(size=(4, 3, 5)), rng.normal(size=5)
    got = L.conv1d(x, w, b)
    assert got.shape == (2, 6, 5)
    for s in range(2):
        np.testing.assert_allclose(got[s], ind.conv1d_loop(x[s], w, b), rtol=1e-12, atol=1e-12)


def test_conv1d_refuses_too_short_input(rng):
    with pytest.raises(ValueError, match="fewer than the kernel"):
        L.conv1d(rng.normal(size=(2, 3)), rng.normal(size=(4, 2, 1)), np.zeros(1))


def test_lstm_matches_scalar_step_loop(rng):
    x = rng.normal(size=(3, 6, 4))
    w, u, b = rng.normal(size=(4, 20)) * 0.5, rng.normal(size=(5, 20)) * 0.5, rng.normal(size=20) * 0.5
    outputs, last = L.lstm(x, w, u, b)
    assert outputs.shape == (3, 6, 5) and last.shape == (3, 5)
    np.testing.assert_array_equal(outputs[:, -1], last)
    for s in range(3):
        np.testing.assert_allclose(last[s], ind.lstm_loop(x[s], w, u, b), rtol=1e-12, atol=1e-13)


def test_lstm_gate_order_is_i_f_g_o():
    """A forget gate forced shut and an input gate forced open make c_t = g_t: only [i|f|g|o] gives this."""
    hidden = 1
    b = np.array([50.0, -50.0, 0.0, 50.0])  # i open, f shut, g from input, o open
    w = np.array([[0.0, 0.0, 1.0, 0.0]])  # the input drives only the g (cell candidate) block
    u = np.zeros((hidden, 4))
    x = np.array([[[0.3], [-0.7]]])
    _, h = L.lstm(x, w, u, b)
    assert h[0, 0] == pytest.approx(math.tanh(math.tanh(-0.7)), abs=1e-12)


def test_masked_softmax_conventions():
    scores = np.array([[1.0, np.nan, 3.0, np.inf], [0.0, 0.0, 0.0, 0.0]])
    mask = np.array([[True, False, True, False], [False, False, False, False]])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a = L.masked_softmax(scores, mask)
    np.testing.assert_allclose(a[0], [1 / (1 + math.e ** 2), 0, math.e ** 2 / (1 + math.e ** 2), 0], rtol=1e-15)
    np.testing.assert_array_equal(a[1], 0.0)  # fully masked: zeros, not NaN


def test_scaled_dot_product_attention_matches_double_loop(rng):
    q, k, v = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 5, 4)), rng.normal(size=(2, 5, 6))
    mask = np.array([[True, False, True, True, False], [False] * 5])
    out, weights = L.scaled_dot_product_attention(q, k, v, mask)
    assert out.shape == (2, 3, 6) and weights.shape == (2, 3, 5)
    for s in range(2):
        for i in range(3):
            o, a = ind.attention_loop(q[s, i], k[s], v[s], mask[s])
            np.testing.assert_allclose(out[s, i], o, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(weights[s, i], a, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(out[1], 0.0)


def test_split_heads_assigns_column_blocks():
    x = np.arange(2 * 3 * 6).reshape(2, 3, 6)
    h = split_heads(x, 3)
    assert h.shape == (2, 3, 3, 2)
    np.testing.assert_array_equal(h[1, 2, 0], x[1, 0, 4:6])


def _attention_params(rng, e, width, output=True):
    p = {}
    for name in ("query", "key", "value"):
        p[f"{name}.weight"] = rng.normal(size=(e, width)) * 0.3
        p[f"{name}.bias"] = rng.normal(size=width) * 0.1
    if output:
        p["output.weight"] = rng.normal(size=(width, e)) * 0.3
        p["output.bias"] = rng.normal(size=e) * 0.1
    return p


def test_multi_head_attention_with_width_not_dividing_model_width(rng):
    """3 heads of width 5 on 8-wide features (3 * 5 != 8, as 6 x 256 on 256 in the paper)."""
    e, heads, d = 8, 3, 5
    p = _attention_params(rng, e, heads * d)
    query, keys = rng.normal(size=(2, 1, e)), rng.normal(size=(2, 4, e))
    mask = np.array([[True, True, False, True], [True, False, False, False]])
    out, weights = L.multi_head_attention(query, keys, mask, p, heads)
    assert out.shape == (2, 1, e) and weights.shape == (2, heads, 1, 4)
    for s in range(2):
        outs, ws = ind.heads_loop(query[s, 0], keys[s], mask[s], p, heads)
        expected = ind.linear_loop(np.concatenate(outs), p["output.weight"], p["output.bias"])
        np.testing.assert_allclose(out[s, 0], expected, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(weights[s, :, 0], np.array(ws), rtol=1e-12, atol=1e-15)


def test_multi_modal_attention_keeps_heads_apart(rng):
    e, modes = 6, 4
    p = _attention_params(rng, e, modes * e, output=False)
    query, keys = rng.normal(size=(3, e)), rng.normal(size=(3, 7, e))
    mask = rng.random((3, 7)) < 0.6
    mask[2] = False  # nothing to attend to
    heads, weights = L.multi_modal_attention(query, keys, mask, p, modes)
    assert heads.shape == (3, modes, e) and weights.shape == (3, modes, 7)
    for s in range(3):
        outs, ws = ind.heads_loop(query[s], keys[s], mask[s], p, modes)
        np.testing.assert_allclose(heads[s], np.array(outs), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(weights[s], np.array(ws), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(heads[2], 0.0)
    # the heads really differ: averaging them would lose information
    assert np.ptp(heads[0], axis=0).max() > 1e-3


def test_feed_forward_and_encoder_block_match_loops(rng):
    e, f = 6, 10
    p = {"ffn.hidden.weight": rng.normal(size=(e, f)), "ffn.hidden.bias": rng.normal(size=f),
         "ffn.output.weight": rng.normal(size=(f, e)), "ffn.output.bias": rng.normal(size=e),
         "norm1.weight": rng.normal(size=e), "norm1.bias": rng.normal(size=e),
         "norm2.weight": rng.normal(size=e), "norm2.bias": rng.normal(size=e)}
    query, attended = rng.normal(size=(2, e)), rng.normal(size=(2, e))
    got = L.transformer_encoder_block(query, attended, p, 1e-5)
    for s in range(2):
        np.testing.assert_allclose(got[s], ind.block_loop(query[s], attended[s], p, 1e-5), rtol=1e-11, atol=1e-12)
    ffn = {k[4:]: v for k, v in p.items() if k.startswith("ffn.")}
    expected = ind.linear_loop(ind.elu_loop(ind.linear_loop(query[0], ffn["hidden.weight"], ffn["hidden.bias"])),
                               ffn["output.weight"], ffn["output.bias"])
    np.testing.assert_allclose(L.feed_forward(query, ffn)[0], expected, rtol=1e-12, atol=1e-12)


def test_masked_softmax_raises_no_warning_when_every_score_is_very_negative():
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a = L.masked_softmax(np.array([[-1000.0, -1001.0, 5.0]]), np.array([[True, True, False]]))
    np.testing.assert_allclose(a[0], [1 / (1 + math.exp(-1)), math.exp(-1) / (1 + math.exp(-1)), 0.0], rtol=1e-15)

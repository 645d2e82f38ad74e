"""Fuzzing the model's entry points: the reference forward, batch conversion and the torch
forward (float64 and float32), and loading canonical weights, on hostile batches and weights.

Oracles: the reference and `batch_to_tensors(config=...)` run the one validator, so they
refuse the same float64 batches; an accepted batch gives finite outputs (finite inputs within
the working range), and the torch model agrees with the reference (float64 to 1e-9, float32
to 1e-4 of the largest output, for coordinates up to 1e3 m); garbage in padded slots changes
nothing.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import torch
from conftest import examples, probe
from hypothesis import given
from hypothesis import strategies as st

from mmtp.reference import forward
from mmtp.scenes import synthetic_batch
from mmtp.spec import INPUT_KEYS, OUTPUT_KEYS, init_weights, small_config
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, state_dict_to_canonical
from mmtp.spec.batch import WORKING_RANGE

CONFIG = small_config()
NAMES = ("batch", "agents", "lanes", "lane_attributes", "agents_mask", "lanes_mask", "weights", "config", "future",
         "dtype")


@functools.lru_cache(maxsize=None)
def weights(seed: int = 0) -> dict:
    return init_weights(CONFIG, seed=seed)


@functools.lru_cache(maxsize=None)
def model(dtype: torch.dtype) -> MultiModalTransformer:
    return MultiModalTransformer(CONFIG).to(dtype).load_canonical(weights()).eval()


@functools.lru_cache(maxsize=None)
def clean_batch(seed: int) -> dict:
    return {k: v for k, v in synthetic_batch(CONFIG, n=2, seed=seed).items() if k in INPUT_KEYS}


@st.composite
def batches(draw):
    """A synthetic batch damaged in one way (or scaled), and whether only padded slots changed."""
    batch = {k: v.copy() for k, v in clean_batch(draw(st.integers(0, 3))).items()}
    kind = draw(st.sampled_from(["none", "scale", "scale", "present", "padded", "dtype", "attributes", "target",
                                 "missing", "extra", "shape", "empty lanes"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    key = draw(st.sampled_from(["agents", "lanes"]))
    mask = batch["agents_mask"] if key == "agents" else batch["lanes_mask"]
    hostile = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e39, 1e300, -0.0]))
    if kind == "scale":
        exponent = draw(st.integers(-300, 300))
        batch[key] = batch[key] * 10.0 ** exponent
    elif kind in ("present", "padded"):
        slots = np.argwhere(mask if kind == "present" else ~mask)
        if len(slots):
            b, s = slots[rng.integers(len(slots))]
            batch[key][b, s].flat[rng.integers(batch[key][b, s].size)] = hostile
            if kind == "padded":
                batch["lane_attributes" if key == "lanes" else "agents"][b, s] = 99 if key == "lanes" else np.nan
    elif kind == "dtype":
        target = draw(st.sampled_from(list(INPUT_KEYS)))
        batch[target] = draw(st.sampled_from([batch[target].astype(bool), batch[target].astype(np.complex128),
                                              batch[target].astype(str), batch[target].astype(np.float32),
                                              batch[target].astype(np.int8)]))
    elif kind == "attributes":
        batch["lane_attributes"][0, 0, draw(st.integers(0, 2))] = draw(st.sampled_from([-2, 3, 2, 127]))
    elif kind == "target":
        batch["agents_mask"][0, 0] = False
    elif kind == "missing":
        del batch[draw(st.sampled_from(list(INPUT_KEYS)))]
    elif kind == "extra":
        batch["bogus"] = np.zeros(1)
    elif kind == "shape":
        target = draw(st.sampled_from(list(INPUT_KEYS)))
        batch[target] = batch[target][..., :-1] if batch[target].shape[-1] > 1 else batch[target][..., None]
    elif kind == "empty lanes":
        for k in ("lanes", "lane_attributes", "lanes_mask"):
            batch[k] = batch[k][:, :0]
    return batch, kind


def _quiet(fn):
    def run():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return fn()
    return run


def _present_max(batch) -> float:
    try:
        a = np.where(batch["agents_mask"][:, :, None, None], batch["agents"], 0)
        l = np.where(batch["lanes_mask"][:, :, None, None], batch["lanes"], 0)
        return float(max(np.max(np.abs(a)), np.max(np.abs(l)) if l.size else 0.0))
    except (KeyError, TypeError, ValueError):
        return np.inf


def _torch_forward(batch, dtype):
    x = batch_to_tensors(batch, dtype, config=CONFIG)
    with torch.no_grad():
        return model(dtype)(*(x[k] for k in INPUT_KEYS))


@examples(short=30, long=1500)
@given(batches())
def test_forward_and_batch_conversion_on_hostile_batches(case):
    batch, kind = case
    ok_r, ref = probe("reference.forward", _quiet(lambda: forward(weights(), batch, CONFIG)), NAMES)
    ok_64, t64 = probe("torch float64 (batch_to_tensors + forward)", lambda: _torch_forward(batch, torch.float64),
                       NAMES)
    ok_32, t32 = probe("torch float32 (batch_to_tensors + forward)", lambda: _torch_forward(batch, torch.float32),
                       NAMES)
    big = _present_max(batch)
    if kind != "extra":  # batch_to_tensors refuses unknown keys the reference ignores
        assert ok_r == ok_64, f"{kind}: reference {'returned' if ok_r else ref}; torch float64 {'' if ok_64 else t64}"
    if not ok_r:
        assert not ok_32, f"{kind}: float32 accepted what the reference refused ({ref})"
        return
    for key in OUTPUT_KEYS:
        assert np.all(np.isfinite(ref[key])), (kind, key)
    if ok_64:
        for key in OUTPUT_KEYS:
            t = t64[key].numpy()
            assert np.all(np.isfinite(t)), (kind, key)
            if big <= 1e3 and t.size:
                assert np.max(np.abs(t - ref[key])) <= 1e-9 * max(1.0, np.max(np.abs(ref[key]))), (kind, key)
    if ok_32:
        assert big <= WORKING_RANGE["float32"], f"{kind}: float32 accepted |x| = {big:g}"
        for key in OUTPUT_KEYS:
            t = t32[key].double().numpy()
            assert np.all(np.isfinite(t)), (kind, key, big)
            if big <= 1e3 and t.size:
                assert np.max(np.abs(t - ref[key])) <= 1e-4 * max(1.0, np.max(np.abs(ref[key]))), (kind, key)


@examples(short=12, long=1000)
@given(st.integers(0, 3), st.data())
def test_padded_slot_garbage_changes_nothing(seed, data):
    batch = {k: v.copy() for k, v in clean_batch(seed).items()}
    want = forward(weights(), batch, CONFIG)
    for key, mask in (("agents", "agents_mask"), ("lanes", "lanes_mask")):
        padded = ~batch[mask]
        garbage = data.draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e39]))
        batch[key][padded] = garbage
    batch["lane_attributes"][~batch["lanes_mask"]] = data.draw(st.sampled_from([-7, 99]))
    got = forward(weights(), batch, CONFIG)
    t = _torch_forward(batch, torch.float64)
    for key in OUTPUT_KEYS:
        assert np.array_equal(got[key], want[key]), key
        assert np.allclose(t[key].numpy(), want[key], rtol=1e-9, atol=1e-12), key


@st.composite
def weight_sets(draw):
    w = {k: v.copy() for k, v in weights(draw(st.integers(0, 2))).items()}
    name = draw(st.sampled_from(sorted(w)))
    kind = draw(st.sampled_from(["none", "nan", "huge", "float32 max", "missing", "extra", "shape", "dtype",
                                 "string", "list"]))
    if kind == "nan":
        w[name].flat[0] = np.nan
    elif kind == "huge":
        w[name].flat[0] = 1e39
    elif kind == "float32 max":
        w[name].flat[0] = float(np.finfo(np.float32).max)
    elif kind == "missing":
        del w[name]
    elif kind == "extra":
        w["bogus.weight"] = np.zeros(3)
    elif kind == "shape":
        w[name] = w[name].reshape(-1)[:-1] if w[name].size > 1 else np.zeros((2, 2))
    elif kind == "dtype":
        w[name] = draw(st.sampled_from([w[name] > 0, w[name].astype(np.complex64), w[name].astype(np.int32)]))
    elif kind == "string":
        w[name] = w[name].astype(str)
    elif kind == "list":
        w[name] = w[name].tolist()
    return w, kind


@examples(short=20, long=1500)
@given(weight_sets(), st.sampled_from([torch.float32, torch.float64]))
def test_loading_hostile_canonical_weights(case, dtype):
    w, kind = case
    names = ("weights", "load_canonical", "entries", "entry") + tuple(weights())
    ok, loaded = probe(f"torch load_canonical {dtype}", lambda: MultiModalTransformer(CONFIG).to(dtype)
                       .load_canonical(w), names)
    ok_ref, _ = probe("reference check_weights (forward)", lambda: forward(w, clean_batch(0), CONFIG), names)
    if ok:
        back = loaded.canonical_weights()
        for k in weights():
            want = np.asarray(w[k], dtype=np.float64).astype(torch.empty(0, dtype=dtype).numpy().dtype)
            assert np.array_equal(back[k], want), k
            assert np.all(np.isfinite(back[k])), k
        again = state_dict_to_canonical({k: v.numpy() for k, v in loaded.state_dict().items()}, CONFIG)
        assert all(np.array_equal(again[k], back[k]) for k in back)
    if dtype == torch.float64:
        assert ok == ok_ref or kind == "dtype", f"{kind}: torch {'loaded' if ok else loaded}, reference {ok_ref}"


def test_entry_points_refuse_the_wrong_kind_of_argument():
    """The lead's fixes of issue 11, verified: each is a ValueError naming the argument."""
    import pytest

    batch = clean_batch(0)
    for call, name in ((lambda: forward("weights", batch, CONFIG), "weights"),
                       (lambda: forward(weights(), batch, "config"), "config"),
                       (lambda: forward(weights(), [1, 2], CONFIG), "batch"),
                       (lambda: batch_to_tensors(batch, torch.int64), "dtype"),
                       (lambda: MultiModalTransformer("config"), "config")):
        with pytest.raises(ValueError, match=name):
            call()
    canonical = state_dict_to_canonical({k: v.numpy() for k, v in model(torch.float64).state_dict().items()}, CONFIG)
    assert all(np.array_equal(canonical[k], weights()[k]) for k in weights())  # arrays accepted, exact

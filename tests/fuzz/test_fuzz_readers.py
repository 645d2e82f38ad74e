"""Fuzzing the two `.npz` readers (weights and scene caches) with damaged copies of real files.

A zip member carries a CRC-32, so a damaged archive can only be refused (ValueError naming
the file) or read back exactly as written: any other result is a silent change and fails.
"""

from __future__ import annotations

import functools
import os

import numpy as np
from conftest import examples, probe
from hypothesis import given
from hypothesis import strategies as st

from mmtp.scenes.cache import load_cache_file, save_samples
from mmtp.scenes.synthetic import synthetic_samples
from mmtp.spec import init_weights, load_weights, save_weights, small_config

CONFIG = small_config()


@st.composite
def damage(draw, data: bytes) -> bytes:
    """`data` flipped, truncated, cut, zeroed, grown or with a forged member size."""
    out = bytearray(data)
    kind = draw(st.sampled_from(["flip", "flip", "flips", "truncate", "zero", "append", "empty", "size"]))
    if kind == "flip":
        out[draw(st.integers(0, len(out) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif kind == "flips":
        for k in draw(st.lists(st.integers(0, len(out) - 1), min_size=2, max_size=16)):
            out[k] ^= draw(st.integers(1, 255))
    elif kind == "truncate":
        out = out[: draw(st.integers(0, len(out) - 1))]
    elif kind == "zero":
        start = draw(st.integers(0, len(out) - 1))
        out[start: start + draw(st.integers(1, 512))] = bytes(min(len(out) - start, 512))[: len(out[start:start + 512])]
    elif kind == "append":
        out += draw(st.binary(min_size=1, max_size=64))
    elif kind == "empty":
        out = bytearray()
    else:  # a forged uncompressed size in the first local file header (offset 22)
        out[22:26] = draw(st.integers(0, 2**32 - 1)).to_bytes(4, "little")
    return bytes(out)


@functools.lru_cache(maxsize=None)
def weights_file(folder: str) -> bytes:
    path = os.path.join(folder, "w.npz")
    save_weights(path, init_weights(CONFIG, seed=0), CONFIG)
    with open(path, "rb") as f:
        return f.read()


@functools.lru_cache(maxsize=None)
def cache_file(folder: str, compress: bool) -> bytes:
    path = os.path.join(folder, "c.npz")
    save_samples(path, synthetic_samples(CONFIG, 3, seed=0), CONFIG, meta={"scene_id": "s"}, compress=compress)
    with open(path, "rb") as f:
        return f.read()


@examples(short=25, long=8000)
@given(st.data())
def test_load_weights_on_damaged_files(tmp_path_factory, data):
    folder = str(tmp_path_factory.getbasetemp())
    original = weights_file(folder)
    path = tmp_path_factory.mktemp("w") / "damaged.npz"
    path.write_bytes(data.draw(damage(original)))
    ok, result = probe("spec.load_weights", lambda: load_weights(path), [str(path), repr(str(path))])
    if ok:
        w, config = result
        want = init_weights(CONFIG, seed=0)
        assert config == CONFIG and sorted(w) == sorted(want)
        assert all(np.array_equal(w[k], want[k]) for k in want)


@examples(short=25, long=8000)
@given(st.data(), st.booleans())
def test_load_cache_file_on_damaged_files(tmp_path_factory, data, compress):
    folder = str(tmp_path_factory.getbasetemp())
    original = cache_file(folder, compress)
    good = tmp_path_factory.mktemp("c") / "good.npz"
    good.write_bytes(original)
    want, want_meta = load_cache_file(good)
    path = good.with_name("damaged.npz")
    path.write_bytes(data.draw(damage(original)))
    ok, result = probe("scenes.load_cache_file", lambda: load_cache_file(path), [str(path), repr(str(path))])
    if ok:
        arrays, meta = result
        assert meta == want_meta and sorted(arrays) == sorted(want)
        assert all(np.array_equal(arrays[k], want[k]) for k in want)

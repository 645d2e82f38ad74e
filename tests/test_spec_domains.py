"""The contract's domain (`mmtp.spec.domains`): each declared value is made as declared, the
checks admit everything declared and refuse what lies outside, and every Config field has a
rule. Each property is stated independently of the code that makes it (flags, sets, bounds)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mmtp.spec import Config, domains, small_config, validate_batch
from mmtp.spec.arguments import real_array
from mmtp.spec.domains import (ANGLE_CONVENTIONS, CONFIG_FIELDS, DIMENSIONS, HISTORY_GAPS, INT_DTYPES, LAYOUTS,
                               MODEL_FIELDS, REAL_DTYPES, SLOT_PATTERNS, arrange, as_dtype, copy_in_layout, layout_of,
                               missing_steps, present_slots, represent_angles, undrawn)

A = np.arange(2 * 3 * 4, dtype=np.float64).reshape(2, 3, 4) - 7.5


# ---- layouts -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("layout", LAYOUTS)
def test_each_layout_holds_the_same_values_in_its_memory_order(layout):
    a = arrange(A, layout)
    assert a.dtype == A.dtype and a.shape == A.shape and np.array_equal(a, A)
    assert layout_of(a) == layout
    expected = {"C": (True, False, True), "F": (False, True, True), "strided": (False, False, True),
                "reversed": (False, False, True), "readonly": (True, False, False)}[layout]
    assert (a.flags.c_contiguous, a.flags.f_contiguous, a.flags.writeable) == expected
    if layout == "reversed":
        assert all(s < 0 for s in a.strides)
    if layout == "strided":
        assert a.strides[-1] == 2 * a.itemsize


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_private_copy_keeps_the_layout_and_owns_its_memory(layout):
    a = arrange(A, layout)
    c = copy_in_layout(a)
    assert np.array_equal(c, A) and c.strides == a.strides and c.flags.writeable == a.flags.writeable
    assert not np.shares_memory(a, c)
    if c.flags.writeable:
        c[0, 0, 0] = 99.0
        assert a[0, 0, 0] == A[0, 0, 0]


def test_layouts_of_scalars_and_empty_arrays():
    assert np.array_equal(arrange(np.float64(3.0), "strided"), 3.0)
    empty = np.zeros((2, 0, 3))
    assert copy_in_layout(arrange(empty, "strided")).shape == (2, 0, 3)
    with pytest.raises(ValueError, match="layout"):
        arrange(A, "diagonal")


# ---- dtypes -----------------------------------------------------------------------------------------------

def test_values_in_a_narrower_dtype_are_the_nearest_it_holds():
    a = np.array([300.7, -3.5, 2.4, -200.0])
    assert as_dtype(a, "int8").tolist() == [127, -4, 2, -128]  # rounded, then clipped: never wrapped
    assert as_dtype(a, "uint8").tolist() == [255, 0, 2, 0]
    assert as_dtype(np.array([1e6, -1e6]), "float16").tolist() == [65504.0, -65504.0]
    assert as_dtype(a, "float32").dtype == np.float32 and as_dtype(a, "bool").dtype == np.bool_


@pytest.mark.parametrize("dtype", REAL_DTYPES)
def test_every_admitted_dtype_is_accepted_and_longdouble_is_refused(dtype):
    domains.accepted_dtype("x", dtype)
    assert real_array("x", np.ones(3, dtype=dtype)).dtype == np.float64
    with pytest.raises(ValueError, match="x: dtype .* is not accepted"):
        domains.accepted_dtype("x", np.longdouble if np.dtype(np.longdouble).itemsize > 8 else np.complex64)


def _batch(config=None, **kw):
    from mmtp.conformance.batches import build_batch

    config = config or small_config()
    return build_batch(config, batch_size=2, num_agents=4, num_lanes=5, seed=3, **kw), config


@pytest.mark.parametrize("dtype", INT_DTYPES)
def test_validate_batch_reads_attributes_of_every_integer_dtype_padded_lanes_included(dtype):
    batch, config = _batch()
    batch["lanes_mask"][:, 0] = False  # a padded lane: its attributes hold anything
    want = validate_batch(batch, config)["lane_attributes"]
    attributes = np.where(batch["lane_attributes"] < 0, 0, batch["lane_attributes"]) if dtype[0] == "u" else \
        batch["lane_attributes"]
    got = validate_batch({**batch, "lane_attributes": attributes.astype(dtype)}, config)["lane_attributes"]
    assert got.dtype == np.int64 and (got[:, 0] == -1).all()
    present = batch["lanes_mask"][..., None] & (batch["lane_attributes"] >= 0)
    assert np.array_equal(got[np.broadcast_to(present, got.shape)], want[np.broadcast_to(present, want.shape)])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_validate_batch_reads_every_layout_as_values(layout):
    batch, config = _batch()
    want = validate_batch(batch, config)
    got = validate_batch({k: arrange(v, layout) for k, v in batch.items()}, config)
    assert all(np.array_equal(got[k], want[k]) for k in want)


def test_validate_batch_refuses_longdouble_and_an_unsigned_attribute_out_of_range():
    batch, config = _batch()
    if np.dtype(np.longdouble).itemsize > 8:
        with pytest.raises(ValueError, match=r"batch\['agents'\]: dtype .* is not accepted"):
            validate_batch({**batch, "agents": batch["agents"].astype(np.longdouble)}, config)
    attributes = np.zeros(batch["lane_attributes"].shape, np.uint64)
    attributes[0, 0, 0] = 2**63 + 5  # more than int64 holds: named as it is, not wrapped
    batch["lanes_mask"][0, 0] = True
    with pytest.raises(ValueError, match=f"value {2**63 + 5} at"):
        validate_batch({**batch, "lane_attributes": attributes}, config)


# ---- value dimensions ----------------------------------------------------------------------------------------

def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [start, end) of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2], edges[1::2]))


@pytest.mark.parametrize("pattern", HISTORY_GAPS)
def test_history_gap_patterns(pattern):
    for steps in (1, 2, 3, 8):
        for seed in range(30):
            gap = missing_steps(pattern, steps, np.random.default_rng(seed))
            assert gap.shape == (steps,) and gap.dtype == np.bool_
            runs = _runs(gap)
            if pattern == "all":
                assert gap.all()
            elif pattern == "none" or steps < 2:
                assert not gap.any()
            elif pattern == "leading":
                assert len(runs) == 1 and runs[0][0] == 0 and runs[0][1] < steps
            elif pattern == "trailing":
                assert len(runs) == 1 and runs[0][1] == steps and runs[0][0] > 0
            elif pattern == "middle" and steps >= 3:
                assert len(runs) == 1 and 0 < runs[0][0] and runs[0][1] < steps
            elif pattern == "scattered":
                assert not gap.all()
    scattered = [missing_steps("scattered", 8, np.random.default_rng(s)) for s in range(30)]
    assert any(len(_runs(g)) > 1 for g in scattered)  # gaps in several places
    with pytest.raises(ValueError, match="history gaps"):
        missing_steps("sometimes", 8, np.random.default_rng(0))


@pytest.mark.parametrize("pattern", SLOT_PATTERNS)
def test_slot_patterns(pattern):
    for slots in (0, 1, 5):
        for seed in range(20):
            present = present_slots(pattern, slots, np.random.default_rng(seed), padding=0.5)
            assert present.shape == (slots,)
            count = int(present.sum())
            if pattern == "all_present":
                assert count == slots
            elif pattern == "none_present":
                assert count == 0
            elif pattern == "prefix" and slots:
                assert count >= 1 and present[:count].all()
            elif pattern == "suffix" and slots:
                assert count >= 1 and present[slots - count:].all()
    assert present_slots("random", 1000, np.random.default_rng(0), padding=0.3).mean() == pytest.approx(0.7, abs=0.05)
    with pytest.raises(ValueError, match="slot pattern"):
        present_slots("most", 3, np.random.default_rng(0))


@pytest.mark.parametrize("convention", ANGLE_CONVENTIONS)
def test_angle_conventions_keep_the_direction(convention):
    a = np.random.default_rng(1).uniform(-math.pi, math.pi, (50,))
    b = represent_angles(a, convention, np.random.default_rng(2))
    moved = b != a
    if convention == "wrapped":
        assert not moved.any()
        return
    assert 0 < moved.sum() < a.size  # some, not all
    if convention == "boundary":
        assert set(np.abs(b[moved]).tolist()) == {math.pi}
    else:
        turns = (b - a) / (2 * math.pi)
        assert np.allclose(turns, np.round(turns)) and (np.abs(np.round(turns[moved])) >= 1).all()
        assert (np.abs(np.round(turns)) <= 3).all() and np.abs(b).max() > math.pi
    with pytest.raises(ValueError, match="angles"):
        represent_angles(a, "degrees", np.random.default_rng(0))


def test_number_types():
    assert domains.as_number_type(0.5, "python") == 0.5 and type(domains.as_number_type(0.5, "python")) is float
    assert type(domains.as_number_type(0.5, "numpy")) is np.float32  # exact in float32
    assert type(domains.as_number_type(0.3, "numpy")) is np.float64 and domains.as_number_type(0.3, "numpy") == 0.3
    assert type(domains.as_number_type(3, "numpy")) is np.int64 and type(domains.as_number_type(6, "numpy")) is np.int32
    assert domains.as_number_type(True, "numpy") is True


def test_every_dimension_lists_distinct_values_and_undrawn_names_what_is_missing():
    for d in DIMENSIONS.values():
        assert len(d.values) >= 2 and len(set(map(domains.value_key, d.values))) == len(d.values), d.name
    counts = {f"{d.name}={domains.value_key(v)}": 1 for d in DIMENSIONS.values() for v in d.values}
    assert undrawn(counts) == []
    del counts["agents.history_gaps='middle'"]
    counts["agents.layout='F'"] = 0
    assert undrawn(counts) == ["agents.layout='F'", "agents.history_gaps='middle'"]


# ---- the configuration --------------------------------------------------------------------------------------

def test_every_config_field_has_a_domain_and_the_model_fields_three_probes():
    assert list(CONFIG_FIELDS) == [f.name for f in dataclasses.fields(Config)]
    small = small_config()
    for name in MODEL_FIELDS:
        probes = CONFIG_FIELDS[name].probes
        assert len(probes) == 3 and probes[0] == getattr(small, name) and len(set(probes)) == 3, name
    assert {"layer_norm_eps", "lane_attribute_classes", "agent_state_dim", "decoder_hidden"} <= set(MODEL_FIELDS)
    assert "learning_rate" not in MODEL_FIELDS


@pytest.mark.parametrize("name", list(CONFIG_FIELDS))
def test_each_config_field_is_checked_against_its_rule(name):
    field = CONFIG_FIELDS[name]
    base = small_config()
    good = getattr(base, name)
    field.check(good)
    bad = {"int": [field.low - 1, 2.0, True, "3"], "ints": [(), (0,), [1, 2], (1, True)],
           "float": [float("nan"), float("inf"), True, "1"]}[field.kind]
    if field.kind == "float":
        bad.append(field.low if field.open_low else field.low - 1e-9)
        if field.high is not None:
            bad.append(field.high)
    for value in bad:
        with pytest.raises(ValueError, match=rf"Config\.{name}: expected"):
            field.check(value)
        with pytest.raises(ValueError, match=rf"Config\.{name}"):
            base.replace(**{name: value})
    if field.kind == "int":
        field.check(int(field.low))
    if field.kind == "float" and not field.open_low:
        field.check(field.low)


def test_the_kernel_may_be_as_long_as_the_history_not_longer():
    base = small_config()
    assert base.replace(conv_kernel=base.history_steps).conv_steps == 1
    with pytest.raises(ValueError, match="conv_kernel: expected <= history_steps"):
        base.replace(conv_kernel=base.history_steps + 1)

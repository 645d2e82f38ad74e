"""The contract's checks, seen through both implementations: a check is written once, so the
reference and the torch model refuse the same inputs with the same message, and accept the
same ones. Plus the contract's own guarantees: the safe `.npz` reader refuses by the zip
headers before inflating, and the distances stay finite at extreme but finite scales."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
import torch

from mmtp import reference
from mmtp import torch_impl
from mmtp.spec import Config, init_weights, load_weights, save_weights, small_config, validate_batch
from mmtp.spec.npz import read_npz

CONFIG = small_config()


def predictions(seed=0, b=3, m=4, t=5):
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)
    trajectories = future[:, None] + rng.normal(0.0, 2.0, (b, m, t, 2))
    return trajectories, rng.normal(0.0, 2.0, (b, m)), future, rng.dirichlet(np.ones(m), b)


def both_losses(y, s, f, **kw):
    """Each implementation's loss on the same inputs: the refusal (message) or the value."""
    out = []
    for fn in (reference.loss, lambda *a, **k: torch_impl.loss(*(torch.as_tensor(x) for x in a), **k)):
        try:
            out.append(float(fn(y, s, f, **kw)["loss"]))
        except ValueError as exc:
            out.append(str(exc))
    return out


@pytest.mark.parametrize("kwargs, message", [
    (dict(alpha=float("nan")), "alpha: expected a finite number >= 0"),
    (dict(alpha=-0.1), "alpha: expected a finite number >= 0"),
    (dict(alpha=True), "alpha: expected a finite number >= 0"),
    (dict(beta=0.0), "beta: expected a finite number > 0"),
    (dict(beta=-1.0), "beta: expected a finite number > 0"),
    (dict(beta=float("inf")), "beta: expected a finite number > 0"),
    (dict(alpha="0.5"), "alpha: expected a finite number >= 0"),
])
def test_both_losses_refuse_the_same_arguments_with_the_same_message(kwargs, message):
    y, s, f, _ = predictions()
    ref, tch = both_losses(y, s, f, **kwargs)
    assert ref == tch and ref.startswith(message)


def test_both_losses_accept_numpy_scalars_and_agree():
    y, s, f, _ = predictions()
    ref, tch = both_losses(y, s, f, alpha=np.float32(2.0), beta=np.float64(0.25))
    assert isinstance(ref, float) and ref == pytest.approx(tch, rel=1e-12)


def both_metrics(y, f, p, **kw):
    out = []
    for fn in (reference.evaluate, torch_impl.evaluate):
        try:
            out.append(fn(y, f, p, **kw)["minFDE"])
        except ValueError as exc:
            out.append(str(exc))
    return out


@pytest.mark.parametrize("kwargs, message", [
    (dict(k=0), "k: expected an int >= 1"),
    (dict(k=2.0), "k: expected an int >= 1"),
    (dict(k=True), "k: expected an int >= 1"),
    (dict(miss_threshold=float("nan")), "miss_threshold: expected a finite number >= 0"),
    (dict(miss_threshold=-1), "miss_threshold: expected a finite number >= 0"),
    (dict(convention="argoverse3"), "convention: expected one of"),
    (dict(convention="argoverse2", k=3), "trajectories: Argoverse 2 scores at most k = 3 modes, got 4"),
])
def test_both_metrics_refuse_the_same_arguments_with_the_same_message(kwargs, message):
    y, _, f, p = predictions()
    ref, tch = both_metrics(y, f, p, **kwargs)
    assert ref == tch and ref.startswith(message)


@pytest.mark.parametrize("probabilities, message", [
    (lambda p: p * 1e308 * 10, "probabilities: expected finite values >= 0"),
    (lambda p: np.full_like(p, 1e308), "probabilities: the scored modes' probabilities sum to more than"),
    (lambda p: np.zeros_like(p), "probabilities: the scored modes' probabilities sum to 0"),
    (lambda p: -p, "probabilities: expected finite values >= 0"),
    (lambda p: p.astype(bool), "probabilities: expected a real numeric array"),
])
def test_both_metrics_refuse_the_same_probabilities(probabilities, message):
    y, _, f, p = predictions()
    with np.errstate(over="ignore"):
        bad = probabilities(p)
    ref, tch = both_metrics(y, f, bad)
    assert ref == tch and ref.startswith(message)


def test_an_int64_k_is_accepted_by_both():
    y, _, f, p = predictions()
    ref, tch = both_metrics(y, f, p, k=np.int64(2))
    assert ref == pytest.approx(tch, rel=1e-12)


@pytest.mark.parametrize("scale", [1e-300, 1e-150, 1.0, 1e150, 1e200, 1e300])
def test_distances_are_exact_and_finite_at_extreme_finite_scales(scale):
    """FDE by hypot, in both implementations: finite wherever the differences are, and equal to
    the scale times the unit-scale answer (the norm is homogeneous; squaring would overflow at
    1e200 and underflow at 1e-300)."""
    y, s, f, p = predictions(b=2, m=3, t=4)
    y, f = y * scale / 4, f * scale / 4  # differences stay below the largest float at 1e300
    unit = reference.evaluate(y / scale, f / scale, p)
    for fn, cast in ((reference.evaluate, np.asarray), (torch_impl.evaluate, torch.as_tensor)):
        got = fn(cast(y), cast(f), cast(p))
        assert np.isfinite(got["minFDE"]) and got["minFDE"] == pytest.approx(unit["minFDE"] * scale, rel=1e-12)
        assert np.array_equal(np.asarray(got["best_mode"]), unit["best_mode"])
    ref = reference.loss(y, s, f)
    assert np.isfinite(ref["loss"]) and np.array_equal(ref["best_mode"], reference.loss(y / scale, s, f / scale)["best_mode"])
    tch = torch_impl.loss(torch.as_tensor(y), torch.as_tensor(s), torch.as_tensor(f))
    assert torch.isfinite(tch["loss"]) and float(tch["loss"]) == pytest.approx(float(ref["loss"]), rel=1e-12)


def test_a_float32_batch_refuses_coordinates_float32_cannot_hold():
    from mmtp.conformance.batches import random_batch

    batch = random_batch(CONFIG, 2, seed=0)
    batch["lanes"] = batch["lanes"].copy()
    batch["lanes"][0, 0, 0, 0] = 1e39  # finite in float64, inf in float32
    batch["lanes_mask"] = batch["lanes_mask"].copy()
    batch["lanes_mask"][0, 0] = True
    validate_batch(batch, CONFIG)  # float64 holds it
    with pytest.raises(ValueError, match=r"batch\['lanes'\]: non-finite value in a present slot \(or one that "
                                         r"float32 cannot hold\), first at index \[0, 0, 0, 0\]"):
        torch_impl.batch_to_tensors(batch, torch.float32, config=CONFIG)
    assert torch.isfinite(torch_impl.batch_to_tensors(batch, torch.float64, config=CONFIG)["lanes"]).all()


def test_weights_that_overflow_float32_are_refused_by_a_float32_model():
    weights = init_weights(CONFIG, 0)
    weights["score_decoder.layers.0.bias"] = weights["score_decoder.layers.0.bias"].copy()
    weights["score_decoder.layers.0.bias"][0] = 1e39
    with pytest.raises(ValueError, match=r"values too large for the model's dtype torch.float32 in "
                                         r"\['score_decoder.layers.0.bias'\]"):
        torch_impl.MultiModalTransformer(CONFIG).load_canonical(weights)
    torch_impl.MultiModalTransformer(CONFIG).double().load_canonical(weights)  # float64 holds it


def test_state_dict_to_canonical_takes_numpy_arrays():
    model = torch_impl.MultiModalTransformer(CONFIG).double().load_canonical(init_weights(CONFIG, 1))
    as_arrays = {k: v.numpy() for k, v in model.state_dict().items()}
    back = torch_impl.state_dict_to_canonical(as_arrays, CONFIG)
    for name, value in init_weights(CONFIG, 1).items():
        assert np.array_equal(back[name], value), name


def test_canonical_weights_are_a_snapshot_not_a_view_of_the_parameters():
    model = torch_impl.MultiModalTransformer(CONFIG).double().load_canonical(init_weights(CONFIG, 1))
    snapshot = model.canonical_weights()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    for name, value in init_weights(CONFIG, 1).items():  # 1-D entries (biases, norms) included
        assert np.array_equal(snapshot[name], value), name


def _npz_with_header(shape, dtype="<f8") -> bytes:
    """A tiny .npz whose one member declares `shape` but holds no data (a hostile header)."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("x.npy", buf.getvalue())
    return out.getvalue()


def test_the_npz_reader_refuses_a_huge_declared_member_before_inflating(tmp_path):
    path = tmp_path / "bomb.npz"
    path.write_bytes(_npz_with_header((10**6, 10**6)))  # 8 TB declared in ~200 bytes
    with pytest.raises(ValueError, match=r"'.*bomb.npz' declares entries larger than \d+ bytes: \['x'\]"):
        read_npz(path, "test")
    seen = []
    with pytest.raises(ValueError, match="refused by its headers"):
        read_npz(path, "test", max_member_bytes=10**15,
                 check_headers=lambda h: seen.append(h) or (_ for _ in ()).throw(ValueError("refused by its headers")))
    assert seen == [{"x": ((10**6, 10**6), np.dtype("<f8"))}]


def test_load_weights_checks_shapes_from_the_headers_before_reading_arrays(tmp_path):
    config = small_config()
    path = tmp_path / "w.npz"
    save_weights(path, init_weights(config, 0), config)
    raw = io.BytesIO(path.read_bytes())
    out = io.BytesIO()
    with zipfile.ZipFile(raw) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "score_decoder.layers.0.weight.npy":
                data = _npz_member_declaring((1000, 1000))  # a header that lies, with no data behind it
            dst.writestr(info.filename, data)
    path.write_bytes(out.getvalue())
    with pytest.raises(ValueError, match=r"weights do not match the file's configuration: wrong shape 1: "
                                         r"\['score_decoder.layers.0.weight: expected"):
        load_weights(path)


def _npz_member_declaring(shape) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


@pytest.mark.parametrize("content, message", [
    (b"", "is not a readable .npz file"),
    (b"PK\x03\x04 torn", "is not a readable .npz file"),
    (b"\x93NUMPY not a zip", "is not a readable .npz file"),
])
def test_the_npz_reader_names_the_file_for_any_damage(tmp_path, content, message):
    path = tmp_path / "damaged.npz"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=f"test: '.*damaged.npz' {message}"):
        read_npz(path, "test")


def test_config_files_are_read_in_one_place_with_named_errors(tmp_path):
    good = tmp_path / "c.json"
    good.write_text(small_config().to_json())
    assert Config.from_file(good) == small_config()
    cases = {tmp_path: "cannot be read as JSON text", tmp_path / "list.json": "expected a JSON object",
             tmp_path / "bad.json": "not valid JSON", tmp_path / "bin.json": "cannot be read as JSON text"}
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    for path, message in cases.items():
        with pytest.raises(ValueError, match=f"config file '{path}'.*{message}"):
            Config.from_file(path)
    with pytest.raises(FileNotFoundError):
        Config.from_file(tmp_path / "missing.json")

"""Golden vectors: export then check (reference, torch float32 and float64), the manifest's
promises (hashes, listings, tolerances, safe paths), a changed number caught by case and
output, the planted ties and threshold exact in both precisions, safetensors read back by
the `safetensors` package, and the committed set. The ports' runs are in test_ports_*.py."""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from mmtp.cli import main as mmtp_main
from mmtp.conformance.vectors.check import check_vectors
from mmtp.conformance.vectors.export import export_vectors
from mmtp.conformance.vectors.format import read_manifest, verify_files, write_manifest
from mmtp.spec.files import sha256_of
from mmtp.spec import Config, init_weights, load_weights, parameter_shapes, read_npz, small_config

COMMITTED = Path(__file__).resolve().parent / "data" / "vectors" / "small"


@pytest.fixture(scope="module")
def vector_set(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("vectors") / "set"
    export_vectors(root, small_config(), seed=0)
    return root


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _rehash(root: Path, relative: str) -> None:
    """Update the manifest's sha256 and size of one file (so a deliberate change passes the hash check)."""
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["files"][relative] = {"sha256": sha256_of(root / relative), "bytes": (root / relative).stat().st_size}
    write_manifest(root, manifest)  # a deliberate edit, its digest renewed


# ---- export then check --------------------------------------------------------------------------------

@pytest.mark.parametrize("impl", ["reference", "torch", "torch64"])
def test_exported_set_passes_reference_and_torch(vector_set, impl):
    report = check_vectors(vector_set, impl)
    assert report.exit_code == 0, report.table()
    assert not [r for r in report.rows if r.status == "not supported"]
    cases = {r.case for r in report.rows}
    assert {"no_neighbours", "no_lanes", "full_padding_junk", "ties", "miss_threshold", "single_mode",
            "large_coordinates", "unknown_lane_attributes", "partial_histories"} <= cases
    if impl == "torch":  # float32 is really compared, not within a tolerance so loose it passes anything
        worst = report.worst()  # measured over the sets of seeds 0-3: 0.11 to 0.70 (large_coordinates)
        assert 0 < worst.ratio < 0.8


def test_changing_one_expected_number_fails_naming_case_and_output(vector_set, tmp_path, capsys):
    root = _copy(vector_set, tmp_path)
    relative = "cases/padding_junk.npz"
    arrays = read_npz(root / relative)
    arrays["forward.scores"] = arrays["forward.scores"].copy()
    arrays["forward.scores"][1, 2] += 1e-3  # one number, well above the float64 tolerance
    with open(root / relative, "wb") as f:
        np.savez_compressed(f, **arrays)
    _rehash(root, relative)
    report = check_vectors(root, "reference")
    failed = [(r.case, r.output) for r in report.failed]
    assert failed == [("padding_junk", "forward.scores")]
    assert "at (1, 2)" in report.failed[0].detail
    code = mmtp_main(["vectors", "check", str(root), "--impl", "reference"])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAILED: case 'padding_junk', output 'forward.scores'" in out


def test_a_file_that_does_not_match_its_hash_is_refused_by_name(vector_set, tmp_path, capsys):
    root = _copy(vector_set, tmp_path)
    path = root / "weights" / "main.safetensors"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01  # one bit of the last weight
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"'weights/main\.safetensors': sha256 .* does not match"):
        check_vectors(root, "reference")
    assert mmtp_main(["vectors", "check", str(root), "--impl", "reference"]) == 2
    assert "weights/main.safetensors" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["../outside.npz", "/etc/passwd", "cases/../../x.npz", "cases\\x.npz", "C:/x.npz", ""])
def test_paths_cannot_leave_the_folder(vector_set, tmp_path, bad):
    root = _copy(vector_set, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["cases"][0]["file"] = bad
    manifest["files"][bad] = {"sha256": "0" * 64}
    write_manifest(root, manifest)  # a deliberate edit, its digest renewed
    with pytest.raises(ValueError, match="path"):
        check_vectors(root, "reference")


def test_a_link_out_of_the_folder_is_refused(vector_set, tmp_path):
    root = _copy(vector_set, tmp_path)
    outside = tmp_path / "outside.npz"
    shutil.copy(root / "cases" / "typical.npz", outside)
    (root / "cases" / "typical.npz").unlink()
    os.symlink(outside, root / "cases" / "typical.npz")
    with pytest.raises(ValueError, match="resolves outside the vector folder"):
        verify_files(root, read_manifest(root))


def test_an_unlisted_file_is_refused(vector_set, tmp_path):
    root = _copy(vector_set, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    del manifest["files"]["cases/ties.npz"]
    write_manifest(root, manifest)  # a deliberate edit, its digest renewed
    with pytest.raises(ValueError, match=r"'cases/ties\.npz' is used but not listed"):
        check_vectors(root, "reference")


def test_an_array_that_differs_from_its_listing_is_refused(vector_set, tmp_path):
    root = _copy(vector_set, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["cases"][0]["arrays"]["forward.scores"]["shape"] = [9, 9]
    write_manifest(root, manifest)  # a deliberate edit, its digest renewed
    with pytest.raises(ValueError, match="arrays differ from the manifest"):
        check_vectors(root, "reference")


# ---- what the manifest promises ---------------------------------------------------------------------------

def test_manifest_lists_every_file_array_and_tolerance(vector_set):
    manifest = read_manifest(vector_set)
    on_disk = sorted(str(p.relative_to(vector_set)) for p in vector_set.rglob("*") if p.is_file())
    assert sorted(manifest["files"]) == [p for p in on_disk if p != "manifest.json"]
    for relative, entry in manifest["files"].items():
        assert entry["sha256"] == sha256_of(vector_set / relative)
    for case in manifest["cases"]:
        assert case["description"] and "\n" not in case["description"]
        arrays = read_npz(vector_set / case["file"])
        assert {n: {"dtype": a.dtype.name, "shape": list(a.shape)} for n, a in arrays.items()} == case["arrays"]
        for name in arrays:
            if not name.startswith(("input.", "prediction.")):
                for dtype in ("float32", "float64"):
                    entry = manifest["tolerances"][name][dtype]
                    assert entry["reason"] and entry["atol"] >= 0 and entry["rtol"] >= 0
    expected_sections = {"forward.map_attention", "intermediate.map_heads", "loss.score_loss",
                         "loss.trajectory_loss", "metrics.argoverse1.minFDE", "metrics.argoverse2.brier-minFDE"}
    assert expected_sections <= set(manifest["tolerances"])


def test_weights_round_trip_through_npz_and_safetensors(vector_set):
    from safetensors.numpy import load_file

    manifest = read_manifest(vector_set)
    for group in manifest["weights"].values():
        config = Config.from_dict(group["config"])
        npz, stored = load_weights(vector_set / group["npz"], config)
        assert stored == config
        expected = init_weights(config, group["seed"])
        st = load_file(str(vector_set / group["safetensors"]))
        assert set(st) == set(parameter_shapes(config))
        for name, value in expected.items():
            assert np.array_equal(npz[name], value) and np.array_equal(st[name], value)
            assert st[name].dtype == np.float64
        # the header as the format defines it: 8-byte little-endian length, JSON, 8-byte aligned
        raw = (vector_set / group["safetensors"]).read_bytes()
        (length,) = struct.unpack("<Q", raw[:8])
        header = json.loads(raw[8:8 + length])
        assert length % 8 == 0
        assert Config.from_json(header["__metadata__"]["config"]) == config


def test_inputs_are_float32_exact_and_padded_slots_hold_junk(vector_set):
    manifest = read_manifest(vector_set)
    for case in manifest["cases"]:
        arrays = read_npz(vector_set / case["file"])
        present = {"input.agents": arrays["input.agents"][arrays["input.agents_mask"]],
                   "input.lanes": arrays["input.lanes"][arrays["input.lanes_mask"]],
                   "input.future": arrays["input.future"], "prediction.trajectories": arrays["prediction.trajectories"],
                   "prediction.scores": arrays["prediction.scores"]}
        for key, a in present.items():  # (junk such as 1e30 sits in padded slots only)
            assert np.array_equal(a, a.astype(np.float32).astype(np.float64)), (case["name"], key)
    junk = read_npz(vector_set / "cases/full_padding_junk.npz")
    padded = ~junk["input.agents_mask"]
    assert padded[:, 1:].all() and (~junk["input.lanes_mask"]).all()
    values = junk["input.agents"][padded]
    assert np.isnan(values).any() and np.isinf(values).any() and (values == 1e30).any()
    assert (junk["input.lane_attributes"] == 2**40).any()


def _fde(trajectories, future, dtype):
    y, f = trajectories.astype(dtype), future.astype(dtype)
    return np.hypot(*np.moveaxis(y[:, :, -1] - f[:, None, -1], -1, 0))  # [B, M]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_planted_ties_and_threshold_are_exact_in_both_precisions(vector_set, dtype):
    ties = read_npz(vector_set / "cases/ties.npz")
    fde = _fde(ties["prediction.trajectories"], ties["input.future"], dtype)
    assert fde[0, 0] == fde[0, 1] < fde[0, 2:].min()  # same final point
    assert fde[1, 1] == fde[1, 2] < fde[1, 0]
    assert not np.array_equal(ties["prediction.trajectories"][0, 0], ties["prediction.trajectories"][0, 1])
    assert list(ties["loss.best_mode"]) == [0, 1]  # the loss: the first tied mode as submitted
    p = ties["prediction.probabilities"]
    assert p[0, 0] == p[0, 1] == p[0, 2] and p[1, 0] == p[1, 1]
    # Argoverse 1 ranks by probability (stable): the tie goes to the tied mode ranked first
    rank = [list(np.argsort(-p[b], kind="stable")) for b in range(2)]
    assert list(ties["metrics.argoverse1.best_mode"]) == [0, min((1, 2), key=rank[1].index)]
    miss = read_npz(vector_set / "cases/miss_threshold.npz")
    fde = _fde(miss["prediction.trajectories"], miss["input.future"], dtype).min(axis=1)
    assert list(fde) == [2.0, 2.0 + 2.0**-18, 2.0 - 2.0**-18]
    assert list(miss["metrics.argoverse1.miss"]) == [False, True, False]


def test_export_refuses_a_folder_that_is_not_empty(vector_set):
    with pytest.raises(ValueError, match="not empty"):
        export_vectors(vector_set, small_config())


# ---- the committed set --------------------------------------------------------------------------------------

def test_committed_set_is_intact_and_passes_the_reference():
    manifest = read_manifest(COMMITTED)
    verify_files(COMMITTED, manifest)
    size = sum(f["bytes"] for f in manifest["files"].values())
    assert size < 3_000_000
    assert any(c["name"].startswith("argoverse2_") for c in manifest["cases"])  # a real scene, encoded at export
    report = check_vectors(COMMITTED, "reference")
    assert report.exit_code == 0, report.table()
    assert max(r.ratio for r in report.rows) < 1e-3  # the reference reproduces its own outputs

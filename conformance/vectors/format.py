"""The golden vector set's file format (docs/vectors.md): a folder any language can read.

    DIR/manifest.json                 the index (JSON, below)
    DIR/weights/<group>.npz           canonical weights, float64 (`mmtp.spec.save_weights`)
    DIR/weights/<group>.safetensors   the same arrays as safetensors (little-endian F64)
    DIR/cases/<case>.npz              one case: its inputs and the reference's outputs

Every `.npz` is a plain zip of `.npy` arrays (no pickle); every array name is
`<section>.<name>` (`input.agents`, `forward.trajectories`, `metrics.argoverse1.minADE`).
The manifest lists every file with its sha256 and size, every case with its arrays' dtype
and shape, and the tolerance each output must meet in float32 and float64 with its reason.

The manifest carries the sha256 of its own content, "manifest_sha256" (of the manifest without
that field, as JSON with keys sorted, no spaces, ASCII: `mmtp.spec.files.document_digest`), so a
changed tolerance, parameter or listing is refused as a manifest; it lists every file of the set
and the set holds no file it does not list.

Paths in a manifest are relative POSIX paths inside the folder: no absolute path, no `..`,
no backslash, and nothing that resolves (through a link) outside it. A file whose sha256
differs from the manifest's is refused, naming it, before anything is read from it.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from mmtp.spec import read_npz
from mmtp.spec.files import (atomic_write, check_document_digest, read_json, sha256_of, with_digest,  # noqa: F401
                             write_text)

FORMAT = "mmtp-vectors/1"
MANIFEST = "manifest.json"
SAFETENSORS_DTYPES = {np.dtype("<f8"): "F64", np.dtype("<f4"): "F32", np.dtype("<i8"): "I64", np.dtype("bool"): "BOOL"}
_MAX_MANIFEST_BYTES = 16 * 1024**2


def safe_path(root: str | os.PathLike, relative: Any, what: str = "manifest") -> Path:
    """`root / relative`, refusing (ValueError naming it) any path that could leave `root`:
    not a str, empty, absolute, with a backslash or a drive, with `..`, or resolving outside."""
    if not isinstance(relative, str) or not relative:
        raise ValueError(f"{what}: a path must be a non-empty string, got {relative!r}")
    pure = PurePosixPath(relative)
    if pure.is_absolute() or "\\" in relative or ":" in relative or any(p in ("..", "") for p in relative.split("/")):
        raise ValueError(f"{what}: path {relative!r} leaves the vector folder (expected a relative path "
                         "inside it, without '..')")
    base = Path(root).resolve()
    target = (base / pure).resolve()
    if target != base and base not in target.parents:
        raise ValueError(f"{what}: path {relative!r} resolves outside the vector folder (to {str(target)!r})")
    return target


MANIFEST_DIGEST = "manifest_sha256"


def write_manifest(root: str | os.PathLike, manifest: Mapping[str, Any]) -> None:
    """`manifest` with its own digest (`MANIFEST_DIGEST`) into the folder's manifest.json."""
    text = json.dumps(with_digest(dict(manifest), MANIFEST_DIGEST), indent=1, sort_keys=False, allow_nan=False)
    write_text(Path(root) / MANIFEST, text + "\n", what="vector manifest")


def read_manifest(root: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a vector folder, its format and its own consistency checked (`check_manifest`);
    ValueError naming what is wrong."""
    path = Path(root) / MANIFEST
    if not Path(root).is_dir():
        raise ValueError(f"vector set {os.fspath(root)!r}: not a folder")
    if not path.is_file():
        raise ValueError(f"vector set {os.fspath(root)!r}: no {MANIFEST}")
    manifest = read_json(path, "vector manifest", max_bytes=_MAX_MANIFEST_BYTES)
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{os.fspath(path)!r}: expected a JSON object with \"format\": {FORMAT!r}")
    check_document_digest(manifest, MANIFEST_DIGEST, f"vector manifest {os.fspath(path)!r}")
    for key, kind in (("files", dict), ("weights", dict), ("cases", list), ("tolerances", dict)):
        if not isinstance(manifest.get(key), kind):
            raise ValueError(f"{os.fspath(path)!r}: expected {key!r} to be a JSON {kind.__name__}")
    check_manifest(manifest, f"vector manifest {os.fspath(path)!r}")
    return manifest


def _tolerance_problem(entry: Any) -> str | None:
    """What is wrong with one {dtype: {"atol", "rtol", "reason"}} tolerance entry (None: nothing)."""
    if not isinstance(entry, dict):
        return f"expected an object of tolerances per dtype, got {entry!r}"
    for dtype, tol in entry.items():
        if dtype in ("present_only", "reason"):
            continue
        if not isinstance(tol, dict) or not {"atol", "rtol"} <= set(tol):
            return f"{dtype}: expected {{\"atol\": ..., \"rtol\": ...}}, got {tol!r}"
        for bound in ("atol", "rtol"):
            value = tol[bound]
            if (not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value)
                    or value < 0):
                return f"{dtype} {bound} is {value!r}; a tolerance is a finite number >= 0"
    return None


def check_manifest(manifest: Mapping[str, Any], where: str) -> None:
    """The manifest against itself, before any file is read: every tolerance a finite number >= 0
    (a manifest that admits anything would pass any implementation), case names unique, each
    case of a listed weight group with its file and its arrays listed, each output compared with
    a tolerance. ValueError beginning with `where` and naming the entry."""
    for output, entry in manifest["tolerances"].items():
        problem = _tolerance_problem(entry)
        if problem:
            raise ValueError(f"{where}: tolerances of {output!r}: {problem}")
    names = []
    for k, case in enumerate(manifest["cases"]):
        if not isinstance(case, dict) or not isinstance(case.get("name"), str):
            raise ValueError(f"{where}: case {k} has no \"name\"")
        names.append(case["name"])
        label = f"{where}: case {case['name']!r}"
        if case.get("weights") not in manifest["weights"]:
            raise ValueError(f"{label}: its weight group {case.get('weights')!r} is not under \"weights\"")
        if not isinstance(case.get("file"), str) or not isinstance(case.get("arrays"), dict) or not case["arrays"]:
            raise ValueError(f"{label}: needs a \"file\" and a non-empty \"arrays\" listing")
        if not isinstance(case.get("parameters"), dict):
            raise ValueError(f"{label}: needs its \"parameters\" (alpha, beta, k, miss_threshold)")
        for name, listing in case["arrays"].items():
            if (not isinstance(listing, dict) or not isinstance(listing.get("dtype"), str)
                    or not isinstance(listing.get("shape"), list)
                    or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in listing["shape"])):
                raise ValueError(f"{label}: array {name!r} needs a \"dtype\" and a \"shape\" of ints >= 0")
            if not name.startswith(("input.", "prediction.")) and name not in manifest["tolerances"]:
                raise ValueError(f"{label}: output {name!r} has no tolerance under \"tolerances\"")
        for output, entry in (case.get("tolerances") or {}).items():
            problem = _tolerance_problem(entry)
            if problem:
                raise ValueError(f"{label}: its own tolerances of {output!r}: {problem}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{where}: case names given twice: {twice[:5]}")
    for group, entry in manifest["weights"].items():
        if not isinstance(entry, dict) or not isinstance(entry.get("config"), dict) or "npz" not in entry:
            raise ValueError(f"{where}: weight group {group!r} needs a \"config\" and an \"npz\"")


def verify_files(root: str | os.PathLike, manifest: Mapping[str, Any]) -> None:
    """Every listed file: a safe path, present, of the listed size and sha256. The listing and the
    folder agree both ways: every path the weights and cases name is listed (so that every byte
    read is hash-checked), every listed file is used, and the folder holds no file it does not list."""
    where = f"vector set {os.fspath(root)!r}"
    files = manifest["files"]
    for relative, entry in files.items():
        path = safe_path(root, relative, f"{where}: manifest files")
        if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
            raise ValueError(f"{where}: manifest files: {relative!r} needs a \"sha256\"")
        if not path.is_file():
            raise ValueError(f"{where}: file {relative!r}: missing")
        if "bytes" in entry and path.stat().st_size != entry["bytes"]:
            raise ValueError(f"{where}: file {relative!r}: {path.stat().st_size} bytes, the manifest says "
                             f"{entry['bytes']} (sha256 not checked further)")
        actual = sha256_of(path)
        if actual != entry["sha256"]:
            raise ValueError(f"{where}: file {relative!r}: sha256 {actual} does not match the manifest's "
                             f"{entry['sha256']}; refusing the set")
    named = [g.get("npz") for g in manifest["weights"].values() if isinstance(g, dict)]
    named += [g.get("safetensors") for g in manifest["weights"].values() if isinstance(g, dict) and "safetensors" in g]
    named += [c.get("file") for c in manifest["cases"] if isinstance(c, dict)]
    for relative in named:
        safe_path(root, relative, f"{where}: manifest")
        if relative not in files:
            raise ValueError(f"{where}: manifest: {relative!r} is used but not listed (with its sha256) under "
                             f"\"files\"")
    unused = sorted(set(files) - set(named))
    if unused:
        raise ValueError(f"{where}: manifest lists files no weight group or case uses: {unused[:5]}")
    base = Path(root)
    on_disk = sorted(p.relative_to(base).as_posix() for p in base.rglob("*")
                     if p.is_file() and p.name != MANIFEST and not p.name.startswith("."))
    unlisted = sorted(set(on_disk) - set(files))
    if unlisted:
        raise ValueError(f"{where}: holds files its manifest does not list: {unlisted[:5]}")


def read_case_arrays(root: str | os.PathLike, case: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """A case's arrays, through the one safe reader, their dtypes and shapes checked against
    the manifest's listing before any array is inflated."""
    listed = case.get("arrays")
    if not isinstance(listed, dict):
        raise ValueError(f"case {case.get('name')!r}: no \"arrays\" listing")
    path = safe_path(root, case["file"], f"case {case.get('name')!r}")

    def headers_fit(headers):
        wrong = [f"{n}: file {tuple(s)} {d.str}, manifest {tuple(listed[n]['shape'])} {listed[n]['dtype']}"
                 for n, (s, d) in headers.items()
                 if n in listed and (tuple(s) != tuple(listed[n]["shape"]) or d.name != listed[n]["dtype"])]
        missing = sorted(set(listed) - set(headers))
        extra = sorted(set(headers) - set(listed))
        if wrong or missing or extra:
            raise ValueError(f"case {case.get('name')!r}: arrays differ from the manifest: wrong {wrong}, "
                             f"missing {missing}, unlisted {extra}")

    return read_npz(path, f"case {case.get('name')!r}", check_headers=headers_fit)


def array_listing(arrays: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    return {name: {"dtype": a.dtype.name, "shape": list(a.shape)} for name, a in arrays.items()}


# ---- safetensors -------------------------------------------------------------------------------
def write_safetensors(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                      metadata: Mapping[str, str] | None = None) -> None:
    """The safetensors format, written by hand (no dependency):

        8 bytes   N, the header's length, unsigned little-endian
        N bytes   a JSON object: {name: {"dtype": "F64", "shape": [...], "data_offsets": [begin, end]},
                  "__metadata__": {str: str}}, padded with spaces to a multiple of 8
        the data  each array's bytes, C order, little-endian, at [begin, end) after the header
    """
    header: dict[str, Any] = {}
    blobs = []
    offset = 0
    for name, value in arrays.items():
        a = np.ascontiguousarray(value)
        a = a.astype(a.dtype.newbyteorder("<")) if a.dtype.byteorder == ">" else a
        dtype = SAFETENSORS_DTYPES.get(a.dtype.newbyteorder("<") if a.dtype.kind != "b" else a.dtype)
        if dtype is None:
            raise ValueError(f"write_safetensors: {name!r} has dtype {a.dtype}, expected one of "
                             f"{sorted(str(d) for d in SAFETENSORS_DTYPES)}")
        data = a.tobytes()
        header[name] = {"dtype": dtype, "shape": list(a.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    with atomic_write(path, what="safetensors file") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for data in blobs:
            f.write(data)


__all__ = ["FORMAT", "MANIFEST", "array_listing", "check_manifest", "read_case_arrays", "read_manifest", "safe_path",
           "sha256_of",
           "verify_files", "write_manifest", "write_safetensors"]

"""The C port (ports/c): built with the system's compiler, it passes `mmtp conform --impl exec:...`
on every check its capabilities cover and `mmtp vectors check` on the committed set; it
refuses what the contract refuses, naming it; its safetensors reader reads the vector set's
weights and refuses every malformed frame without crashing.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mmtp.cli import main as mmtp_main
from mmtp.conformance import NotSupported, all_checks, load_adapter
from mmtp.conformance.batches import random_batch
from mmtp.conformance.process import ProcessAdapter
from mmtp.conformance.process.frames import encode_frame
from mmtp.conformance.process.messages import PROTOCOL
from mmtp.conformance.runner import run_suite
from mmtp.conformance.vectors.check import check_vectors
from mmtp.ports.c import build as build_module
from mmtp.spec import Config, init_weights, parameter_count, small_config, validate_batch
from mmtp.spec.batch import check_working_range

from test_process_protocol import malformed_frames

VECTORS = Path(__file__).parent / "data" / "vectors" / "small"
CONFIG = small_config()
FORWARD_CHECKS = {"interface", "equivalence", "masking", "permutation", "batch_independence", "normalisation",
                  "determinism"}  # the sections that need forward, attention and intermediates only


@pytest.fixture(scope="module")
def binary() -> Path:
    """The port, built with the system's compiler: no compiler is a failure here, not a skip (CI builds it)."""
    return build_module.build()


def test_the_build_uses_the_makefiles_flags_and_sources(binary):
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make on this machine (the Python build helper needs only cc)")
    dry = subprocess.run([make, "-n", "-B", "-C", str(build_module.SOURCE_DIR)], capture_output=True, text=True,
                         check=True).stdout
    compile_line = next(line for line in dry.splitlines() if " -o build/mmtp-c-port " in line)
    for word in build_module.makefile_variable("CFLAGS") + build_module.makefile_variable("SOURCES") + ["-lm"]:
        assert f" {word}" in f" {compile_line}", word
    assert build_module.build() == binary  # up to date: not rebuilt


def test_the_binary_reads_the_vector_sets_safetensors_weights(binary):
    for group in ("main", "k1"):
        out = subprocess.run([str(binary), "--info", str(VECTORS / "weights" / f"{group}.safetensors")],
                             capture_output=True, text=True, check=True).stdout
        config = CONFIG if group == "main" else CONFIG.replace(num_modes=1)
        assert f" {parameter_count(config)} parameters;" in out and "format mmtp-weights/1" in out, out


def test_conform_exec_passes_every_check_its_capabilities_cover(binary):
    report = run_suite(f"exec:{binary}", profile="ci")
    assert report.passed, report.table()
    assert report.dtype == "float32" and report.capabilities == ["attention", "forward", "intermediates"]
    by_status = {s: {r.name for r in report.results if r.status == s} for s in ("passed", "not supported")}
    assert {name.split(".")[0] for name in by_status["passed"]} == FORWARD_CHECKS
    covered = {c.name for c in all_checks() if set(c.requires) <= {"forward", "attention", "intermediates"}}
    assert by_status["passed"] == covered and by_status["not supported"] == {c.name for c in all_checks()} - covered
    assert report.worst()[0] < 0.5, report.worst()  # within half of every float32 tolerance


def test_vectors_check_passes_on_the_committed_set(binary):
    report = check_vectors(VECTORS, f"exec:{binary}")
    assert report.exit_code == 0, report.table()
    passed = {(r.case, r.output) for r in report.rows if r.status == "passed"}
    cases = {r.case for r in report.rows}
    for output in ("forward.trajectories", "forward.map_attention", "intermediate.waypoint_features"):
        assert {case for case, o in passed if o == output} == cases, output  # every case, K = 1 included
    assert report.worst().ratio < 0.5
    assert mmtp_main(["vectors", "check", str(VECTORS), "--impl", "c"]) == 0  # the built-in name builds it too


def _corruptions():
    """(label, change) pairs: each breaks one rule of `mmtp.spec.batch.validate_batch`, or keeps
    the batch valid by touching only padded slots."""
    def absent_target(b):
        b["agents_mask"][1, 0] = False

    def nan_present_agent(b):
        n = int(np.flatnonzero(b["agents_mask"][0])[-1])
        b["agents"][0, n, 2, 1] = np.nan

    def inf_present_lane(b):
        l = int(np.flatnonzero(b["lanes_mask"][0])[0])
        b["lanes"][0, l, 1, 0] = np.inf

    def float32_overflow(b):
        b["agents"][0, 0, 0, 0] = 1e300

    def far_beyond_working_range(b):
        b["lanes"][0, int(np.flatnonzero(b["lanes_mask"][0])[0]), 0, 0] = 1e16

    def attribute_too_large(b):
        b["lane_attributes"][0, int(np.flatnonzero(b["lanes_mask"][0])[0]), 0] = 3

    def attribute_below_unknown(b):
        b["lane_attributes"][0, int(np.flatnonzero(b["lanes_mask"][0])[0]), 2] = -2

    def junk_in_padded_slots(b):  # valid: padded slots may hold anything
        b["agents"][~b["agents_mask"]] = np.nan
        b["lanes"][~b["lanes_mask"]] = -np.inf
        b["lane_attributes"][~b["lanes_mask"]] = 2**40

    return [absent_target, nan_present_agent, inf_present_lane, float32_overflow, far_beyond_working_range,
            attribute_too_large, attribute_below_unknown, junk_in_padded_slots]


@pytest.mark.parametrize("corrupt", _corruptions(), ids=lambda f: f.__name__)
def test_the_port_refuses_what_the_contract_refuses_naming_the_input(binary, corrupt):
    batch = random_batch(CONFIG, 3, seed=7, pad_fraction=0.4)
    batch["agents_mask"][:, 1] = False  # padded slots to fill with junk
    batch["lanes_mask"][:, 1] = False
    corrupt(batch)
    try:
        check_working_range(validate_batch(batch, CONFIG, dtype=np.float32), np.float32)
        contract = None
    except ValueError as exc:
        contract = str(exc)
    with ProcessAdapter([str(binary)], CONFIG, timeout=30) as port:
        port.load_weights(init_weights(CONFIG, 0))
        if contract is None:
            out = port.forward(batch)
            assert np.all(np.isfinite(out["trajectories"]))
        else:
            key = re.match(r"batch\['(\w+)'\]", contract).group(1)
            with pytest.raises(ValueError, match=rf"batch\['{key}'\]"):
                port.forward(batch)
            assert port.forward(random_batch(CONFIG, 1, seed=0))["trajectories"].shape == (1, 3, 6, 2)  # still serving
        assert port.failures == []


def test_the_port_refuses_wrong_weights_and_requests_it_does_not_serve(binary):
    weights = init_weights(CONFIG, 0)
    with ProcessAdapter([str(binary)], CONFIG, timeout=30) as port:
        with pytest.raises(RuntimeError, match="forward before load_weights"):
            port.forward(random_batch(CONFIG, 1, seed=0))
        too_large = {**weights, "score_decoder.layers.3.bias": np.array([1e39])}
        with pytest.raises(ValueError, match=r"'score_decoder.layers.3.bias' element 0 is not finite in float32"):
            port.load_weights(too_large)
        assert "loss" not in port.capabilities
        with pytest.raises(NotSupported):
            port.loss(np.zeros((1, 3, 6, 2)), np.zeros((1, 3)), np.zeros((1, 6, 2)))
    # the requests themselves, past the client's own checks
    requests = [({"request": "load_weights", "id": "2"}, {"agent_encoder.conv.weight": np.zeros((2, 2))}),
                ({"request": "loss", "id": "3"}, {}), ({"request": "teleport", "id": "4"}, {})]
    replies = _raw_session(binary, requests)
    assert b"weights: 'agent_encoder.conv.weight' has shape (2, 2), expected (3, 5, 6)" in replies[1]
    assert b"not_supported" in replies[2] and b"unknown request 'teleport'" in replies[3]


def _raw_session(binary: Path, requests) -> list[bytes]:
    """Send a hello and `requests` as raw frames; each reply's bytes, in order."""
    hello = encode_frame({"request": "hello", "id": "1", "protocol": PROTOCOL, "config": CONFIG.to_json()})
    data = hello + b"".join(encode_frame(meta, tensors) for meta, tensors in requests)
    out = subprocess.run([str(binary)], input=data, capture_output=True, timeout=60).stdout
    replies, position = [], 0
    while position < len(out):
        n = int.from_bytes(out[position:position + 8], "little")
        header = out[position + 8:position + 8 + n]
        replies.append(header)
        position += 8 + n  # the replies here carry no tensors
    return replies


@pytest.mark.parametrize("label, data", malformed_frames(), ids=[label for label, _ in malformed_frames()])
def test_the_ports_reader_refuses_malformed_frames_without_crashing(binary, label, data):
    hello = encode_frame({"request": "hello", "id": "1", "protocol": PROTOCOL, "config": CONFIG.to_json()})
    done = subprocess.run([str(binary)], input=hello + data, capture_output=True, timeout=60)
    assert done.returncode == 2, (label, done.returncode, done.stderr)  # not a signal, not 0
    assert b"the request is not a frame" in done.stderr
    assert done.stdout.count(b'"reply":"hello"') == 1 and b'"reply":""' not in done.stdout  # no reply to the junk


def test_a_configuration_it_cannot_read_is_a_load_error(binary):
    paper_like = Config.named("paper").replace(decoder_hidden=tuple(range(1, 40)))  # more hidden layers than it keeps
    with pytest.raises(ValueError, match="decoder_hidden"):
        load_adapter(f"exec:{binary}", paper_like)


def test_the_bench_parts_time_the_port(binary, tmp_path):
    import json

    out = tmp_path / "bench.json"
    assert mmtp_main(["bench", "--config", "small", "--batch", "4", "--quick", "--in-process", "--quiet",
                      "--part", "forward.c", "--part", "latency.c", "--json", str(out)]) == 0
    parts = json.loads(out.read_text())["parts"]
    for name in ("forward.c", "latency.c"):
        part = parts[name]
        assert part["status"] == "ok", part
        assert 0 < part["port_cpu_s"] <= part["max_s"] and part["implementation"].startswith("mmtp C port")

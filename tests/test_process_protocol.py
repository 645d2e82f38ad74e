"""The process protocol (docs/protocol.md): its frames, and the verdict every way of breaking it gets.

Frames are safetensors files: they round-trip, any safetensors library reads and writes
them, and every malformed variant of `malformed_frames()` is refused by name. Each broken
port of tests/broken_ports.py (hang, crash, kill, early exit, text on stdout, a bad header,
half a frame, a wrong id, a wrong shape, a wrong dtype, a missing or unknown tensor, NaN, a
bad hello; and two that are only slow or noisy) gets the verdict pinned below, and none
makes the run exit 0. A port that sleeps forever ends the run within the timeout; one killed
mid-run does not wait for it. `--isolate` closes the same holes for in-process adapters.
"""

from __future__ import annotations

import json
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import broken_ports
from mmtp.cli import main as mmtp_main
from mmtp.conformance import AdapterError, NotSupported, load_adapter
from mmtp.conformance.process import PortExited, PortTimeout, ProcessAdapter
from mmtp.conformance.process.frames import DTYPES, MalformedFrame, encode_frame, read_frame_bytes
from mmtp.conformance.runner import run_suite
from mmtp.reference import forward, loss
from mmtp.spec import init_weights, small_config
from mmtp.conformance.batches import random_batch

BROKEN = Path(broken_ports.__file__).resolve()
CONFIG = small_config()


def broken(mode: str, at: int = 2) -> str:
    return f"exec:{sys.executable} {BROKEN} {mode} {at}"


# ---- frames ------------------------------------------------------------------------------------

arrays = st.builds(
    lambda dtype, shape, seed: (np.random.default_rng(seed).random(shape) * 100).astype(DTYPES[dtype])
    if dtype != "BOOL" else np.random.default_rng(seed).random(shape) > 0.5,
    st.sampled_from(sorted(set(DTYPES) - {"F16"})), st.lists(st.integers(0, 4), max_size=4).map(tuple),
    st.integers(0, 2**32 - 1))


@settings(max_examples=60, deadline=None, database=None)
@given(st.dictionaries(st.text(min_size=1, max_size=12).filter(lambda s: s != "__metadata__"), arrays, max_size=5),
       st.dictionaries(st.text(max_size=8), st.text(max_size=20), max_size=4))
def test_frames_round_trip(tensors, metadata):
    frame = read_frame_bytes(encode_frame(metadata, tensors))
    assert frame.metadata == metadata
    assert list(frame.tensors) == list(tensors)
    for name, a in tensors.items():
        assert frame.tensors[name].dtype == a.dtype and frame.tensors[name].shape == a.shape
        assert np.array_equal(frame.tensors[name], a)


def test_a_frame_is_a_safetensors_file_both_ways():
    safetensors_numpy = pytest.importorskip("safetensors.numpy")
    tensors = {"agents": np.arange(24.0).reshape(2, 3, 4), "mask": np.array([True, False]),
               "attributes": np.array([[-1, 2]], dtype=np.int64), "scalar": np.array(0.5, dtype=np.float32)}
    read = safetensors_numpy.load(encode_frame({"request": "forward", "id": "7"}, tensors))
    assert set(read) == set(tensors) and all(np.array_equal(read[k], tensors[k]) for k in tensors)
    written = read_frame_bytes(safetensors_numpy.save(tensors, metadata={"request": "forward"}))
    assert written.metadata == {"request": "forward"}
    assert all(np.array_equal(written.tensors[k], tensors[k]) for k in tensors)


def _frame(header: dict | bytes, data: bytes = b"") -> bytes:
    text = header if isinstance(header, bytes) else json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + data


def malformed_frames() -> list[tuple[str, bytes]]:
    """Every way a frame's bytes can break the format, each as the bytes of one message."""
    t = {"dtype": "F64", "shape": [2], "data_offsets": [0, 16]}
    data = np.zeros(2).tobytes()
    return [
        ("text on stdout", b"Loading model weights...\n"),
        ("short length", b"\x05\x00\x00"),
        ("huge header length", struct.pack("<Q", 1 << 40) + b"{}"),
        ("header cut short", struct.pack("<Q", 100) + b'{"a":'),
        ("not JSON", _frame(b"{not json}")),
        ("not UTF-8", _frame(b'{"\xff": 1}')),
        ("a JSON array", _frame([1, 2])),
        ("NaN literal", _frame(b'{"__metadata__": {"x": NaN}}')),
        ("duplicate key", _frame(b'{"a": ' + json.dumps(t).encode() + b', "a": ' + json.dumps(t).encode() + b"}", data)),
        ("metadata not strings", _frame({"__metadata__": {"id": 7}})),
        ("unknown dtype", _frame({"a": {**t, "dtype": "F128"}}, data)),
        ("missing shape", _frame({"a": {"dtype": "F64", "data_offsets": [0, 16]}}, data)),
        ("extra field", _frame({"a": {**t, "stride": [1]}}, data)),
        ("negative dimension", _frame({"a": {**t, "shape": [-2]}}, data)),
        ("fractional dimension", _frame({"a": {**t, "shape": [2.5]}}, data)),
        ("size mismatch", _frame({"a": {**t, "shape": [3]}}, data)),
        ("offsets reversed", _frame({"a": {**t, "data_offsets": [16, 0]}}, data)),
        ("gap before data", _frame({"a": {**t, "data_offsets": [8, 24]}}, data + data)),
        ("overlap", _frame({"a": t, "b": {**t, "data_offsets": [8, 24]}}, data + data)),
        ("data cut short", _frame({"a": t}, data[:9])),
        ("BOOL byte 2", _frame({"a": {"dtype": "BOOL", "shape": [2], "data_offsets": [0, 2]}}, b"\x01\x02")),
        ("too many dimensions", _frame({"a": {"dtype": "U8", "shape": [1] * 17, "data_offsets": [0, 1]}}, b"\x00")),
        ("too deep", _frame(b'{"__metadata__": ' + b"[" * 5000 + b"]" * 5000 + b"}")),
    ]


@pytest.mark.parametrize("label, data", malformed_frames(), ids=[label for label, _ in malformed_frames()])
def test_malformed_frames_are_refused_saying_why(label, data):
    with pytest.raises((MalformedFrame, EOFError)) as caught:
        read_frame_bytes(data)
    assert str(caught.value)


# ---- broken ports: each gets its verdict, and none exits 0 ------------------------------------------

CHECKS = ["interface.outputs", "determinism.forward"]  # each breaks in the first; the run goes on to the second
# mode -> (the status of each check, or of both; what the message says)
VERDICTS = {
    "hang": ("error", "port timeout: the port did not reply to 'forward' within"),
    "crash": ("error", "port exited: the port exited (killed by signal 11 (SIGSEGV)) before it replied to 'forward'"),
    "sigkill": ("error", "port exited: the port exited (killed by signal 9 (SIGKILL))"),
    "exit0": ("error", "port exited: the port exited (exit status 0) before it replied to 'forward'"),
    "text": ("error", "port malformed: the port's reply to 'forward' is not a frame"),
    "bad_json": ("error", "port malformed: the port's reply to 'forward' is not a frame: frame header: not a JSON"),
    "truncated": ("error", "port exited: the port exited (exit status 0) before it finished its reply to 'forward'"),
    "wrong_id": ("error", "port malformed: the port answered 'forward'"),
    "wrong_shape": ("error", "port bad reply: forward reply: 'trajectories' has shape"),
    "wrong_dtype": ("error", "port bad reply: forward reply: 'trajectories' has dtype F32, expected F64"),
    "missing": ("error", "port bad reply: forward reply: missing ['probabilities']"),
    "unknown_name": ("error", "port bad reply: forward reply: unknown tensors ['trajectory']"),
    "nan": (("failed", "passed"), ""),  # NaN trajectories are not finite; twice NaN is deterministic
    "hang_hello": ("error", "port abandoned: the port was abandoned: it did not start: the port did not reply to 'hello'"),
    "exit_hello": ("error", "port abandoned: the port was abandoned: it did not start: the port exited (exit status 3)"),
    "bad_hello": ("error", "port abandoned: the port was abandoned: it did not start: hello reply: \"capabilities\""),
    "slow": ("passed", ""),
    "noisy": ("passed", ""),
}
TIMEOUT = 2.5  # above broken_ports.SLOW_S, so "slow" passes


def test_every_broken_port_has_a_verdict():
    assert set(VERDICTS) == set(broken_ports.MODES)
    assert TIMEOUT > broken_ports.SLOW_S


@pytest.mark.parametrize("mode", list(VERDICTS))
def test_each_broken_port_gets_its_verdict_and_never_exit_0(mode):
    statuses, says = VERDICTS[mode]
    statuses = (statuses,) * len(CHECKS) if isinstance(statuses, str) else statuses
    start_timeout = TIMEOUT if mode == "hang_hello" else 60.0  # a slow start on a loaded machine is no hang
    report = run_suite(broken(mode), checks=CHECKS, timeout=TIMEOUT, start_timeout=start_timeout)
    assert [r.name for r in report.results] == CHECKS  # the run went on to a verdict on every check
    for r, status in zip(report.results, statuses):
        assert r.status == status, (mode, r.name, r.status, r.message)
        assert says in r.message, (mode, r.message)
    assert report.exit_code == (0 if set(statuses) == {"passed"} else 1)
    status = statuses[0]
    if status == "error" and mode not in ("hang_hello", "exit_hello", "bad_hello"):
        assert report.results[0].falsifying_example  # the example it broke on, unshrunk
        assert any("restarted" in w for w in report.warnings)


def test_the_command_line_exits_1_on_a_broken_port_and_0_on_a_slow_one(capsys):
    assert mmtp_main(["conform", "--impl", broken("exit0"), "--check", "determinism.forward", "--quiet"]) == 1
    assert "port exited" in capsys.readouterr().out
    assert mmtp_main(["conform", "--impl", broken("slow"), "--check", "determinism.forward", "--quiet",
                      "--timeout", str(TIMEOUT)]) == 0


def test_a_port_that_sleeps_forever_ends_the_whole_run_within_the_timeout():
    start = time.monotonic()
    report = run_suite(broken("hang_hello"), start_timeout=1.0)  # the whole CI profile
    elapsed = time.monotonic() - start
    assert elapsed < 1.0 + 15.0, elapsed  # one timeout (the hello), then every check at once
    assert report.exit_code == 1
    needing_forward = [r for r in report.results if r.status != "not supported"]
    assert needing_forward and all(r.status == "error" and "abandoned" in r.message for r in needing_forward)


def test_a_port_that_hangs_on_every_forward_costs_at_most_its_restarts_in_timeouts():
    start = time.monotonic()
    report = run_suite(broken("hang", 1), timeout=0.5)
    elapsed = time.monotonic() - start
    errors = [r for r in report.results if r.status == "error"]
    timeouts = [r for r in errors if "port timeout" in r.message]
    assert len(timeouts) == 6 and all("abandoned" in r.message for r in errors if r not in timeouts)  # 1 + 5 restarts
    assert elapsed < 6 * 0.5 + 30.0, elapsed
    assert report.exit_code == 1


def test_a_port_killed_mid_run_does_not_wait_for_the_timeout():
    start = time.monotonic()
    report = run_suite(broken("sigkill", 3), checks=CHECKS, timeout=600.0)
    assert time.monotonic() - start < 60.0
    assert report.exit_code == 1 and all("SIGKILL" in r.message for r in report.results)


def test_a_missing_command_is_a_load_error(tmp_path):
    with pytest.raises(AdapterError, match="cannot start"):
        load_adapter(f"exec:{tmp_path / 'no-such-port'}", CONFIG)
    assert mmtp_main(["conform", "--impl", f"exec:{tmp_path / 'no-such-port'}"]) == 2
    with pytest.raises(ValueError, match="expected a command"):
        load_adapter("exec:", CONFIG)


def test_the_vectors_check_fails_a_broken_port_by_output_and_goes_on(capsys):
    root = Path(__file__).parent / "data" / "vectors" / "small"
    assert mmtp_main(["vectors", "check", str(root), "--impl", broken("crash", 3), "--timeout", "20"]) == 1
    out = capsys.readouterr().out
    assert "raised PortExited: the port exited (killed by signal 11 (SIGSEGV))" in out
    assert "verdict: FAILED" in out
    assert mmtp_main(["vectors", "check", str(root), "--impl", broken("noisy")]) == 0


def test_a_port_reporting_an_error_raises_it_and_keeps_running():
    with ProcessAdapter([sys.executable, str(BROKEN), "slow", "1"], CONFIG, timeout=20) as port:
        weights = init_weights(CONFIG, 0)
        port.load_weights(weights)
        batch = random_batch(CONFIG, 2, seed=0)
        bad = {**batch, "agents_mask": batch["agents_mask"].copy()}
        bad["agents_mask"][:, 0] = False
        with pytest.raises(ValueError, match="slot 0 is the target"):  # the reference's own message, through the port
            port.forward(bad)
        with pytest.raises(NotSupported):  # not in its hello: never sent
            port.model_gradients({**batch, "future": batch["future"]})
        y, scores, future = np.zeros((1, 3, 6, 2)), np.zeros((1, 3)), np.ones((1, 6, 2))
        with pytest.raises(ValueError, match="alpha"):
            port.loss(y, scores, future, alpha=-1.0)
        assert port.loss(y, scores, future)["loss"] == pytest.approx(float(loss(y, scores, future)["loss"]), abs=0)
        out = port.forward(batch)  # the same process, still serving
        assert np.array_equal(out["trajectories"], forward(weights, batch, CONFIG)["trajectories"])
        assert port.restarts == 0 and port.failures == []


# ---- --isolate: in-process adapters get the same bounds ----------------------------------------------------

ISOLATED = '''
import os, sys, time
from mmtp.conformance import NotSupported
from mmtp.conformance.adapters.reference import ReferenceAdapter

class Exits(ReferenceAdapter):
    def forward(self, batch):
        os._exit(0)

class Hangs(ReferenceAdapter):
    def forward(self, batch):
        time.sleep(10**6)

class Prints(ReferenceAdapter):
    def forward(self, batch):
        print("forward called")          # to stdout: must not corrupt a frame
        sys.stdout.write("more text\\n")
        os.write(1, b"and raw bytes on fd 1\\n")
        return super().forward(batch)

class RaisesSystemExit(ReferenceAdapter):
    def forward(self, batch):
        raise SystemExit(0)

def exits(config): return Exits(config)
def hangs(config): return Hangs(config)
def prints(config): return Prints(config)
def raises_system_exit(config): return RaisesSystemExit(config)
def fails_to_build(config): raise RuntimeError("no such model file")

class Unsupported(ReferenceAdapter):
    def forward(self, batch):
        raise NotSupported("this graph has no attention outputs")

def unsupported(config): return Unsupported(config)
'''


@pytest.fixture
def isolated_module(tmp_path, monkeypatch):
    (tmp_path / "isolated_ports.py").write_text(ISOLATED)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "isolated_ports"


@pytest.mark.parametrize("factory, status, says", [
    ("exits", "error", "port exited: the port exited (exit status 0)"),
    ("hangs", "error", "port timeout"),
    ("raises_system_exit", "error", "SystemExit"),
    ("prints", "passed", ""),
    ("unsupported", "not supported", "NotSupported(this graph has no attention outputs)"),
])
def test_isolate_bounds_an_in_process_adapter(isolated_module, factory, status, says):
    report = run_suite(f"{isolated_module}:{factory}", checks=["determinism.forward"], isolate=True, timeout=TIMEOUT)
    (result,) = report.results
    assert result.status == status and says in result.message, (result.status, result.message)
    assert report.exit_code == (0 if status == "passed" else 1)  # an error fails; so does a run that checked nothing


def test_isolate_keeps_load_errors_load_errors(isolated_module, capsys):
    assert mmtp_main(["conform", "--impl", f"{isolated_module}:fails_to_build", "--isolate"]) == 2
    assert "no such model file" in capsys.readouterr().err


def test_isolate_gives_the_in_process_verdicts_on_loss_metrics_and_gradients():
    checks = ["equivalence.outputs", "loss.brute_force", "metrics.brute_force", "metrics.argoverse2",
              "winner_take_all.loss_gradients", "winner_take_all.model_gradients"]
    inside = run_suite("reference", checks=checks)
    isolated = run_suite("reference", checks=checks, isolate=True, timeout=60)
    assert [(r.name, r.status) for r in isolated.results] == [(r.name, r.status) for r in inside.results]
    assert isolated.adapter_name.endswith("[isolated]") and isolated.passed
    assert {r.status for r in isolated.results} == {"passed", "not supported"}

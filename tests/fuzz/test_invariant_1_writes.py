"""Invariant 1: a failing or killed command changes nothing.

Every file a command writes appears only complete (a temporary in the same folder, fsync,
rename: `mmtp.spec.files`), so a command that fails, or is killed, leaves every file that
existed before byte for byte as it was, the one it was asked to write included; a folder it
fills over time holds only complete files; the temporaries of a killed run are cleaned up by
the next run that writes the same names, and ignored (hidden names) by every reader.

    test_every_write_goes_through_spec_files    the source of every module: no file is written
                                                but through `mmtp.spec.files` (or inside one of
                                                its temporaries)
    test_a_failing_command_changes_nothing      every command with an output (walked from the
                                                parser), a disk that fills up, an interrupt or
                                                a crash at any of its writes
    test_a_killed_command_leaves_complete_files every such command killed (SIGKILL) at any moment,
                                                then run again
"""

from __future__ import annotations

import ast
import errno
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from conftest import LONG, check_command_outcome, examples, record
from entry_points import Samples, commands, fast_commands, invocation
from hypothesis import given
from hypothesis import strategies as st

import mmtp.spec.files as files
from mmtp.cli import main
from mmtp.spec.flags import NewFolder, OutputFile, OutputFolder
from source_tree import ROOT, project_modules

# ---- structure: one writer of files ------------------------------------------------------------------------

WRITERS = {"savez", "savez_compressed", "save", "write_table", "write_feather", "savefig", "write_text",
           "write_bytes", "dump", "export", "save_model", "to_parquet", "to_csv", "open_memmap", "tofile"}
ATOMIC = {"atomic_write", "atomic_path", "atomic_folder"}
ALLOWED = {  # (module, function) -> why a raw write there is not a command's output
    ("scenes/pipeline.py", "prepare_output"): "a probe of whether the folder is writable, removed at once",
    ("benchmarks/profiling.py", "main"): "a developer's profile text; it runs on a baseline revision's import root, "
                                         "which may predate mmtp.spec.files",
}


def _bound_by_atomic(function: ast.AST) -> set[str]:
    """Names a write may target: bound by `with atomic_*(...) as name`, or to an in-memory buffer
    (`io.BytesIO()`)."""
    names: set[str] = set()
    for node in ast.walk(function):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call):
            callee = node.value.func.attr if isinstance(node.value.func, ast.Attribute) else \
                getattr(node.value.func, "id", "")
            if callee in ("BytesIO", "StringIO"):
                names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        if isinstance(node, ast.With):
            for item in node.items:
                call = item.context_expr
                if isinstance(call, ast.Call) and isinstance(item.optional_vars, ast.Name):
                    callee = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", "")
                    if callee in ATOMIC:
                        names.add(item.optional_vars.id)
                    elif names & set().union(*(_names_in(a) for a in call.args)):  # a writer opened on one
                        names.add(item.optional_vars.id)
    return names


def _names_in(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def raw_writes() -> list[str]:
    """Every call that writes a file outside `mmtp.spec.files` and outside a temporary of it."""
    found = []
    for path in sorted(project_modules().values()):
        rel = path.relative_to(ROOT).as_posix()
        if rel == "spec/files.py":
            continue
        tree = ast.parse(path.read_text())
        for function in [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]:
            atomic = _bound_by_atomic(function)
            for node in ast.walk(function):
                if not isinstance(node, ast.Call):
                    continue
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                opens = name == "open" and any(isinstance(a, ast.Constant) and isinstance(a.value, str)
                                               and set(a.value) & set("wax+") for a in node.args[1:2])
                if name not in WRITERS and not opens:
                    continue
                if name in ("write_text", "write_bytes") and isinstance(node.func, ast.Name):
                    continue  # mmtp.spec.files' own one-call forms
                if name in ("dump", "save", "export", "save_model") and (
                        not isinstance(node.func, ast.Attribute)
                        or getattr(node.func.value, "id", "") not in ("json", "np", "numpy", "torch", "onnx")):
                    continue  # a function of the project (viz's `save` writes through atomic_path itself)
                target = [node.func.value] if name in ("write_text", "write_bytes", "savefig", "to_parquet",
                                                        "to_csv", "write_table") and isinstance(node.func, ast.Attribute) else []
                target += list(node.args[:2]) + [k.value for k in node.keywords]
                if atomic & set().union(*(_names_in(t) for t in target)) or (rel, function.name) in ALLOWED:
                    continue
                found.append(f"{rel}:{node.lineno} {function.name}: {ast.unparse(node)[:100]}")
    return found


def test_every_write_goes_through_spec_files():
    assert raw_writes() == [], "files written outside mmtp.spec.files (write through atomic_write / atomic_path)"


def test_the_structural_check_sees_a_raw_write(tmp_path, monkeypatch):
    """The source check is not vacuous: a module writing a file directly is found."""
    module = ROOT / "scenes" / "_probe_raw_write.py"
    module.write_text("import json\n\ndef dump_it(path, x):\n    with open(path, 'w') as f:\n        json.dump(x, f)\n")
    try:
        assert any("_probe_raw_write.py" in line for line in raw_writes())
    finally:
        module.unlink()


# ---- behaviour: a command failing at any of its writes ------------------------------------------------------

SENTINEL = b"what was there before the command ran\n"


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _temporaries(root: Path) -> list[str]:
    return [p.relative_to(root).as_posix() for p in root.rglob("*") if files.is_temporary(p.name)]


def _prepare(cmd, samples: Samples, out: Path) -> tuple[list[str], dict[str, Path]]:
    """The command line, with every output target existing beforehand (a file with known bytes;
    a folder filled over time holding a file of known bytes); a new folder's target absent."""
    argv = invocation(cmd, samples, out)
    targets: dict[str, Path] = {}
    for argument in cmd.outputs:
        value = argv[argv.index(argument.flag) + 1] if argument.flag else None
        if value is None:
            value = next(a for a in argv if a.startswith(str(out)) and Path(a).name.startswith(
                ("out-", "dir-", "new-")) and argument.action.dest in Path(a).name)
        path = Path(value)
        targets[argument.name] = path
        if isinstance(argument.kind, NewFolder):
            continue
        if isinstance(argument.kind, OutputFolder):
            path.mkdir(parents=True, exist_ok=True)
            (path / "kept-before.txt").write_bytes(SENTINEL)
        elif isinstance(argument.kind, OutputFile):
            path.write_bytes(SENTINEL)
    return argv, targets


class Fault(Exception):
    pass


def _inject(monkeypatch, kind: str, at: int) -> dict:
    """Make the `at`-th commit (a rename onto a file or a folder) fail as `kind`: the disk fills up,
    the user presses Ctrl-C, or the process crashes (an exception nobody catches)."""
    state = {"commits": 0, "fired": False}
    real_commit, real_install = files._commit, files._install_folder

    def fail():
        state["fired"] = True
        if kind == "disk full":
            raise OSError(errno.ENOSPC, "No space left on device (injected)")
        if kind == "interrupt":
            raise KeyboardInterrupt
        raise Fault("a crash (injected)")

    def commit(tmp, path):
        state["commits"] += 1
        if state["commits"] == at:
            fail()
        return real_commit(tmp, path)

    def install(tmp, out, replace, what):
        state["commits"] += 1
        if state["commits"] == at:
            fail()
        return real_install(tmp, out, replace, what)

    monkeypatch.setattr(files, "_commit", commit)
    monkeypatch.setattr(files, "_install_folder", install)
    return state


WRITING = [c for c in commands() if c.outputs]
FAST_WRITING = [c for c in fast_commands() if c.outputs]


@examples(short=6, long=400)
@given(data=st.data())
def test_a_failing_command_changes_nothing(samples, scratch, monkeypatch, capsys, data):
    cmd = data.draw(st.sampled_from(WRITING if LONG else FAST_WRITING), label="command")
    kind = data.draw(st.sampled_from(["disk full", "interrupt", "crash"]), label="fault")
    at = data.draw(st.integers(1, 6), label="at commit")
    out = scratch()
    argv, targets = _prepare(cmd, samples, out)
    before = _tree(out)
    with monkeypatch.context() as patch:
        state = _inject(patch, kind, at)
        capsys.readouterr()
        try:
            status = main(argv)
        except Fault:
            status = None  # the crash propagated: the process would have died here
    err = capsys.readouterr().err
    record(f"mmtp {cmd.name}", "fault" if state["fired"] else "no fault (fewer writes)", kind)
    assert _temporaries(out) == [], (argv, kind, at, "temporaries left behind")
    after = _tree(out)
    if not state["fired"]:
        check_command_outcome(argv, status, err)
        return
    assert status != 0, (argv, kind, at, "the command failed to write but exited 0", err)
    for name, path in targets.items():
        argument = next(a for a in cmd.outputs if a.name == name)
        if isinstance(argument.kind, NewFolder):
            assert not path.exists(), (argv, kind, at, f"{name}: a new folder appeared though the command failed")
        elif isinstance(argument.kind, OutputFolder):
            assert (path / "kept-before.txt").read_bytes() == SENTINEL, (argv, name)
        elif isinstance(argument.kind, OutputFile):
            rel = path.relative_to(out).as_posix()
            assert after.get(rel) == before[rel] or _complete(path), (argv, kind, at, f"{name} changed: torn")
    for rel, content in before.items():  # nothing that existed was lost or torn
        assert rel in after, (argv, kind, at, f"{rel} was lost")
        assert after[rel] == content or _complete(out / rel), (argv, kind, at, f"{rel} torn")
    if status not in (None,):
        check_command_outcome(argv, status, err)


def _complete(path: Path) -> bool:
    """Whether a file is a complete one of its format (by its suffix)."""
    suffix = path.suffix.lower()
    try:
        if suffix in (".npz", ".pt"):
            files.check_zip(path, "output")
        elif suffix == ".json":
            files.read_json(path, "output", kind=None, allow_nan=True)
        elif suffix == ".jsonl":
            for line in path.read_text().splitlines():
                files.parse_json(line, str(path), allow_nan=True)
        elif suffix == ".png":
            data = path.read_bytes()
            return data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82")
        elif suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.read_table(path)
        elif suffix == ".npy":
            import numpy as np

            np.load(path, allow_pickle=False)
        elif suffix == ".xml":
            import xml.etree.ElementTree as ET

            ET.parse(path)
        elif suffix == ".onnx":
            import onnx

            onnx.load(str(path))
        return True
    except (ValueError, OSError, zipfile.BadZipFile, Exception):
        return False


# ---- behaviour: a command killed at any moment ---------------------------------------------------------------

@examples(short=2, long=60)
@given(data=st.data())
def test_a_killed_command_leaves_complete_files_and_the_next_run_cleans_up(samples, scratch, data):
    cmd = data.draw(st.sampled_from(WRITING if LONG else FAST_WRITING), label="command")
    delay = data.draw(st.floats(0.5, 20.0), label="seconds before SIGKILL")
    out = scratch()
    argv, _ = _prepare(cmd, samples, out)
    before = _tree(out)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "mmtp", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, start_new_session=True)
    try:
        proc.wait(timeout=delay)
        killed = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        killed = True
    record(f"mmtp {cmd.name}", "killed" if killed else "finished before the kill")
    for p in out.rglob("*"):  # every file a reader can see is as it was, or complete
        rel = p.relative_to(out).as_posix()
        if p.is_file() and not p.name.startswith("."):
            assert before.get(rel) == p.read_bytes() or _complete(p), (argv, delay, f"{p} is torn")
    start = time.time()
    again = subprocess.run([sys.executable, "-m", "mmtp", *argv], capture_output=True, text=True, timeout=900)
    check_command_outcome(argv, again.returncode, again.stderr)
    for rel in _temporaries(out):  # what the next run wrote again has no temporary of the killed one left
        tmp = out / rel
        match = files.TEMPORARY.fullmatch(tmp.name)
        target = tmp.with_name(match.group("target"))
        assert not (target.exists() and target.stat().st_mtime >= start), (argv, delay, f"{rel} left behind")


@pytest.mark.parametrize("name", ["scenes encode", "vectors export"])
def test_a_stale_temporary_of_a_dead_writer_is_removed_by_the_next_run(samples, tmp_path, name):
    """The temporaries a killed run left are removed by the next run that writes the same folder
    (the folder's own) or the same name (any file), and never those of a writer still running."""
    cmd = next(c for c in commands() if c.name == name)
    argv, targets = _prepare(cmd, samples, tmp_path)
    target = next(iter(targets.values()))
    dead = subprocess.Popen([sys.executable, "-c", ""])
    dead.wait()
    if isinstance(cmd.outputs[0].kind, NewFolder):
        stale = target.with_name(f".{target.name}.tmp-{files.HOST}-{dead.pid}-deadbeef")
        stale.mkdir()
        (stale / "half.npz").write_bytes(b"half")
    else:
        stale = target / f".synthetic-0.npz.tmp-{files.HOST}-{dead.pid}-deadbeef"
        stale.write_bytes(b"half")
    alive = stale.with_name(f".{target.name}.tmp-{files.HOST}-{os.getpid()}-0badcafe") \
        if isinstance(cmd.outputs[0].kind, NewFolder) else target / f".x.npz.tmp-{files.HOST}-{os.getpid()}-0badcafe"
    alive.write_bytes(b"in progress")
    assert main(argv) == 0
    assert not stale.exists() and alive.exists()

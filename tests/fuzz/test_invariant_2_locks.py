"""Invariant 2: one writer per output.

A folder a command fills over time (a training run, an encode, a demo) or builds whole (a
vector set, a consolidated folder) is held by that command while it writes
(`mmtp.spec.files.folder_lock`); a second writer is refused, naming the first (its pid, host,
command and start); a lock whose process died is taken over.

    test_one_writer_per_output        every argument of every command whose kind is a locked
                                      output folder (walked from the parser): a live holder
                                      refuses the command by name and nothing is written; a
                                      holder killed with SIGKILL, or a lock file left by a dead
                                      process, is taken over and the command runs
    test_shards_of_one_encode_share_their_folder   the one exception, by design
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from conftest import LONG, check_command_outcome, examples, record
from entry_points import RECIPES, commands, invocation
from hypothesis import given
from hypothesis import strategies as st

import mmtp.spec.files as files
from mmtp.cli import main
from mmtp.scenes.pipeline import encode_dataset
from mmtp.scenes.sources import synthetic_items
from mmtp.spec.flags import NewFolder, OutputFolder

HOLDER = """
import sys, time
from mmtp.spec.files import folder_lock, new_folder_lock
kind, path, shared, name = sys.argv[1], sys.argv[2], sys.argv[3] == "shared", sys.argv[4]
lock = new_folder_lock(path) if kind == "new" else folder_lock(path, shared=shared, name=name)
with lock:
    print("held", flush=True)
    time.sleep(600)
"""

LOCKED = [(c, a) for c in commands() for a in c.outputs if isinstance(a.kind, OutputFolder) and a.kind.locked]


def _target(argv: list[str], argument, out: Path) -> Path:
    if argument.flag:
        return Path(argv[argv.index(argument.flag) + 1])
    return next(Path(a) for a in argv if a.startswith(str(out)) and argument.action.dest in Path(a).name)


def hold(target: Path, new_folder: bool, shared: bool = False, name: str = files.LOCK_NAME) -> subprocess.Popen:
    """A process holding `target`'s lock (the lock a command writing it takes), once it says so."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, "new" if new_folder else "folder", str(target),
                             "shared" if shared else "exclusive", name], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _lock_file(target: Path, new_folder: bool) -> Path:
    return target.parent / f".{target.name}.lock" if new_folder else target / files.LOCK_NAME


def test_every_locked_output_is_found():
    """The enumeration is not vacuous: the commands that fill or build folders are among them."""
    names = {c.name for c, _ in LOCKED}
    assert {"train", "scenes encode", "demo", "consolidate", "vectors export"} <= names, names


@examples(short=5, long=200)
@given(data=st.data())
def test_one_writer_per_output(samples, scratch, capsys, data):
    cmd, argument = data.draw(st.sampled_from(LOCKED), label="command, output")
    runs_through = LONG or not RECIPES[cmd.name].slow  # the scenarios that run the command to its end
    scenario = data.draw(st.sampled_from(["live holder", "holder killed", "stale record of a dead process"]
                                         if runs_through else ["live holder"]), label="scenario")
    out = scratch()
    argv = invocation(cmd, samples, out)
    target = _target(argv, argument, out)
    new_folder = isinstance(argument.kind, NewFolder)
    if not new_folder:
        target.mkdir(parents=True, exist_ok=True)
    holder = None
    if scenario in ("live holder", "holder killed"):
        holder = hold(target, new_folder)
    if scenario == "holder killed":
        _kill(holder)
    if scenario == "stale record of a dead process":
        dead = subprocess.Popen([sys.executable, "-c", ""])
        dead.wait()
        _lock_file(target, new_folder).write_text(json.dumps({"pid": dead.pid, "host": files.HOST,
                                                              "command": "mmtp (killed)", "since": "earlier"}))
    before = sorted(p.name for p in target.iterdir()) if target.is_dir() else None
    capsys.readouterr()
    try:
        status = main(argv)
    finally:
        if holder is not None:
            _kill(holder)
    err = capsys.readouterr().err
    record(f"mmtp {cmd.name} {argument.name}", scenario)
    if scenario == "live holder":
        assert status == 2 and f"in use by pid {holder.pid}" in err, (argv, status, err)
        assert str(target) in err, err  # the folder is named
        after = sorted(p.name for p in target.iterdir()) if target.is_dir() else None
        assert after == before, (argv, "the refused command wrote into the folder", before, after)
    else:
        assert "in use by" not in err, (argv, scenario, err)
        assert status == 0, (argv, scenario, status, err)
    check_command_outcome(argv, status, err)


def test_shards_of_one_encode_share_their_folder(tmp_path):
    """Shards (--shard I/N) of one encode write one folder together; the same shard twice, or an
    unsharded run beside a shard, are refused by name."""
    out = tmp_path / "caches"
    out.mkdir()
    shard = hold(out, False, shared=True)  # shard 0/2 in progress: it holds the folder shared ...
    lock = hold(out, False, name=".mmtp-lock-shard-0-of-2")  # ... and its shard exclusively
    try:
        report = encode_dataset(synthetic_items(2), out, shard=(1, 2), progress=False)  # the other shard runs
        assert report.failed == 0 and report.items == 1
        for shard_spec in ((0, 2), None):
            try:
                encode_dataset(synthetic_items(2), out, shard=shard_spec, progress=False)
            except files.FolderLocked as exc:
                assert f"in use by pid {shard.pid if shard_spec is None else lock.pid}" in str(exc), exc
            else:
                raise AssertionError(f"shard {shard_spec} was not refused")
    finally:
        _kill(shard)
        _kill(lock)

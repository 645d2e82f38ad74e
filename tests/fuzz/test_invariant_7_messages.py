"""Invariant 7: an error names the file and the field.

Every command (walked from the parser), each of its input arguments given what a user could
give it by mistake: a damaged copy of the format it reads, a file or folder of another format,
an empty file, an empty folder, bytes that are no format at all. The outcome rule
(`conftest.check_command_outcome`): the command runs, or fails with one line that names the
argument or the file; never a traceback, and never a message a user cannot act on ("need at
least one array to concatenate", "range() arg 3 must not be zero", a protobuf DecodeError,
a KeyError, ...).

    test_every_input_of_every_command_refuses_by_name
    test_an_onnx_model_named_by_the_environment_is_refused_by_name   MMTP_ONNX_MODEL, an entry
        point outside the parser
"""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import LONG, check_command_outcome, examples, record
from entry_points import FORMATS, RECIPES, commands, invocation
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_readers import damage

from mmtp.cli import main
from mmtp.spec.flags import InputFile, InputFolder, InputPath

INPUTS = [(c, a) for c in commands() for a in c.of_kind(InputFile, InputFolder, InputPath)]


def _hostile(draw, samples, folder, argument):
    """A value a user could give `argument` by mistake, and what it is."""
    kind = argument.kind
    own = [f for f in kind.formats if f in FORMATS]
    what = draw(st.sampled_from(["damaged copy", "another format", "empty file", "empty folder", "junk bytes"]),
                label="hostile input")
    if what == "damaged copy" and own:
        copy = samples.copy(draw(st.sampled_from(own)), folder)
        files = sorted(p for p in copy.rglob("*") if p.is_file() and p.stat().st_size) if copy.is_dir() else [copy]
        victim = draw(st.sampled_from(files))
        victim.write_bytes(draw(damage(victim.read_bytes())))
        return str(copy), what
    if what in ("another format", "damaged copy"):
        other = draw(st.sampled_from(sorted(set(FORMATS) - set(own))))
        return str(samples.copy(other, folder)), "another format"
    if what == "empty file":
        path = folder / "empty.npz"
        path.write_bytes(b"")
        return str(path), what
    if what == "empty folder":
        path = folder / "empty"
        path.mkdir()
        return str(path), what
    path = folder / "junk.json"
    path.write_bytes(bytes(range(256)) * 3)
    return str(path), what


@examples(short=16, long=3000)
@given(data=st.data())
def test_every_input_of_every_command_refuses_by_name(samples, scratch, capsys, data):
    pool = [(c, a) for c, a in INPUTS if LONG or not RECIPES[c.name].slow]
    cmd, argument = data.draw(st.sampled_from(pool), label="command, input")
    folder = scratch()
    value, what = _hostile(data.draw, samples, folder, argument)
    out = folder / "out"
    out.mkdir()
    if argument.flag:
        argv = invocation(cmd, samples, out, overrides={argument.name: value})
    else:
        argv = invocation(cmd, samples, out)
        positionals = [a for a in cmd.arguments if a.flag is None and a.kind is not None]
        argv[len(cmd.words) + positionals.index(argument)] = value
    capsys.readouterr()
    status = main(argv)
    err = capsys.readouterr().err
    outcome = check_command_outcome(argv, status, err, f"mmtp {cmd.name} {argument.name}")
    record(f"mmtp {cmd.name} {argument.name}", outcome, what)


def test_an_onnx_model_named_by_the_environment_is_refused_by_name(samples, tmp_path):
    """MMTP_ONNX_MODEL names the graph `--impl onnx` runs: a damaged one, a folder, another
    format are each one line naming the file, never a protobuf DecodeError."""
    cases = {"junk": tmp_path / "junk.onnx", "folder": tmp_path / "a-folder", "weights": samples.path("weights")}
    cases["junk"].write_bytes(b"\x08\x07" + bytes(range(200)))
    cases["folder"].mkdir()
    for name, path in cases.items():
        env = {**os.environ, "MMTP_ONNX_MODEL": str(path)}
        proc = subprocess.run([sys.executable, "-m", "mmtp", "conform", "--impl", "onnx", "--check",
                               "determinism.forward", "--quiet"], capture_output=True, text=True, env=env, timeout=600)
        argv = ["conform", "--impl", "onnx", str(path)]
        check_command_outcome(argv, proc.returncode, proc.stderr, "MMTP_ONNX_MODEL")
        assert proc.returncode == 2 and str(path) in proc.stderr, (name, proc.stderr)

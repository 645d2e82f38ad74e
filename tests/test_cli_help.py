"""The command line explains itself: every command and every argument of every command has
help text (the parser is walked, so a new flag without help fails here), `mmtp --help`
describes the tool, `mmtp conform --help` lists every built-in adapter of the registry, and a
command that needs an optional dependency that is missing names the extra that installs it."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from mmtp.cli import build_parser, extra_providing


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    """(command path, parser, its sub-command helps) for the parser and every sub-parser."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, sub in action.choices.items():
                assert (helps.get(name) or "").strip(), f"`{' '.join(path + (name,))}` has no help line in its parent"
                yield from _walk(sub, path + (name,))


def test_every_argument_of_every_command_has_help():
    missing = []
    for path, parser in _walk(build_parser(), ("mmtp",)):
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)) or action.help == argparse.SUPPRESS:
                continue
            if not (action.help or "").strip():
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, "arguments without help text:\n" + "\n".join(missing)


def test_the_walk_sees_every_command():
    paths = {" ".join(path) for path, _ in _walk(build_parser(), ("mmtp",))}
    assert {"mmtp conform", "mmtp vectors check", "mmtp scenes encode", "mmtp train", "mmtp evaluate",
            "mmtp predict", "mmtp export-weights", "mmtp plot", "mmtp params", "mmtp demo"} <= paths, paths


def test_mmtp_help_describes_the_tool():
    text = build_parser().format_help()
    assert "register" not in text and "subsystem" not in text  # not the code's own docstring
    assert "predict" in text and "reference" in text


def test_conform_help_lists_every_built_in_adapter():
    from mmtp.conformance.adapters import ADAPTERS

    parsers = dict((" ".join(path), parser) for path, parser in _walk(build_parser(), ("mmtp",)))
    text = " ".join(parsers["mmtp conform"].format_help().split())
    for name, entry in ADAPTERS.items():
        if entry.fast:  # aliases (torch32) are not repeated
            assert f"{name}:" in text, f"`mmtp conform --help` does not list the built-in adapter {name!r}"
    assert "onnx" in text and "keras" in text


def test_extras_are_read_from_the_package_metadata():
    assert extra_providing("hypothesis") == "conformance"
    assert extra_providing("hypothesis.strategies") == "conformance"
    assert extra_providing("torch") == "torch"
    assert extra_providing("matplotlib") == "plot"
    assert extra_providing("pyarrow") == "data"
    assert extra_providing("numpy") is None and extra_providing("mypkg") is None


BLOCKED = """
import sys
sys.modules["hypothesis"] = None          # as if the conformance extra were not installed
from mmtp.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def test_a_missing_extra_is_an_error_that_names_it():
    done = subprocess.run([sys.executable, "-c", BLOCKED, "conform", "--impl", "reference"], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "install mmtp[conformance]" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_the_python_api_names_the_extra_too():
    code = ("import sys; sys.modules['hypothesis'] = None\n"
            "import mmtp.conformance as c\n"
            "try:\n    c.run_suite\nexcept ModuleNotFoundError as e:\n    print(e)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "install mmtp[conformance]" in done.stdout, done.stdout + done.stderr


def test_vectors_check_lists_only_what_matters():
    """One row per output (not per case), and what the adapter does not support in one line."""
    from pathlib import Path

    from mmtp.conformance.adapters.reference import ReferenceAdapter
    from mmtp.conformance.vectors.check import check_vectors

    class ForwardOnly(ReferenceAdapter):  # a port without loss and metrics, as ONNX's and Keras'
        capabilities = frozenset({"forward", "attention"})

    folder = Path(__file__).parent / "data" / "vectors" / "small"
    report = check_vectors(folder, ForwardOnly)
    assert report.exit_code == 0
    text = report.table()
    rows = [line for line in text.splitlines() if line.split()[:1] and line.split()[0] in
            {r.case for r in report.rows}]
    outputs = {r.output for r in report.rows if r.status != "not supported"}
    assert len(rows) == len(outputs) < 20, text
    assert not [line for line in rows if "not supported" in line]
    (unsupported,) = [line for line in text.splitlines() if line.startswith("not supported by this adapter:")]
    assert "loss" in unsupported and "metrics.argoverse1" in unsupported
    assert len(text.splitlines()) < 30
    every = report.table(every_row=True)
    assert len(every.splitlines()) > len(report.rows)  # the full table is still there when asked for

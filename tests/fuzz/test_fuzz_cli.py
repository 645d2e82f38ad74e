"""Fuzzing `mmtp` from the command line: hostile paths and values for every flag of
`mmtp scenes inspect|encode` and `mmtp params`, in process (`mmtp.cli.main`) and as a subprocess.

The outcome rule for a command: exit status 0, 1 (some items failed) or 2 (usage or input);
never a traceback (no --debug); a failure with status 2 is one line, from argparse
("usage: ... error: ...") or from mmtp ("mmtp <command>: error: ..."), naming the argument.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import poison
import pytest
from conftest import examples, record
from hypothesis import given
from hypothesis import strategies as st

from mmtp.cli import main
from mmtp.spec import small_config

NUMBERS = ["-1", "0", "1", "2", "abc", "1.5", "1e3", "99999999999999999999"]
SMALL_NUMBERS = ["-1", "0", "1", "2", "abc"]


@functools.lru_cache(maxsize=None)
def hostile_paths(base: str) -> dict[str, str]:
    root = Path(base) / "hostile"
    if not root.exists():
        root.mkdir(parents=True)
        (root / "folder").mkdir()
        (root / "binary.json").write_bytes(bytes(range(256)) * 8)
        (root / "empty.json").write_text("")
        (root / "list.json").write_text("[1, 2, 3]")
        (root / "string.json").write_text('"paper"')
        (root / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
        (root / "unknown.json").write_text('{"bogus": 1}')
        (root / "bad-value.json").write_text('{"history_steps": true}')
        (root / "small.json").write_text(small_config().to_json())
        (root / "loop").symlink_to("loop")
        (root / "loops").mkdir()
        (root / "loops" / "up").symlink_to("..")
        (root / "torn").mkdir()
        (root / "torn" / "manifest.json").write_text('{"format_version": 1, "con')
        poison.poison_flipped_feather(root / "items")
        poison.poison_deep_map(root / "items")
        poison.poison_bool_position(root / "items")
        poison.poison_garbage_csv(root / "items")
    names = ["folder", "binary.json", "empty.json", "list.json", "string.json", "deep.json", "unknown.json",
             "bad-value.json", "small.json", "loop", "loops", "torn", "items", "items/flipped-feather",
             "items/deep-map", "items/bool-position", "items/garbage.csv", "nothing-here"]
    return {n: str(root / n) for n in names}


@st.composite
def command(draw, paths: dict[str, str], out: str) -> list[str]:
    choose_path = st.sampled_from(sorted(paths.values()) + ["synthetic", "synthetic:3", "synthetic:-1",
                                                            "synthetic:abc"])
    sub = draw(st.sampled_from(["inspect", "encode", "encode", "params"]))
    if sub == "params":
        argv = ["params", "--config", draw(choose_path)]
        if draw(st.booleans()):
            argv += ["--impl", draw(st.sampled_from(["reference", "bogus"]))]
        return argv
    argv = ["scenes", sub, draw(choose_path)]
    if sub == "encode":
        argv.append(draw(st.sampled_from([out, out, paths["torn"], paths["binary.json"], paths["binary.json"] + "/x",
                                          paths["loop"]])))
        argv.append("--no-progress")
    flags = {
        "--config": choose_path, "--windows": st.sampled_from(["paper", "av2", "bogus"]),
        "--targets": st.sampled_from(["default", "focal", "all", "bogus"]),
        "--steps": st.sampled_from(["default", "all", "bogus"]), "--stride": st.sampled_from(NUMBERS),
        "--target-history": st.sampled_from(["full", "current", "bogus"]),
        "--max-samples-per-scene": st.sampled_from(NUMBERS), "--limit": st.sampled_from(NUMBERS),
        "--av1-map": st.sampled_from(["json:loads", "no_such_module:f", "nocolon", "os:sep"]),
    }
    if sub == "encode":
        flags.update({"--synthetic": st.sampled_from(SMALL_NUMBERS + ["99999999999999999999"]),
                      "--seed": st.sampled_from(NUMBERS), "--workers": st.sampled_from(SMALL_NUMBERS),
                      "--shard": st.sampled_from(["0/2", "1/2", "3/2", "x", "1/0", "-1/2"]),
                      "--dtype": st.sampled_from(["float32", "float64", "float16"])})
    for flag in draw(st.lists(st.sampled_from(sorted(flags)), max_size=4, unique=True)):
        argv += [flag, draw(flags[flag])]
    for switch in draw(st.lists(st.sampled_from(["--allow-empty-map", "--skip-bad-lanes", "--json", "--compress",
                                                 "--strict"]), max_size=2, unique=True)):
        if switch == "--json" and sub == "encode" or switch in ("--compress", "--strict") and sub == "inspect":
            continue
        argv.append(switch)
    if "--config" not in argv and draw(st.booleans()):
        argv += ["--config", paths["small.json"], "--max-samples-per-scene", "2"]  # quick
    return argv


def check_outcome(argv: list[str], status: int, stderr: str) -> None:
    assert status in (0, 1, 2), (argv, status, stderr)
    assert "Traceback" not in stderr, (argv, stderr)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if status == 2:
        assert lines, (argv, "exit 2 without a message")
        last = lines[-1]
        argparse_error = "error:" in last and any(ln.startswith("usage:") for ln in lines)
        mmtp_error = last.startswith("mmtp ") and ": error: " in last and len(lines) == 1
        assert argparse_error or mmtp_error, (argv, stderr)
        if mmtp_error:  # it names an argument: a path or value given, a flag, or a file under one
            named = [a for a in argv[1:] if len(a) > 2 and a in last] + [f for f in argv if f.startswith("--")
                                                                          and f in last]
            assert named or "synthetic" in last, (argv, last)
        record(f"mmtp {argv[0]}", "refused", "argparse" if argparse_error else "mmtp")
    else:
        record(f"mmtp {argv[0]}", "result", f"exit {status}")


@examples(short=30, long=1500)
@given(st.data())
def test_cli_in_process(tmp_path_factory, capsys, data):
    paths = hostile_paths(str(tmp_path_factory.getbasetemp()))
    argv = data.draw(command(paths, str(tmp_path_factory.mktemp("out") / "o")))
    capsys.readouterr()
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's usage errors
        status = exc.code
    check_outcome(argv, status, capsys.readouterr().err)


@examples(short=3, long=60)
@given(st.data())
def test_cli_as_a_subprocess(tmp_path_factory, data):
    paths = hostile_paths(str(tmp_path_factory.getbasetemp()))
    argv = data.draw(command(paths, str(tmp_path_factory.mktemp("out") / "o")))
    proc = subprocess.run([sys.executable, "-m", "mmtp", *argv], capture_output=True, text=True, timeout=300)
    check_outcome(argv, proc.returncode, proc.stderr)
    if proc.returncode == 0 and argv[:2] == ["scenes", "inspect"] and "--json" in argv:
        json.loads(proc.stdout[proc.stdout.index("[") if proc.stdout.lstrip().startswith("[") else
                               proc.stdout.index("{"):])


@pytest.mark.parametrize("args", [["params", "--config", "@deep.json"], ["params", "--config", "@folder"],
                                  ["params", "--config", "@binary.json"], ["params", "--config", "@loop"],
                                  ["scenes", "inspect", "@items/flipped-feather"],
                                  ["scenes", "encode", "@items", "@folder/out", "--workers", "2"]])
def test_cli_hostile_paths_one_line_each(tmp_path_factory, args):
    paths = hostile_paths(str(tmp_path_factory.getbasetemp()))
    argv = [paths[a[1:].split("/out")[0]] + ("/out" if a.endswith("/out") else "") if a.startswith("@") else a
            for a in args]
    if "encode" in argv:
        argv += ["--no-progress", "--allow-empty-map", "--config", paths["small.json"], "--max-samples-per-scene", "2"]
    proc = subprocess.run([sys.executable, "-m", "mmtp", *argv], capture_output=True, text=True, timeout=300)
    check_outcome(argv, proc.returncode, proc.stderr)
    assert proc.returncode == (1 if "encode" in argv else 2), proc.stderr

"""Every page a user reads (README.md and every docs/*.md, found anew on each run) says
only what runs.

Default run (fast):
- every ```python block compiles, and every name it imports exists (a stale name such as
  `from mmtp.reference import Config` fails here);
- every `mmtp` command line of a ```bash block parses with the real parser (a removed or
  renamed flag fails here);
- every dotted `mmtp.X` name the prose mentions resolves to a module or attribute;
- no page carries development history: issue numbers, commit hashes, paths of a machine.

Slow profile (`python -m pytest -m slow`): each page's blocks are run, in order, in a fresh
folder, as a user would: a ```python block whose first line is a comment naming a file
(`# mypkg/port_adapter.py`) is written to that file before anything runs (a page may show
the command before the file it uses); the others run in order, in one namespace per page; each `mmtp` command line then runs in a shell in that folder, after the substitutions
of `SUBSTITUTIONS` (small sizes, the shared data for placeholders; each with its reason).
docs/walkthrough.md's Python is run by tests/test_walkthrough.py, which also compares what
it prints. The commands in `NOT_RUN` are parsed but not run, each for the reason given.
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import importlib.util
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```(\w*)[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
FILE_BLOCK = re.compile(r"\A# ([\w./-]+\.py)\b")
SHELL = ("bash", "sh", "shell", "console")
PYTHON_TESTED_ELSEWHERE = {"docs/walkthrough.md": "tests/test_walkthrough.py runs its blocks and compares their output"}


def pages() -> list[str]:
    """README.md and every docs/*.md, relative to the repository root."""
    return ["README.md"] + sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md"))


def fenced(page: str) -> list[tuple[str, str, int]]:
    """(language, body, line) of every fenced block of a page."""
    text = (ROOT / page).read_text(encoding="utf-8")
    return [(m.group(1), m.group(2), text.count("\n", 0, m.start()) + 2) for m in FENCE.finditer(text)]


def shell_lines(body: str) -> list[str]:
    """The logical lines of a shell block: continuations joined, comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", body)
    out = []
    for line in joined.splitlines():
        line = re.sub(r"(^|\s)#.*$", "", line).strip()
        if line:
            out.append(line)
    return out


def mmtp_commands(line: str) -> list[str]:
    """The `mmtp ...` commands of one shell line (also after `&&`), with any VAR=value prefix."""
    out = []
    for part in re.split(r"\s*(?:&&|;)\s*", line):
        if re.match(r"^(?:[A-Z_][A-Z0-9_]*=\S+\s+)*mmtp\s", part + " "):
            out.append(part)
    return out


def command_lines() -> list[tuple[str, int, str]]:
    """(page, line, command) of every `mmtp` command in a shell block of every page."""
    found = []
    for page in pages():
        for lang, body, line in fenced(page):
            if lang in SHELL:
                for shell_line in shell_lines(body):
                    found += [(page, line, c) for c in mmtp_commands(shell_line)]
    return found


def python_blocks() -> list[tuple[str, int, str]]:
    return [(page, line, body) for page in pages() for lang, body, line in fenced(page) if lang == "python"]


# ---- the fast checks --------------------------------------------------------------------------

def test_every_page_is_found_and_has_code():
    found = pages()
    assert "README.md" in found and "docs/porting.md" in found and "docs/model.md" in found, found
    assert len(command_lines()) > 30 and len(python_blocks()) > 10


def _resolves(name: str) -> bool:
    """A dotted name is an importable module, or an attribute path inside one."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        module = ".".join(parts[:i])
        try:
            found = importlib.util.find_spec(module)
        except (ImportError, ValueError):
            found = None
        if found is None:
            continue
        if i == len(parts):
            return True
        try:
            obj = importlib.import_module(module)
        except Exception:
            return False
        for part in parts[i:]:
            if not hasattr(obj, part):
                return False
            obj = getattr(obj, part)
        return True
    return False


def _page_modules(page: str) -> set[str]:
    """Modules a page defines itself in file blocks (`# mypkg/port.py` -> mypkg, mypkg.port)."""
    out = set()
    for lang, body, _ in fenced(page):
        match = FILE_BLOCK.match(body) if lang == "python" else None
        if match:
            parts = match.group(1)[:-3].split("/")
            out |= {".".join(parts[: i + 1]) for i in range(len(parts))}
    return out


@pytest.mark.parametrize("page", pages())
def test_python_blocks_compile_and_import_what_exists(page):
    problems = []
    own = _page_modules(page) | {"mypkg"}
    for lang, body, line in fenced(page):
        if lang != "python":
            continue
        try:
            tree = ast.parse(body)
        except SyntaxError as exc:
            problems.append(f"{page}:{line + (exc.lineno or 1) - 1}: does not compile: {exc.msg}")
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [f"{node.module}.{alias.name}" for alias in node.names if alias.name != "*"]
            else:
                continue
            for name in names:
                if name.split(".")[0] in own or name.rsplit(".", 1)[0] in own:
                    continue
                if not _resolves(name):
                    problems.append(f"{page}:{line + node.lineno - 1}: imports {name}, which does not exist")
    assert not problems, "\n".join(problems)


def syntax_parser():
    """`mmtp`'s parser with every path argument taking any text: the pages' commands name files
    that exist only where they are run (their runs are `test_every_block_of_the_page_runs`), so
    these tests check flags, choices and values, not whether a path exists here."""
    import argparse

    from mmtp.cli import build_parser
    from mmtp.spec.flags import _Path

    parser = build_parser()
    todo = [parser]
    while todo:
        p = todo.pop()
        for action in p._actions:
            if isinstance(action.type, _Path):
                action.type = str
            if isinstance(action, argparse._SubParsersAction):
                todo.extend(action.choices.values())
    return parser


def test_every_mmtp_command_line_parses():
    parser = syntax_parser()
    problems = []
    for page, line, command in command_lines():
        argv = shlex.split(command)
        while argv and re.match(r"^[A-Z_][A-Z0-9_]*=", argv[0]):
            argv.pop(0)
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                parser.parse_args(argv[1:])
        except SystemExit:
            problems.append(f"{page} (block at line {line}): `{command}`: {err.getvalue().strip().splitlines()[-1]}")
    assert not problems, "\n".join(problems)


MODULE_NAME = re.compile(r"`(mmtp(?:\.[A-Za-z_]\w*)+)")
NOT_MODULES = {"mmtp.config": "the ONNX model's metadata key holding the configuration"}


@pytest.mark.parametrize("page", pages())
def test_dotted_names_in_the_prose_resolve(page):
    text = (ROOT / page).read_text(encoding="utf-8")
    stale = sorted({n for n in MODULE_NAME.findall(text) if n not in NOT_MODULES and not _resolves(n)})
    assert not stale, f"{page} names what does not exist: {stale}"


HISTORY = [
    (re.compile(r"\b[Ii]ssues? #?\d+"), "an issue number"),
    (re.compile(r"#\d{1,4}\b(?!\w)"), "an issue number"),
    (re.compile(r"\bcommit\s+[0-9a-f]{7,40}\b"), "a commit hash"),
    # a hexadecimal run of 7-40 with a letter and a digit, not part of a dataset id (1a2b-...)
    (re.compile(r"(?<![\w-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}(?![\w-])"), "a commit hash"),
    (re.compile(r"(?<![\w.])/(?:work|root|home|tmp|Users|mnt)/[\w./-]*"), "a path of a machine"),
    (re.compile(r"\.\./shared\b"), "a path of this project's machine"),
]
# dataset ids that look like hashes: the Argoverse 2 logs and scenario the docs discuss
DATASET_IDS = {"adcf7d18", "3b3570b4", "7fab2350", "0a1e6f0a"}


@pytest.mark.parametrize("page", pages())
def test_no_development_history_in_the_docs(page):
    problems = []
    for number, line in enumerate((ROOT / page).read_text(encoding="utf-8").splitlines(), 1):
        for pattern, what in HISTORY:
            for match in pattern.finditer(line):
                if match.group(0) not in DATASET_IDS:
                    problems.append(f"{page}:{number}: {what}: {match.group(0)!r}")
    assert not problems, "\n".join(problems)


def test_the_history_patterns_find_what_they_are_for():
    samples = {"as issue 15 asked": "an issue number", "see #12": "an issue number",
               "fixed in commit 1083472": "a commit hash", "the tree of d3eb229 and": "a commit hash",
               "DIR=/work/shared/data ran": "a path of a machine", "in ../shared/data": "a path of this project's machine"}
    for text, what in samples.items():
        assert any(p.search(text) and w == what for p, w in HISTORY), text
    for clean in ("scenario 0a1e6f0a-1817-4a98", "1e-5 and 2e-15", "6,328,125 parameters", "B = 64, 1024 wide"):
        hits = [m.group(0) for p, _ in HISTORY for m in p.finditer(clean)]
        assert not [h for h in hits if h not in DATASET_IDS], (clean, hits)


# ---- the slow run: every block, as a user would ----------------------------------------------

# (pattern, replacement, why): applied in order to each command before it runs
SUBSTITUTIONS = [
    (r"\bDATA/train\b", "$MMTP_ARGOVERSE2_DIR/sensor_logs", "a placeholder: the shared Argoverse 2 sensor logs"),
    (r"\bDATA/val\b", "$MMTP_ARGOVERSE2_DIR/scenarios", "a placeholder: the shared Argoverse 2 scenario"),
    (r"/data/av2/(train|val|test)\b", "$MMTP_ARGOVERSE2_DIR/scenarios", "a placeholder for the Argoverse 2 splits"),
    (r"/data/av1/\w+/data\b", "$MMTP_ARGOVERSE2_DIR/sensor_logs",
     "Argoverse 1 data and its map API are not shipped: the chain after it runs on sensor logs"),
    (r" --av1-map \S+", "", "the Argoverse 1 map API, not shipped (the sensor logs hold their maps)"),
    (r"(?<![\w/])tests/data/", f"{ROOT}/tests/data/", "the repository's committed files (the page runs in a fresh folder)"),
    (r"--workers \d+", "--workers 1", "the test machine's cores"),
    (r"--device cuda", "--device cpu", "no GPU"),
    (r"--synthetic 1000\b", "--synthetic 20", "small sizes"),
    (r"^(mmtp scenes encode (?!.*--config).*)$", r"\1 --config small --no-progress",
     "small sizes: the caches that the training commands read hold the tiny model's sizes"),
    (r"^(mmtp train .*)$", r"\1 --config small --epochs 1 --batch-size 256 --no-progress",
     "small sizes: one epoch of a tiny model in batches of 256 (a hundred steps on the shared sensor logs), "
     "so that the commands after it have its best.pt"),
    (r"vectors export DIR --config paper", "vectors export golden-paper --config small",
     "the paper's set is 51 MB a weight file"),
    (r"\bDIR\b", "golden", "a placeholder: the set the page exported"),
    (r"^(mmtp conform --impl (?:onnx|keras|mypkg\.conformance_adapter:make_adapter)\b(?!.*--check).*)$",
     r"\1 --check equivalence.outputs",
     "the whole suite on the ONNX and Keras ports takes minutes (export, XLA compilation) and runs in "
     "tests/test_ports_onnx.py and tests/test_ports_keras.py; here: that the command, the adapter and its runtime "
     "work (the ONNX adapter of docs/conformance.md exports the model again at each load_weights)"),
]
# (pattern, replacement, why): applied to each Python block before it runs
PYTHON_SUBSTITUTIONS = [
    (r'run_suite\("mypkg\.conformance_adapter:make_adapter", profile="ci"\)',
     'run_suite("mypkg.conformance_adapter:make_adapter", profile="ci", checks=["equivalence.outputs"])',
     "as for its command line: the ONNX adapter of docs/conformance.md exports the model again at each "
     "load_weights, minutes for the whole suite"),
]
COMMAND_TIMEOUT_S = 900  # one command of a page, wall-clock
NOT_RUN = {
    "mmtp demo": "tests/test_demo.py (slow) runs it as the README says, in a fresh folder, and compares what it "
                 "prints with the README's block",
}
# files a page's commands use that the page takes as given
FIXTURES = {
    "mypkg/__init__.py": "",
    "trained.npz": "weights",
    "mypkg/port.py": "README.md: # mypkg/port_adapter.py",
    "mypkg/port_adapter.py": "README.md: # mypkg/port_adapter.py",
    "town/0001.tracks.json": "tracks",  # docs/scenes.md's reader example reads it
}


def _substitute(command: str) -> str:
    for pattern, replacement, _ in SUBSTITUTIONS:
        command = re.sub(pattern, replacement, command)
    return command


def _fixtures(folder: Path) -> None:
    from mmtp.spec import Config, init_weights, save_weights

    for name, what in FIXTURES.items():
        target = folder / name
        if target.exists():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        if what == "weights":
            save_weights(target, init_weights(Config(), seed=0), Config())
        elif what == "tracks":
            from test_scenes_readers_registry import write_tracks  # the reader's tests' straight drive

            write_tracks(target)
        elif what.startswith("README.md: "):
            first = what.split(": ", 1)[1]
            (body,) = [b for lang, b, _ in fenced("README.md") if lang == "python" and b.startswith(first)]
            target.write_text(body)
        else:
            target.write_text(what)


def _text(output) -> str:
    """A subprocess's captured output as text (a timeout may hand it back as bytes)."""
    return output.decode(errors="replace") if isinstance(output, bytes) else (output or "")


def _run_page(page: str, folder: Path) -> list[str]:
    problems = []
    env = dict(os.environ, PYTHONPATH=str(folder), MPLBACKEND="Agg",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    namespace: dict = {"__name__": "docs"}
    for lang, body, line in fenced(page):  # the page's files first: its commands may come before them
        target = FILE_BLOCK.match(body) if lang == "python" else None
        if target:
            path = folder / target.group(1)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)
            (path.parent / "__init__.py").touch()
    for lang, body, line in fenced(page):
        if lang == "python":
            if FILE_BLOCK.match(body):
                continue
            if page in PYTHON_TESTED_ELSEWHERE:
                continue
            for pattern, replacement, _ in PYTHON_SUBSTITUTIONS:
                body = re.sub(pattern, replacement, body)
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    exec(compile(body, f"{page}, block at line {line}", "exec"), namespace)
            except Exception as exc:
                problems.append(f"{page}, python block at line {line}: {type(exc).__name__}: {exc}")
        elif lang in SHELL:
            for shell_line in shell_lines(body):
                for command in mmtp_commands(shell_line):
                    if any(command.startswith(skip) for skip in NOT_RUN):
                        continue
                    try:
                        ran = subprocess.run(["bash", "-c", _substitute(command)], cwd=folder, env=env,
                                             capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
                    except subprocess.TimeoutExpired as exc:
                        tail = (_text(exc.stdout) + _text(exc.stderr)).strip().splitlines()[-3:]
                        problems.append(f"{page}, block at line {line}: `{command}` -> `{_substitute(command)}` "
                                        f"ran past {COMMAND_TIMEOUT_S} s:\n    " + "\n    ".join(tail))
                        continue
                    if ran.returncode != 0:
                        tail = (ran.stdout + ran.stderr).strip().splitlines()[-3:]
                        problems.append(f"{page}, block at line {line}: `{command}` -> `{_substitute(command)}` "
                                        f"exited {ran.returncode}:\n    " + "\n    ".join(tail))
    return problems


def test_substitutions_keep_every_command_parseable():
    parser = syntax_parser()
    for page, line, command in command_lines():
        argv = shlex.split(_substitute(command).replace("$MMTP_ARGOVERSE2_DIR", "data"))
        while argv and re.match(r"^[A-Z_][A-Z0-9_]*=", argv[0]):
            argv.pop(0)
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(argv[1:])  # SystemExit fails the test with argparse's message


@pytest.mark.slow
@pytest.mark.argoverse
@pytest.mark.parametrize("page", pages())
def test_every_block_of_the_page_runs(page, tmp_path, monkeypatch):
    if not os.environ.get("MMTP_ARGOVERSE2_DIR"):
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set: the pages' commands read the shared Argoverse 2 samples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    _fixtures(tmp_path)
    from mmtp.scenes import sources

    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    readers = list(sources.READERS)  # a page may register a reader (docs/scenes.md)
    try:
        problems = _run_page(page, tmp_path)
    finally:
        sources.READERS[:] = readers
        sys.modules.pop("my_tracks", None)
        torch = sys.modules.get("torch")
        if torch is not None and threads is not None:
            torch.set_num_threads(threads)
        for name in [m for m in sys.modules if m == "mypkg" or m.startswith("mypkg.")]:
            del sys.modules[name]
    assert not problems, "\n".join(problems)

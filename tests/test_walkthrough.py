"""docs/walkthrough.md runs as written: its ```python blocks, in order, in one namespace, print
exactly the ```text block that follows each of them, and write the figures it shows.

The blocks run in a temporary folder (the walkthrough writes its figures to docs/figures/
relative to the working directory), so the committed figures are not rewritten by the test.
To regenerate the committed figures and the printed outputs after changing the walkthrough:

    python tests/test_walkthrough.py --update      # from the repository root

which runs the blocks from the repository root (figures to docs/figures/) and rewrites each
```text block with what its python block printed. Review the diff before committing it.
"""

from __future__ import annotations

import contextlib
import difflib
import io
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WALKTHROUGH = ROOT / "docs" / "walkthrough.md"
FENCE = re.compile(r"^```(\w*)[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
FIGURE_LINK = re.compile(r"!\[[^\]]*\]\((figures/walkthrough_[\w-]+\.png)\)")


def blocks(text: str) -> list[dict]:
    """The python blocks of the Markdown, each with its line number and the text block right
    after it (None when the next block is not a text block or prose comes between)."""
    fences = [(m.group(1), m.group(2), m.start(), m.end()) for m in FENCE.finditer(text)]
    out = []
    for i, (lang, body, start, end) in enumerate(fences):
        if lang != "python":
            continue
        expected = span = None
        if i + 1 < len(fences):
            next_lang, next_body, next_start, next_end = fences[i + 1]
            if next_lang == "text" and text[end:next_start].strip() == "":
                expected, span = next_body, (next_start, next_end)
        out.append({"code": body, "line": text.count("\n", 0, start) + 1, "expected": expected, "span": span})
    return out


def run_blocks(text: str) -> list[str]:
    """Run every python block in order in one namespace; what each printed."""
    namespace: dict = {"__name__": "walkthrough"}
    printed = []
    for block in blocks(text):
        buffer = io.StringIO()
        code = compile(block["code"], f"docs/walkthrough.md, block at line {block['line']}", "exec")
        with contextlib.redirect_stdout(buffer):
            exec(code, namespace)
        printed.append(buffer.getvalue())
    return printed


@contextlib.contextmanager
def torch_threads_kept():
    """The walkthrough's short training sets torch's thread count; give the rest of the
    test session back the count it had."""
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        yield
    finally:
        torch = sys.modules.get("torch")
        if torch is not None:
            torch.set_num_threads(before if before is not None else torch.get_num_threads())


def test_blocks_are_parsed_with_their_outputs():
    """The parser itself: a text block belongs to the python block right before it, only."""
    md = "a\n```python\nprint(1)\n```\n```text\n1\n```\nprose\n```python\nx = 2\n```\nmore\n```text\nno\n```\n"
    got = blocks(md)
    assert [b["code"] for b in got] == ["print(1)\n", "x = 2\n"]
    assert [b["expected"] for b in got] == ["1\n", None]
    assert [b["line"] for b in got] == [2, 9]


def test_walkthrough_runs_and_prints_what_it_shows(tmp_path, monkeypatch):
    text = WALKTHROUGH.read_text(encoding="utf-8")
    parsed = blocks(text)
    assert len(parsed) >= 10, "the walkthrough lost its code blocks"
    monkeypatch.chdir(tmp_path)
    with torch_threads_kept():
        printed = run_blocks(text)
    problems = []
    for block, got in zip(parsed, printed):
        if block["expected"] is None:
            if got:
                problems.append(f"block at line {block['line']} printed output but no ```text block follows:\n{got}")
            continue
        if got != block["expected"]:
            diff = "".join(difflib.unified_diff(block["expected"].splitlines(True), got.splitlines(True),
                                                "shown in docs/walkthrough.md", "printed now"))
            problems.append(f"block at line {block['line']}:\n{diff}")
    assert not problems, "\n\n".join(problems)

    # the figures the walkthrough shows: written by its own code, decodable, not blank, committed
    linked = sorted(set(FIGURE_LINK.findall(text)))
    assert linked, "the walkthrough shows no figure"
    import matplotlib.image as mpimg

    written = sorted(p.name for p in (tmp_path / "docs" / "figures").glob("walkthrough_*.png"))
    assert written == sorted(Path(p).name for p in linked), (written, linked)
    for name in written:
        image = mpimg.imread(tmp_path / "docs" / "figures" / name)  # (H, W, 3 or 4) floats in [0, 1]
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200, (name, image.shape)
        rgb = image[..., :3].reshape(-1, 3)
        assert rgb.std(axis=0).max() > 0.05, f"{name} is blank"
        assert len(np.unique(np.round(rgb, 2), axis=0)) > 20, f"{name} has almost no colours"
        assert (ROOT / "docs" / "figures" / name).is_file(), f"docs/figures/{name} is not committed"


def update() -> None:
    """Run the blocks from the repository root and rewrite each ```text block (see the module docstring)."""
    import os

    os.chdir(ROOT)
    text = WALKTHROUGH.read_text(encoding="utf-8")
    parsed = blocks(text)
    printed = run_blocks(text)
    pieces, at = [], 0
    for block, got in zip(parsed, printed):
        if block["span"] is None:
            if got:
                raise SystemExit(f"block at line {block['line']} prints but has no ```text block after it; add one")
            continue
        start, end = block["span"]
        pieces += [text[at:start], "```text\n" + got + "```"]
        at = end
    pieces.append(text[at:])
    WALKTHROUGH.write_text("".join(pieces), encoding="utf-8")
    print(f"rewrote {WALKTHROUGH.relative_to(ROOT)} ({len(parsed)} python blocks) and docs/figures/walkthrough_*.png")


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        raise SystemExit("usage: python tests/test_walkthrough.py --update")
    update()

"""The README's "validate a third-party port" example runs as written and passes the suite."""

import importlib.util
import sys
from pathlib import Path

from mmtp.conformance import run_suite

ROOT = Path(__file__).resolve().parents[1]
PAGES = (ROOT / "README.md", ROOT / "docs" / "model.md")


def _readme_block(first_line: str) -> str:
    """The code block starting with first_line, in the README or the model's page."""
    text = next(t for t in (p.read_text() for p in PAGES) if first_line in t)
    start = text.index(first_line)
    return text[start : text.index("```", start)]


def test_readme_port_adapter_passes_and_reports_missing_capabilities(tmp_path, monkeypatch):
    source = _readme_block("# mypkg/port_adapter.py")
    path = tmp_path / "readme_port_adapter.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("readme_port_adapter", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "readme_port_adapter", module)
    spec.loader.exec_module(module)

    report = run_suite(module.make_adapter, profile="ci", checks=["equivalence.outputs", "masking", "loss", "winner_take_all"])
    statuses = {r.name: r.status for r in report.results}
    assert report.passed, report.table()
    assert statuses["equivalence.outputs"] == "passed"
    assert statuses["masking.agents"] == "passed" and statuses["masking.lanes"] == "passed"
    assert statuses["loss.brute_force"] == "not supported"
    assert statuses["winner_take_all.model_gradients"] == "not supported"


def test_readme_quick_start_blocks_run_as_written():
    """The README's NumPy and torch examples run as written, and print what the README says."""
    import contextlib
    import io

    numpy_example = _readme_block("from mmtp.spec import Config, init_weights\nfrom mmtp.reference import")
    torch_example = _readme_block("import torch\nfrom mmtp.spec import Config, init_weights")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(numpy_example, "README numpy example", "exec"), {})
        namespace: dict = {}
        exec(compile(torch_example, "README torch example", "exec"), namespace)
    printed = out.getvalue().splitlines()
    assert printed[0] == "(2, 6, 40, 10)"  # the comment in the README says so
    assert set(namespace["terms"]) >= {"loss", "score_loss", "trajectory_loss"}

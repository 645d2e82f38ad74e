"""docs/protocol.md says what the code does: its tables are the contract's names, axes and
dtypes and the canonical weights' shapes; its example frame is the bytes the client writes;
its skeleton port, standard Python only, is driven by the suite and gets the verdicts it
promises. (Its commands run in tests/test_docs.py's slow profile, as every page's do.)"""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import pytest

from mmtp.conformance import CAPABILITIES
from mmtp.conformance.process.frames import encode_frame
from mmtp.conformance.runner import run_suite
from mmtp.spec import INPUTS, INTERMEDIATES, LOSS_DIAGNOSTICS, LOSS_TERMS, METRICS, OUTPUTS, SAMPLE_METRICS, Config

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "protocol.md").read_text()
WIRE = {"float": "F64", "int": "I64", "bool": "BOOL"}
REPLY = {"float": "the port's", "int": "I64", "bool": "BOOL"}


def section(title: str) -> str:
    start = DOC.index(title)
    end = DOC.find("\n#", start + len(title))
    return DOC[start:end if end >= 0 else len(DOC)]


def tables(text: str) -> list[list[list[str]]]:
    """Every markdown table in `text`: rows of cells (the header row first, the rule dropped)."""
    found, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
            if not all(set(c) <= set("-: ") for c in cells):
                current.append(cells)
        elif current:
            found.append(current)
            current = []
    return found


def names(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def axes(cell: str) -> tuple[str, ...]:
    inner = cell.strip("()").replace(" ", "")
    return tuple(inner.split(",")) if inner else ()


def code_block(language: str, start: str = "") -> str:
    for match in re.finditer(rf"```{language}\n(.*?)```", DOC, re.S):
        if match.group(1).startswith(start):
            return match.group(1)
    raise AssertionError(f"no ```{language} block starting {start!r}")


def test_the_forward_tables_are_the_contracts_inputs_and_outputs():
    inputs, outputs = tables(section("### `forward`"))[:2]
    assert {names(r[0])[0]: (axes(r[1]), r[2]) for r in inputs[1:]} == {
        name: (axes_, WIRE[kind]) for name, (axes_, kind) in INPUTS.items()}
    assert {names(r[0])[0]: axes(r[1]) for r in outputs[1:]} == {
        name: tuple(a.replace(" ", "") for a in axes_) for name, (axes_, _) in {**OUTPUTS, **INTERMEDIATES}.items()}


@pytest.mark.parametrize("title, contract", [("### `loss`", {**LOSS_TERMS, **LOSS_DIAGNOSTICS}),
                                             ("### `metrics`", {**SAMPLE_METRICS, **METRICS})])
def test_the_loss_and_metrics_tables_are_the_contracts(title, contract):
    (table,) = tables(section(title))
    documented = {name: (axes(row[1]), row[2]) for row in table[1:] for name in names(row[0])}
    assert documented == {name: (tuple(a for a in axes_), REPLY[kind]) for name, (axes_, kind) in contract.items()}


def test_the_capability_table_is_the_suites():
    table = tables(section("### `hello`"))[1]
    assert [names(r[0])[0] for r in table[1:]] == list(CAPABILITIES)


def test_the_configuration_fields_are_every_field_of_config():
    text = section("### `hello`")
    table = next(t for t in tables(text) if t[0][0] == "field")
    read = [names(r[0])[0] for r in table[1:]]
    paragraph = text[text.index("and fields a forward pass does not read"):]
    unread = names(paragraph.split("\n\n")[0])
    assert sorted(read + unread) == sorted(f.name for f in dataclasses.fields(Config))


def test_the_weights_table_is_the_contracts_rendered():
    """The canonical weights' table, as `mmtp.contract_tables` renders it from `parameter_shapes`
    (whose own test checks the symbolic shapes for several configurations)."""
    from mmtp.contract_tables import render

    block = DOC[DOC.index("<!-- generated: weights -->\n"):DOC.index("<!-- end generated -->")]
    assert block.split("\n", 1)[1] == render("weights")


def test_the_example_frame_is_the_bytes_the_client_writes():
    import numpy as np

    dump = code_block("text", "0000")
    data = bytes(int(h, 16) for line in dump.splitlines() for h in line[6:54].split())
    assert data == encode_frame({"reply": "forward", "id": "7", "status": "ok"},
                                {"scores": np.array([[0.5, -1.0]], dtype=np.float32)})


def test_the_skeleton_is_driven_by_the_suite(tmp_path):
    skeleton = tmp_path / "skeleton.py"
    skeleton.write_text(code_block("python", "# skeleton.py"))
    report = run_suite(f"exec:{sys.executable} {skeleton}", checks=["interface.outputs", "equivalence.outputs"],
                       timeout=60)
    assert [(r.name, r.status) for r in report.results] == [("interface.outputs", "passed"),
                                                            ("equivalence.outputs", "failed")], report.table()
    assert report.adapter_name == "zeros (skeleton)" and report.exit_code == 1

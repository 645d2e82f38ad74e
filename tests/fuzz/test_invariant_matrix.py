"""docs/robustness.md's matrix of invariant by entry point is the one the invariant tests draw
from (`invariant_matrix.render`), every test it or the rest of the page cites exists, and every
invariant test is in the matrix (or said here to test no entry point)."""

from __future__ import annotations

import re
from pathlib import Path

import invariant_matrix as matrix

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "robustness.md"
NO_ENTRY_POINT = {  # invariant tests of the harness or of a mechanism, not of an entry point
    "test_the_structural_check_sees_a_raw_write": "the source check of invariant 1 is not vacuous",
    "test_every_locked_output_is_found": "the walk finds the locked folders",
    "test_the_damage_reaches_every_part_of_every_format": "the damage strategies are not vacuous",
    "test_every_dataset_reader_is_covered": "READERS is the registry's readers",
    "test_a_deadline_restores_the_alarm_it_found": "mmtp.spec.bounds.deadline itself",
    "test_a_deadline_outside_the_main_thread_bounds_nothing_and_says_so": "mmtp.spec.bounds.deadline itself",
}


def _test_functions(path: Path) -> set[str]:
    """The test functions a test file defines at its top level."""
    return set(re.findall(r"^def (test_\w+)\(", path.read_text(), re.M))


def test_the_matrix_in_the_page_is_the_one_the_tests_draw_from():
    text = PAGE.read_text(encoding="utf-8")
    assert matrix.update_page(text) == text, "docs/robustness.md: run `python tests/fuzz/invariant_matrix.py`"


def test_every_cell_is_a_test_or_a_reason_and_every_column_has_tests():
    cells = matrix.cells()
    assert len(cells) == 7 * len(matrix.rows())
    for (row, invariant), cell in cells.items():
        if cell.startswith("— "):
            assert len(cell) > 4, (row, invariant)
            continue
        for name in re.split(r", (?![^(]*\))", cell):  # commas inside "(its inputs: a, b)" stay
            assert re.sub(r" \(.*\)$", "", name) in matrix.TESTS, (row, invariant, name)
    for invariant in range(1, 8):
        assert any(not cells[(row, invariant)].startswith("—") for row in matrix.rows()), invariant


def test_every_test_cited_exists():
    """Each `tests/FILE.py::name` of the page names a test function of that file; each `::name`
    (the page's short form, after its file) a test function of some file under tests/."""
    text = PAGE.read_text(encoding="utf-8")
    everywhere = set().union(*(_test_functions(p) for p in (ROOT / "tests").rglob("test_*.py")))
    full = re.findall(r"`(tests/[\w/]+\.py)::(\w+)", text)
    short = re.findall(r"(?<![\w.])::(\w+)", text)
    assert len(full) >= len(matrix.TESTS) and short
    for file, name in full:
        assert name in _test_functions(ROOT / file), f"{file}::{name} does not exist"
    for name in short:
        assert name in everywhere, f"::{name} is no test under tests/"
    for module, function in matrix.TESTS.values():
        assert callable(getattr(module, function)), function


def test_every_invariant_test_is_in_the_matrix():
    cited = {function for _, function in matrix.TESTS.values()}
    for path in sorted(Path(__file__).parent.glob("test_invariant_[0-9]_*.py")):
        missing = _test_functions(path) - cited - set(NO_ENTRY_POINT)
        assert not missing, f"{path.name}: add these to invariant_matrix.TESTS (or NO_ENTRY_POINT): {missing}"

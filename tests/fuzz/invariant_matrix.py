"""The matrix of invariant by entry point in docs/robustness.md, rendered from what the invariant
tests draw from, so that it cannot drift: a command, argument, format or reader added to the
harness (`entry_points`) appears in the matrix, covered where the tests' pools take it in, or
with the reason it is not (a new entry point with no reason here is shown as "not drawn").

    TESTS            every test the matrix cites: the name it has in the cells -> (file, function)
    rows()           the entry points: the commands walked from the parser, the file formats, the
                     dataset readers, an adapter's calls, a user's reader, arrays in memory
    cells()          {(row, invariant): cell}: the tests that draw the row, each from the pool the
                     test itself samples (its module's lists, read here), or the reason for none
    render()         the Markdown: the invariants, the matrix, the tests' names

docs/robustness.md holds the Markdown between `<!-- generated: invariant-matrix -->` and
`<!-- end generated -->`; `test_invariant_matrix.py` checks that it is `render()`.
`python tests/fuzz/invariant_matrix.py` rewrites that block.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
for _path in (str(_HERE), str(_HERE.parent)):  # tests/fuzz (the harness), tests/ (what it imports)
    if _path not in sys.path:
        sys.path.append(_path)

import test_fuzz_loaders as loaders  # noqa: E402
import test_invariant_1_writes as inv1  # noqa: E402
import test_invariant_2_locks as inv2  # noqa: E402
import test_invariant_3_reads as inv3  # noqa: E402
import test_invariant_4_values as inv4  # noqa: E402
import test_invariant_5_bounded as inv5  # noqa: E402
import test_invariant_6_verdicts as inv6  # noqa: E402
import test_invariant_7_messages as inv7  # noqa: E402
from entry_points import FORMATS, READERS, RECIPES, commands  # noqa: E402

from mmtp.conformance.adapter import CALLS  # noqa: E402
from mmtp.spec.flags import FACTORY, IMPLEMENTATION  # noqa: E402

ROOT = _HERE.parents[1]
INVARIANTS = (inv1, inv2, inv3, inv4, inv5, inv6, inv7)
LONG = "(long)"  # drawn in the long profile only: the command is too slow for the default run

TESTS: dict[str, tuple[object, str]] = {  # the name in the cells -> (module, test function)
    "writes": (inv1, "test_every_write_goes_through_spec_files"),
    "fails": (inv1, "test_a_failing_command_changes_nothing"),
    "killed": (inv1, "test_a_killed_command_leaves_complete_files_and_the_next_run_cleans_up"),
    "stale": (inv1, "test_a_stale_temporary_of_a_dead_writer_is_removed_by_the_next_run"),
    "one writer": (inv2, "test_one_writer_per_output"),
    "shards": (inv2, "test_shards_of_one_encode_share_their_folder"),
    "damaged": (inv3, "test_a_damaged_copy_is_refused_or_reads_back_unchanged"),
    "unindexed": (inv3, "test_a_cache_file_the_index_does_not_list_is_counted"),
    "index count": (inv3, "test_an_index_claiming_more_or_fewer_samples_is_a_named_error"),
    "duplicate member": (inv3, "test_a_weights_file_with_two_members_of_one_name_is_refused"),
    "declared": (inv4, "test_every_argument_declares_what_it_admits"),
    "range": (inv4, "test_numeric_flags_refuse_what_lies_outside_their_domain"),
    "bounds": (inv4, "test_numeric_flags_at_their_bounds_run"),
    "flag = field": (inv4, "test_flag_domains_agree_with_the_records_they_set"),
    "suffix": (inv4, "test_an_output_suffix_the_command_cannot_write_is_refused"),
    "suffixes": (inv4, "test_output_suffix_admitted_sets_are_what_the_writers_write"),
    "path kind": (inv4, "test_a_path_of_the_wrong_kind_is_refused"),
    "stored": (inv4, "test_stored_values_outside_their_domain_are_refused_where_they_enter"),
    "integers": (inv4, "test_integers_never_wrap"),
    "time and type": (inv4, "test_time_stamps_at_the_rate_and_one_type_per_track"),
    "limit": (inv5, "test_every_command_that_runs_user_code_has_a_limit"),
    "calls": (inv5, "test_the_suite_calls_an_adapter_only_through_CALLS"),
    "hang in conform": (inv5, "test_a_hanging_adapter_call_fails_its_check_and_the_run_goes_on"),
    "hang in vectors": (inv5, "test_a_hanging_adapter_call_fails_its_vectors_and_the_check_goes_on"),
    "hanging map": (inv5, "test_a_hanging_map_factory_fails_its_item_and_the_run_goes_on"),
    "hanging reader": (inv5, "test_a_hanging_reader_fails_its_item_and_the_run_goes_on"),
    "reader callables": (inv5, "test_every_callable_of_a_reader_is_bounded_or_said_not_to_be"),
    "verdict": (inv6, "test_conform_passes_only_when_something_was_checked"),
    "nothing checked": (inv6, "test_conform_on_the_command_line_with_nothing_checked_fails"),
    "vectors verdict": (inv6, "test_vectors_check_passes_only_when_something_was_checked"),
    "tolerances": (inv6, "test_a_manifest_with_bad_tolerances_is_refused_as_a_manifest"),
    "bench parts": (inv6, "test_bench_fails_on_a_part_that_errored"),
    "named": (inv7, "test_every_input_of_every_command_refuses_by_name"),
    "onnx model": (inv7, "test_an_onnx_model_named_by_the_environment_is_refused_by_name"),
    "loaders": (loaders, "test_loaders_on_mutated_copies_of_real_files"),
}


def C(name: str) -> tuple[str, str]:
    """The row of a command (its words: "scenes encode")."""
    return ("command", name)


def F(name: str) -> tuple[str, str]:
    """The row of a file format of `entry_points.FORMATS`."""
    return ("format", name)


ADAPTER, USER_READER, ARRAYS = ("adapter", "an adapter's calls"), ("user reader", "a user's reader"), \
    ("arrays", "arrays in memory")

# Tests that name their entry points in their own body (one command, one format), not by a pool.
NAMED_BY_THE_TEST = {
    "shards": [C("scenes encode")],  # encode_dataset's shards
    "unindexed": [F("cache folder")],
    "index count": [F("cache folder")],
    "duplicate member": [F("weights")],
    "flag = field": [C("train"), C("scenes encode")],  # SETTING_FLAGS, OPTION_FLAGS (and train's --dropout)
    "verdict": [C("conform"), ADAPTER],  # run_suite over adapters declaring any capabilities
    "nothing checked": [C("conform")],
    "vectors verdict": [C("vectors check"), ADAPTER],
    "tolerances": [C("vectors check"), F("vector set")],
    "bench parts": [C("bench")],
    "onnx model": [C("conform")],  # MMTP_ONNX_MODEL, read by --impl onnx
    "calls": [ADAPTER],
    "hang in conform": [ADAPTER],
    "hang in vectors": [ADAPTER],
    "reader callables": [USER_READER],
    "hanging reader": [USER_READER],
}
# test_invariant_4's stored-value entry points that are no command: the row of what each reads
STORED_ROW = {"load_cache_file": F("cache file"), "EncodedDataset": F("cache folder"),
              "ConsolidatedDataset": F("consolidated folder"), "consolidate": C("consolidate")}

# Why a cell is empty, where the rules of `_reason` do not say it: (row, invariant) -> reason
BUILT_IN_ADAPTERS = "built-in adapters only, bounded by the suite's default `--timeout`"
REASONS = {
    (C("bench"), 5): BUILT_IN_ADAPTERS,
    (C("demo"), 5): BUILT_IN_ADAPTERS,
    (C("demo"), 6): "reports `run_suite`'s verdict (the `mmtp conform` row); gates nothing",
    (C("conform"), 3): "its files are a person's (id lists); an ONNX graph (`--impl onnx`) is not drawn",
    (C("plot"), 2): "its folder is not locked: each figure is written whole (1)",
    (F("weights"), 4): "not drawn as a file (hostile weights in memory: "
                       "`tests/fuzz/test_fuzz_model.py::test_loading_hostile_canonical_weights`)",
    (F("checkpoint"), 4): "not drawn (its damage: 3)",
    (F("vector set"), 4): "its tolerances: 6",
    (F("metrics log"), 4): "a log for people: its lines are checked, its values shown, not used",
    (ADAPTER, 4): "its outputs are what the conformance suite checks",
    (F("config"), 4): "not drawn as a file (its fields' rules: "
                      "`tests/test_spec_domains.py::test_each_config_field_is_checked_against_its_rule`)",
    (F("settings"), 4): "not drawn as a file (a flag and the field it sets agree: `flag = field`)",
    (F("id list"), 4): "holds names, no numbers",
    (F("scene"), 4): "the readers' rows",
    (F("argoverse2"), 4): "the readers' rows",
}


def rows() -> list[tuple[str, str]]:
    """(kind, name) of every entry point, in the matrix's order."""
    found = [C(c.name) for c in commands()]
    found += [F(name) for name in FORMATS]
    found += [("reader", kind) for kind in READERS]
    return found + [ADAPTER, USER_READER, ARRAYS]


def _slow(cmd) -> bool:
    return RECIPES[cmd.name].slow


def cells() -> dict[tuple[tuple[str, str], int], str]:
    """{(row, invariant): cell}, every cell of the matrix filled: test names, or a reason."""
    drawn: dict[tuple[tuple[str, str], int], list[str]] = {}

    def add(row: tuple[str, str], invariant: int, test: str, long_only: bool = False) -> None:
        names = drawn.setdefault((row, invariant), [])
        entry = f"{test} {LONG}" if long_only else test
        if entry not in names:
            names.append(entry)

    fast = {c.name for c in inv1.FAST_WRITING}
    for cmd in inv1.WRITING:
        for test in ("writes", "fails", "killed"):
            add(C(cmd.name), 1, test, long_only=test != "writes" and cmd.name not in fast)
    for mark in getattr(getattr(inv1, TESTS["stale"][1]), "pytestmark", []):
        if mark.name == "parametrize":
            for name in mark.args[1]:
                add(C(name), 1, "stale")
    for cmd, _ in inv2.LOCKED:  # a slow command meets only a live holder by default
        add(C(cmd.name), 2, "one writer (a dead holder: long)" if _slow(cmd) else "one writer")
    for name in inv3.WRITTEN:
        add(F(name), 3, "damaged")
    for cmd in commands():
        add(C(cmd.name), 4, "declared")
    for cmd, _ in inv4.NUMERIC:
        add(C(cmd.name), 4, "range")
        add(C(cmd.name), 4, "bounds", long_only=_slow(cmd))
    for cmd, _ in inv4.OUTPUT_FILES:
        add(C(cmd.name), 4, "suffix")
        add(C(cmd.name), 4, "suffixes")
    for cmd, _ in inv4.INPUTS:
        add(C(cmd.name), 4, "path kind")
    for entry in inv4.STORED_ENTRY_POINTS + inv4.LONG_STORED_ENTRY_POINTS:
        row = C(entry[len("mmtp "):]) if entry.startswith("mmtp ") else STORED_ROW[entry]  # KeyError: add its row
        add(row, 4, "stored", long_only=entry in inv4.LONG_STORED_ENTRY_POINTS)
    if inv4.INTEGER_ENTRY_POINTS:
        add(ARRAYS, 4, "integers")
    for kind in READERS:  # both tests sample `sorted(READERS)` / `list(READERS)`
        add(("reader", kind), 4, "time and type")
        add(("reader", kind), 7, "loaders")
    for cmd in inv5._user_code_commands():
        add(C(cmd.name), 5, "limit")
        if any(a.kind is IMPLEMENTATION for a in cmd.arguments):
            add(C(cmd.name), 5, "hang in conform" if cmd.name == "conform" else "hang in vectors")
        if any(a.kind is FACTORY for a in cmd.arguments):  # _scenes_command's pool, in both tests
            add(C(cmd.name), 5, "hanging map")
            add(C(cmd.name), 5, "hanging reader")
    for cmd, argument in inv7.INPUTS:
        add(C(cmd.name), 7, "named", long_only=_slow(cmd))
        for fmt in argument.kind.formats:
            if fmt in FORMATS:  # drawn as a damaged copy of its own format
                add(F(fmt), 7, "named", long_only=_slow(cmd))
                if FORMATS[fmt].written:
                    add(C(cmd.name), 3, f"damaged: {fmt}")
    for test, entries in NAMED_BY_THE_TEST.items():
        for row in entries:
            add(row, INVARIANTS.index(TESTS[test][0]) + 1, test)
    for key, names in drawn.items():  # "x (long)" where another pool draws it by default: "x"
        drawn[key] = [n for n in names if not (n.endswith(LONG) and n[:-len(LONG) - 1] in names)]

    unknown = {row for row, _ in drawn} - set(rows())
    if unknown:
        raise ValueError(f"the tests draw entry points the matrix has no row for: {sorted(unknown)}")
    return {(row, invariant): _cell(drawn[(row, invariant)]) if (row, invariant) in drawn
            else "— " + _reason(row, invariant)
            for row in rows() for invariant in range(1, 8)}


def _cell(names: list[str]) -> str:
    """Test names; a command's "damaged: weights", "damaged: checkpoint" (its inputs) merged."""
    own = [n for n in names if not n.startswith("damaged: ")]
    inputs = [n[len("damaged: "):] for n in names if n.startswith("damaged: ")]
    if inputs:
        own.append(f"damaged (its inputs: {', '.join(inputs)})")
    return ", ".join(own)


def _reason(row: tuple[str, str], invariant: int) -> str:
    if (row, invariant) in REASONS:
        return REASONS[(row, invariant)]
    kind, name = row
    command = next((c for c in commands() if c.name == name), None) if kind == "command" else None
    if kind == "format":
        return {1: "a file (its writers: the commands' rows)", 2: "a file (its writers: the commands' rows)",
                3: f"not read back as written: {FORMATS[name].doc}", 5: "no user code runs",
                6: "gives no pass or fail verdict"}.get(invariant, "not drawn")
    if invariant in (1, 2):
        if command is None:
            return "writes no file"
        return "writes nothing" if not command.outputs else "fills or builds no folder; its files are written whole (1)"
    if invariant == 3:
        if kind == "reader":
            return "reads data the project did not write: 4, 7"
        if command is not None and any(c is command for c, _ in inv4.INPUTS):
            return "reads no file the project wrote"
        return "reads no file"
    if invariant == 5:
        return "no user code runs"
    if invariant == 6:
        return "gives no pass or fail verdict"
    if invariant == 7:
        return "reads no file" if kind in ("command", "adapter", "arrays") else "not drawn"
    return "not drawn"


def _statement(module) -> str:
    """`Invariant N: what it says.` from the first line of the test module's docstring."""
    first = module.__doc__.strip().splitlines()[0]
    return re.sub(r"^Invariant \d+: ", "", first).rstrip(".")


def _file(module) -> str:
    return Path(module.__file__).resolve().relative_to(ROOT).as_posix()


def _label(row: tuple[str, str]) -> str:
    kind, name = row
    if kind == "command":
        return f"`mmtp {name}`"
    if kind == "format":
        return f"{name} (format)"
    if kind == "reader":
        return f"reader `{name}`"
    if row == ADAPTER:
        return name + " (" + ", ".join(f"`{c}`" for c in CALLS) + ")"
    if row == ARRAYS:
        return name + " (" + ", ".join(f"`{e}`" for e in inv4.INTEGER_ENTRY_POINTS) + ")"
    return name


def render() -> str:
    table = cells()
    lines = [f"{i}. {_statement(m)} (`{_file(m)}`)" for i, m in enumerate(INVARIANTS, 1)]
    lines += ["", "| entry point | " + " | ".join(str(i) for i in range(1, 8)) + " |", "|---" * 8 + "|"]
    for row in rows():
        lines.append(f"| {_label(row)} | " + " | ".join(table[(row, i)] for i in range(1, 8)) + " |")
    lines += ["", f"{LONG}: drawn only with `MMTP_FUZZ=long` (the command is too slow for the default run). "
              "The tests, by their names in the cells:", "", "| in the matrix | test |", "|---|---|"]
    for name, (module, function) in TESTS.items():
        lines.append(f"| {name} | `{_file(module)}::{function}` |")
    return "\n".join(lines) + "\n"


GENERATED = re.compile(r"(<!-- generated: invariant-matrix -->\n)(.*?)(<!-- end generated -->)", re.S)


def update_page(text: str) -> str:
    if not GENERATED.search(text):
        raise ValueError("no <!-- generated: invariant-matrix --> block")
    return GENERATED.sub(lambda m: m.group(1) + render() + m.group(3), text)


if __name__ == "__main__":
    page = ROOT / "docs" / "robustness.md"
    page.write_text(update_page(page.read_text(encoding="utf-8")), encoding="utf-8")
    print(f"rewrote the invariant matrix of {page.relative_to(ROOT)}")

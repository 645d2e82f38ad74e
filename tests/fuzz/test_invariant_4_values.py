"""Invariant 4: values are checked where they enter.

Every number that comes from a file or an argument is checked for its domain at the boundary
where it enters, not when it breaks something later:

    test_every_argument_declares_what_it_admits      every argument of every command has a kind
                                                     (`mmtp.spec.flags`) or choices
    test_numeric_flags_refuse_what_lies_outside_their_domain   every integer and real flag: a
                                                     value outside its range (0 and -5 batch
                                                     sizes, NaN, 10^20, "1e3", text) is a usage
                                                     error naming the flag; one inside parses
    test_numeric_flags_at_their_bounds_run           every such flag at the ends of its range: the
                                                     command runs, or refuses by name
    test_flag_domains_agree_with_the_records_they_set  a flag and the field it sets admit the same
    test_an_output_suffix_the_command_cannot_write_is_refused   every output file argument
    test_a_path_of_the_wrong_kind_is_refused         every input argument: a folder for a file, a
                                                     file for a folder, a missing or dangling path
    test_stored_values_outside_their_domain_are_refused_where_they_enter   caches and
                                                     consolidated folders with a NaN, an inf, an
                                                     attribute or an index out of range, read by
                                                     every reader and every command reading them
    test_integers_never_wrap                         every entry point casting integer arrays
    test_time_stamps_at_the_rate_and_one_type_per_track   every dataset reader
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from conftest import LONG, check_command_outcome, examples, probe, record
from entry_points import CONFIG, READERS, RECIPES, commands, invocation
from hypothesis import assume, given
from hypothesis import strategies as st

from mmtp.cli import build_parser, main
from mmtp.spec.flags import INT64_MAX, InputFile, InputFolder, InputPath, Integer, Kind, OutputFile, Real, kind_of

# ---- arguments ---------------------------------------------------------------------------------------------

NUMERIC = [(c, a) for c in commands() for a in c.of_kind(Integer, Real) if a.flag]
OUTPUT_FILES = [(c, a) for c in commands() for a in c.of_kind(OutputFile)]
INPUTS = [(c, a) for c in commands() for a in c.of_kind(InputFile, InputFolder, InputPath)]


def test_every_argument_declares_what_it_admits():
    undeclared = [f"mmtp {c.name} {a.name}" for c in commands() for a in c.arguments
                  if a.action.nargs != 0 and not isinstance(a.action, argparse._HelpAction) and kind_of(a.action) is None]
    assert undeclared == [], "arguments without a kind (mmtp.spec.flags) or choices"
    assert len(NUMERIC) > 30 and len(OUTPUT_FILES) >= 8 and len(INPUTS) >= 15  # the walk finds them


def _parse(argv: list[str], capsys) -> tuple[argparse.Namespace | None, str]:
    capsys.readouterr()
    try:
        return build_parser().parse_args(argv), ""
    except SystemExit as exc:
        assert exc.code == 2, (argv, exc.code)
        return None, capsys.readouterr().err


@st.composite
def number_text(draw, kind) -> tuple[str, bool]:
    """A value for a numeric flag, and whether its kind admits it: the ends of its range and just
    beyond them, zero and negatives, huge values, NaN and infinities, other notations, text."""
    low, high = kind.low, kind.high
    candidates = ["0", "-5", "-1", "1", "abc", "", "nan", "inf", "-inf", "1e3", "1.5", "99999999999999999999",
                  " 3", "0x10", "True", "1_000"]
    for bound in (low, high):
        if bound is not None and bound != INT64_MAX:
            candidates += [str(bound), str(bound + 1), str(bound - 1)] if isinstance(kind, Integer) else \
                [repr(float(bound)), repr(float(bound) + 1e-9), repr(float(bound) - 1e-9)]
    text = draw(st.sampled_from(candidates) | (st.integers(-10**6, 10**6).map(str) if isinstance(kind, Integer)
                                              else st.floats(-1e6, 1e6).map(repr)))
    try:
        value = int(text.strip(), 10) if isinstance(kind, Integer) else float(text.strip())
    except ValueError:
        return text, False
    return text, kind.admits(value)


@examples(short=60, long=6000)
@given(data=st.data())
def test_numeric_flags_refuse_what_lies_outside_their_domain(samples, tmp_path_factory, capsys, data):
    cmd, argument = data.draw(st.sampled_from(NUMERIC), label="flag")
    text, admitted = data.draw(number_text(argument.kind), label="value")
    base = invocation(cmd, samples, tmp_path_factory.mktemp("parse"))
    argv = [a for a in base if a != argument.flag]  # the recipe's value of this flag, if any, is replaced
    if argument.flag in base:
        i = base.index(argument.flag)
        argv = base[:i] + base[i + 2:]
    args, err = _parse(argv + [f"{argument.flag}={text}"], capsys)
    record(f"mmtp {cmd.name} {argument.flag}", "admitted" if admitted else "refused")
    if admitted:
        assert args is not None, (cmd.name, argument.flag, text, err)
        value = getattr(args, argument.action.dest)
        value = value[-1] if isinstance(value, list) else value
        assert value == (int(text, 10) if isinstance(argument.kind, Integer) else float(text))
    else:
        assert args is None, (cmd.name, argument.flag, text, "admitted a value outside", argument.kind.describe())
        assert f"argument {argument.flag}" in err and "expected" in err, err


@examples(short=4, long=400)
@given(data=st.data())
def test_numeric_flags_at_their_bounds_run(samples, scratch, capsys, data):
    """A flag's range is the range the command works in: at its ends the command runs (or refuses
    by name, for a reason of its own), never a traceback, "range() arg 3" or an empty table."""
    pool = [(c, a) for c, a in NUMERIC if LONG or not RECIPES[c.name].slow]
    cmd, argument = data.draw(st.sampled_from(pool), label="flag")
    kind = argument.kind
    ends = [kind.low] if kind.low is not None else []
    if kind.high is not None and kind.high <= 10**4 and isinstance(kind, Integer):
        ends.append(kind.high)
    assume(ends)
    bound = data.draw(st.sampled_from(ends), label="bound")
    if isinstance(kind, Real) and kind.open_low and bound == kind.low:
        bound = math.nextafter(bound, math.inf)
    assume(not (argument.flag in ("--workers", "--threads", "--blas-threads") and bound > 4))  # not 4096 processes
    out = scratch()
    argv = invocation(cmd, samples, out, overrides={argument.flag: str(bound)})
    if argument.flag in RECIPES[cmd.name].extra:
        i = argv.index(argument.flag, len(argv) - len(RECIPES[cmd.name].extra))
        argv[i + 1] = str(bound)
    capsys.readouterr()
    status = main(argv)
    check_command_outcome(argv, status, capsys.readouterr().err, f"mmtp {cmd.name} {argument.flag}={bound}")


def _field_agrees(kind: Kind, make, where: str, values) -> None:
    for value in values:
        try:
            make(value)
            accepted = True
        except ValueError as exc:
            assert where in str(exc), exc
            accepted = False
        assert accepted == kind.admits(value), (where, value, accepted, kind.describe())


def test_flag_domains_agree_with_the_records_they_set():
    """A flag that sets a record's field admits exactly what the field admits (below the flag's
    resource bound: at most 4096 processes, 2**32 - 1 for a seed), so that a value the flag lets
    through is never refused later, and a value the record admits is never refused by the flag."""
    from mmtp.scenes.cli import OPTION_FLAGS
    from mmtp.scenes.encoding import EncodingOptions
    from mmtp.spec import Config
    from mmtp.torch_impl.training.settings import TrainSettings
    from mmtp.training_cli import SETTING_FLAGS

    checked = 0
    for flag, (field, kind, _) in SETTING_FLAGS.items():
        if isinstance(kind, (Integer, Real)):
            _field_agrees(kind, lambda v, f=field: TrainSettings(**{f: v}), f"TrainSettings.{field}",
                          _agreement_values(kind))
            checked += 1
    for field, flag in OPTION_FLAGS.items():
        kind = kind_of(next(a for a in build_parser()._subparsers._group_actions[0].choices["scenes"]
                            ._subparsers._group_actions[0].choices["encode"]._actions if flag in a.option_strings))
        if isinstance(kind, (Integer, Real)):
            _field_agrees(kind, lambda v, f=field: EncodingOptions(**{f: v}), f"EncodingOptions.{field}",
                          _agreement_values(kind))
            checked += 1
    dropout = next(a.kind for c in commands() if c.name == "train" for a in c.arguments if a.flag == "--dropout")
    _field_agrees(dropout, lambda v: Config(dropout=v), "Config.dropout", _agreement_values(dropout))
    assert checked >= 12


def _agreement_values(kind) -> list:
    values = [0, 1, 2, -1, -5, 10**6, 0.0, 0.5, 1.0, -0.5, 1e-12, float("nan"), float("inf"), True, "1"]
    if kind.low is not None:
        values += [kind.low, kind.low + 1, kind.low - 1]
    high = getattr(kind, "high", None)
    return [v for v in values if not (high is not None and isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > high)]


def test_output_suffix_admitted_sets_are_what_the_writers_write():
    """Each output argument's suffixes are ones its command writes (the run of test_invariant_1
    writes the first; here every one of them parses)."""
    for cmd, argument in OUTPUT_FILES:
        for suffix in argument.kind.suffixes:
            assert argument.kind(f"/tmp/x{suffix}") and argument.kind(f"/tmp/x{suffix.upper()}")


@examples(short=40, long=3000)
@given(data=st.data())
def test_an_output_suffix_the_command_cannot_write_is_refused(samples, tmp_path_factory, capsys, data):
    cmd, argument = data.draw(st.sampled_from(OUTPUT_FILES), label="output")
    suffix = data.draw(st.sampled_from(argument.kind.suffixes + (".txt", ".csv", ".npy", ".json", ".png", ".pt",
                                                                 ".parquet", ".jsonl", ".npz", ".onnx", "", ".")),
                       label="suffix")
    out = tmp_path_factory.mktemp("suffix")
    target = out / f"result{suffix}"
    argv = invocation(cmd, samples, out, overrides={argument.name: str(target)}) if argument.flag else None
    if argv is None:  # a positional: replace the value the invocation gave it
        argv = invocation(cmd, samples, out)
        argv = [str(target) if a.startswith(str(out / "out-")) else a for a in argv]
    args, err = _parse(argv, capsys)
    admitted = suffix.lower() in argument.kind.suffixes
    record(f"mmtp {cmd.name} {argument.name}", "admitted" if admitted else "refused")
    if admitted:
        assert args is not None, (argv, err)
    else:
        shown = argument.flag or argument.action.metavar or argument.action.dest  # how argparse names it
        assert args is None and f"argument {shown}" in err, err
        assert not target.exists()


@examples(short=40, long=3000)
@given(data=st.data())
def test_a_path_of_the_wrong_kind_is_refused(samples, tmp_path_factory, capsys, data):
    cmd, argument = data.draw(st.sampled_from(INPUTS), label="input")
    out = tmp_path_factory.mktemp("kinds")
    (out / "a-folder").mkdir()
    (out / "a-file.json").write_text("{}")
    (out / "dangling").symlink_to(out / "nowhere")
    wrong = {"missing": out / "missing", "dangling link": out / "dangling"}
    if isinstance(argument.kind, InputFile):
        wrong["folder"] = out / "a-folder"
    if isinstance(argument.kind, InputFolder):
        wrong["file"] = out / "a-file.json"
    what = data.draw(st.sampled_from(sorted(wrong)), label="wrong kind")
    path = str(wrong[what])
    argv = invocation(cmd, samples, out, overrides={argument.name: path}) if argument.flag else None
    if argv is None:
        argv = invocation(cmd, samples, out)
        index = [i for i, a in enumerate(cmd.arguments) if a.flag is None and a.kind is not None].index(
            next(i for i, a in enumerate([x for x in cmd.arguments if x.flag is None and x.kind is not None])
                 if a is argument))
        argv[len(cmd.words) + index] = path
    args, err = _parse(argv, capsys)
    record(f"mmtp {cmd.name} {argument.name}", f"refused ({what})" if args is None else f"parsed ({what})")
    if what == "dangling link" and isinstance(argument.kind, InputPath):
        return  # a path of any kind may be a link the command resolves (it then says what is missing)
    assert args is None, (argv, what, "a path of the wrong kind was admitted")
    assert "argument" in err and path in err, err


# ---- stored values ----------------------------------------------------------------------------------------

POISONS = {
    "NaN in a present agent": ("agents", "present agent", np.nan),
    "inf in a present lane": ("lanes", "present lane", np.inf),
    "NaN in the future": ("future", "any", np.nan),
    "attribute 7 of a present lane": ("lane_attributes", "present lane", 7),
    "attribute -3 of a present lane": ("lane_attributes", "present lane", -3),
    "NaN origin": ("origin", "any", np.nan),
    "negative current step": ("current_step", "any", -4),
    "target slot absent": ("agents_mask", "target", False),
    "NaN in a padded agent slot": ("agents", "padded agent", np.nan),
    "attribute 99 of a padded lane": ("lane_attributes", "padded lane", 99),
}
HARMLESS = ("NaN in a padded agent slot", "attribute 99 of a padded lane")  # padded slots may hold anything


def _poison(arrays: dict, key: str, where: str, value, rng) -> bool:
    a = arrays[key].copy()
    masks = {"present agent": arrays["agents_mask"], "present lane": arrays["lanes_mask"],
             "padded agent": ~arrays["agents_mask"], "padded lane": ~arrays["lanes_mask"]}
    if where in masks:
        slots = np.argwhere(masks[where])
        if not len(slots):
            return False
        s, slot = slots[rng.integers(len(slots))]
        a[s, slot] = value
    elif where == "target":
        a[rng.integers(len(a)), 0] = value
    else:
        a.flat[rng.integers(a.size)] = value
    arrays[key] = a
    return True


def _poisoned_cache_folder(samples, folder: Path, poison: str, seed: int) -> Path:
    from mmtp.spec import read_npz

    root = samples.copy("cache folder", folder)
    victim = sorted(root.glob("*.npz"))[seed % len(list(root.glob("*.npz")))]
    arrays = read_npz(victim)
    key, where, value = POISONS[poison]
    assume(_poison(arrays, key, where, value, np.random.default_rng(seed)))  # a slot of that kind exists
    with open(victim, "wb") as f:  # as a bug, a disk or another program would leave it
        np.savez(f, **arrays)
    return root


STORED_ENTRY_POINTS = ["load_cache_file", "EncodedDataset", "consolidate", "ConsolidatedDataset", "mmtp evaluate",
                       "mmtp predict"]
LONG_STORED_ENTRY_POINTS = ["mmtp train"]  # too slow for the default run


@examples(short=12, long=1500)
@given(data=st.data())
def test_stored_values_outside_their_domain_are_refused_where_they_enter(samples, scratch, capsys, data):
    from mmtp.scenes.cache import load_cache_file
    from mmtp.scenes.consolidated import consolidate
    from mmtp.scenes.dataset import EncodedDataset

    poison = data.draw(st.sampled_from(sorted(POISONS)), label="poison")
    seed = data.draw(st.integers(0, 100), label="where")
    entry = data.draw(st.sampled_from(STORED_ENTRY_POINTS + (LONG_STORED_ENTRY_POINTS if LONG else [])),
                      label="entry point")
    folder = scratch()
    root = _poisoned_cache_folder(samples, folder, poison, seed)
    harmless = poison in HARMLESS
    names = [str(root), repr(str(root))] + [p.name for p in root.glob("*.npz")]
    err = ""  # what a command printed on its standard error
    if entry == "load_cache_file":
        results = [probe(entry, lambda p=p: load_cache_file(p), names) for p in sorted(root.glob("*.npz"))]
        ok = all(r[0] for r in results)
    elif entry == "EncodedDataset":
        ok, _ = probe(entry, lambda: [item for item in EncodedDataset(root)], names)
    elif entry == "consolidate":
        ok, _ = probe(entry, lambda: consolidate([root], folder / "c"), names)
    elif entry == "ConsolidatedDataset":  # the poison planted after consolidation, its digests renewed
        ok = _poisoned_consolidated(samples, folder, poison, seed, names)
    else:
        out = folder / "out"
        out.mkdir()
        cmd = next(c for c in commands() if c.name == entry.split()[1])
        overrides = {"data": str(root)} if entry != "mmtp train" else {"--train": str(root)}
        argv = invocation(cmd, samples, out, overrides=overrides)
        argv = [str(root) if "cache_folder" in a else a for a in argv]
        if entry == "mmtp train":  # the recipe's synthetic data replaced by the poisoned folder
            i = argv.index("--synthetic")
            del argv[i:i + 2]
        capsys.readouterr()
        status = main(argv)
        err = capsys.readouterr().err
        check_command_outcome(argv, status, err, entry)
        ok = status == 0
        if ok and entry == "mmtp predict":
            text = Path(next(a for a in argv if a.endswith((".parquet", ".jsonl")))).read_bytes()
            assert b"NaN" not in text and b"nan" not in text
    record(entry, "read" if ok else "refused", poison)
    assert ok == harmless, (entry, poison, "refused" if not ok else "read a value outside its domain", err[-600:])


def _poisoned_consolidated(samples, folder: Path, poison: str, seed: int, names) -> bool:
    import json

    from mmtp.scenes.consolidated import LAYOUT_DIGEST, ConsolidatedDataset
    from mmtp.spec.files import sha256_of, with_digest

    root = samples.copy("consolidated folder", folder)
    key, where, value = POISONS[poison]
    arrays = {k: np.load(root / f"{k}.npy") for k in ("agents_mask", "lanes_mask", key)}
    if not _poison(arrays, key, where, value, np.random.default_rng(seed)):
        return poison in HARMLESS
    np.save(root / f"{key}.npy", arrays[key])
    layout = json.loads((root / "layout.json").read_text())
    layout["digests"][f"{key}.npy"] = {"sha256": sha256_of(root / f"{key}.npy"),
                                       "bytes": (root / f"{key}.npy").stat().st_size}
    (root / "layout.json").write_text(json.dumps(with_digest(layout, LAYOUT_DIGEST)))
    ok, _ = probe("ConsolidatedDataset", lambda: [item for item in ConsolidatedDataset(root)], names + [str(root)])
    return ok


# ---- integers --------------------------------------------------------------------------------------------

INTEGER_ENTRY_POINTS = ["validate_batch", "batch_to_tensors", "batch_to_tensors(config)", "collate", "save_samples"]
INT_DTYPES = ("int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64")


@st.composite
def integer_value(draw, dtype: str) -> int:
    info = np.iinfo(dtype)
    return draw(st.sampled_from([info.min, info.max, -1, 0, 1, 2, 3, info.max - 1, 2**63 - 1, 2**64 - 1, -2**63,
                                 127, 128, -128, -129, 255, 256])
                .filter(lambda v: info.min <= v <= info.max) | st.integers(info.min, info.max))


@examples(short=40, long=6000)
@given(data=st.data())
def test_integers_never_wrap(data):
    """Every entry point that casts an integer array: the value read is the value given, or the
    array is refused naming it; a lane attribute of 2**64 - 1 is never -1 ("unknown")."""
    import torch

    from mmtp.scenes.dataset import SampleDataset, collate
    from mmtp.scenes.synthetic import synthetic_samples
    from mmtp.spec import validate_batch
    from mmtp.torch_impl.batch import batch_to_tensors

    entry = data.draw(st.sampled_from(INTEGER_ENTRY_POINTS), label="entry point")
    dtype = data.draw(st.sampled_from(INT_DTYPES), label="dtype")
    value = data.draw(integer_value(dtype), label="value")
    padded = data.draw(st.booleans(), label="in a padded lane")
    samples = synthetic_samples(CONFIG, 2, seed=3)
    from mmtp.scenes.encoding import stack_samples

    batch = stack_samples(samples)
    lanes_mask = batch["lanes_mask"]
    slots = np.argwhere(~lanes_mask if padded else lanes_mask)
    assume(len(slots))
    s, slot = slots[0]
    attributes = batch["lane_attributes"].astype(dtype) if dtype.startswith("int") else \
        np.where(batch["lane_attributes"] < 0, 0, batch["lane_attributes"]).astype(dtype)
    attributes[s, slot, 0] = value
    batch = {**batch, "lane_attributes": attributes}
    in_domain = -1 <= value < CONFIG.lane_attribute_classes[0]
    fits_int64 = -2**63 <= value <= 2**63 - 1
    names = ["lane_attributes"]
    if entry == "validate_batch":
        ok, clean = probe(entry, lambda: validate_batch(batch, CONFIG), names)
        if ok:
            assert int(clean["lane_attributes"][s, slot, 0]) == (-1 if padded else value)
        assert ok == (padded or in_domain)
    elif entry == "batch_to_tensors":
        inputs = {k: batch[k] for k in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask")}
        ok, out = probe(entry, lambda: batch_to_tensors(inputs), names)
        if ok:
            assert int(out["lane_attributes"][s, slot, 0]) == value
        assert ok == fits_int64
    elif entry == "batch_to_tensors(config)":
        ok, out = probe(entry, lambda: batch_to_tensors(batch, torch.float64, config=CONFIG), names)
        if ok:
            assert int(out["lane_attributes"][s, slot, 0]) == (-1 if padded else value)
        assert ok == (padded or in_domain)
    elif entry == "collate":
        items = list(SampleDataset(samples))
        items[s] = {**items[s], "lane_attributes": attributes[s]}
        ok, out = probe(entry, lambda: collate(items), names)
        if ok:
            assert int(out["lane_attributes"][s, slot, 0]) == value
        assert ok == fits_int64
    else:
        import dataclasses
        import tempfile

        from mmtp.scenes.cache import load_samples, save_samples

        changed = [dataclasses.replace(x, lane_attributes=attributes[i]) for i, x in enumerate(samples)]
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "c.npz"
            ok, _ = probe(entry, lambda: save_samples(path, changed, CONFIG), names)
            if ok:
                assert int(load_samples(path)[s].lane_attributes[slot, 0]) == (value if not padded else
                                                                               int(load_samples(path)[s].lane_attributes[slot, 0]))
        assert ok == (padded and -128 <= value <= 127 or in_domain)


# ---- dataset readers ---------------------------------------------------------------------------------------

def test_every_dataset_reader_is_covered():
    from mmtp.scenes.sources import KINDS

    assert set(READERS) == set(KINDS) - {"synthetic"}, "a reader of the registry without its entry in READERS"


def _table_io(path: Path):
    import pyarrow.csv as pacsv
    import pyarrow.feather as feather
    import pyarrow.parquet as pq

    if path.suffix == ".parquet":
        return pq.read_table(path), lambda t: pq.write_table(t, path)
    if path.suffix == ".feather":
        return feather.read_table(path), lambda t: feather.write_feather(t, path)
    return pacsv.read_csv(path), lambda t: pacsv.write_csv(t, path)


@examples(short=12, long=3000)
@given(data=st.data())
def test_time_stamps_at_the_rate_and_one_type_per_track(scratch, data):
    import pyarrow as pa

    from mmtp.scenes.sources import discover, load_item
    from mmtp.scenes.synthetic import generate_scene

    kind = data.draw(st.sampled_from(sorted(READERS)), label="reader")
    reader = READERS[kind]
    change = data.draw(st.sampled_from(["time unit", "type of part of a track", "nothing"]), label="change")
    scene = generate_scene(data.draw(st.integers(0, 50), label="scene"), 30, 10)
    item = reader.write(scene, scratch())
    if change == "time unit":
        factor = data.draw(st.sampled_from([1000, 10, 2, 1e6] + ([1e-3, 1e-6] if reader.integer_time and kind ==
                                                                 "sensor_log" else [0.001, 0.1] if not
                                                                 reader.integer_time else [])), label="factor")
        for path in reader.table(item):
            table, write = _table_io(path)
            if reader.time not in table.column_names:
                continue
            t = table.column(reader.time).to_numpy()
            first = t.min()
            scaled = first + (t - first) * factor
            column = pa.array(np.rint(scaled).astype(np.int64) if reader.integer_time else scaled)
            write(table.set_column(table.column_names.index(reader.time), reader.time, column))
    elif change == "type of part of a track":
        path = reader.table(item)[0]
        table, write = _table_io(path)
        ids = table.column("track_uuid" if kind == "sensor_log" else "track_id" if kind == "argoverse2" else
                           "TRACK_ID").to_numpy().astype(str)
        types = table.column(reader.type).to_numpy().astype(str).copy()
        tracks, counts = np.unique(ids, return_counts=True)
        track = data.draw(st.sampled_from(sorted(tracks[counts >= 2].tolist())), label="track")
        rows = np.flatnonzero(ids == track)
        cut = data.draw(st.integers(1, len(rows) - 1), label="rows changed")
        new = next(t for t in reader.types if t != types[rows[0]])
        types[rows[cut:]] = new
        write(table.set_column(table.column_names.index(reader.type), reader.type, pa.array(types)))
    item_of = next(discover(item))
    names = [str(item), str(path) if change != "nothing" else str(item), reader.time, reader.type]
    ok, result = probe(f"load_item {kind} ({change})", lambda: load_item(item_of, allow_empty_map=True), names)
    if change == "nothing" or (change == "time unit" and factor == 1):
        assert ok, result
        assert result.tracks.num_steps == scene.tracks.num_steps
    else:
        assert not ok, (kind, change, "loaded: the change went unseen")
        assert (reader.time if change == "time unit" else reader.type) in str(result), result

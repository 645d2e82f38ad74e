"""Fuzzing the three scene loaders on mutated copies of real files.

The pristine files are the shared Argoverse 2 samples when MMTP_ARGOVERSE2_DIR names them (a
scenario and a sensor log, copied into a temporary folder; the shared folder is never written),
else files written from synthetic scenes (`scenes.writers`), and always a synthetic Argoverse 1
CSV (no real one is shared). Each example damages one file of one item in one way: bytes
(flips, truncation, zeroed ranges), Arrow columns (another type, NaN, inf, 1e308, 2^62,
negative, nulls, duplicated or dropped rows, a dropped column), JSON nodes (any node of the map
replaced by a hostile value or a deep nesting) or CSV cells. The outcome must be a ValueError
(FileNotFoundError for a missing file) naming the item's path, or a Scene from which samples
encode and validate; a crash, a hang or any other exception fails.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
from conftest import examples, probe
from entry_points import READERS
from hypothesis import given
from hypothesis import strategies as st

from mmtp.scenes.encoding import EncodingOptions, SceneEncoder, stack_samples
from mmtp.scenes.sources import discover, load_item
from mmtp.scenes.synthetic import generate_scene
from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario, write_sensor_log
from mmtp.spec import small_config, validate_batch

CONFIG = small_config()
DATA = os.environ.get("MMTP_ARGOVERSE2_DIR")
HOSTILE_JSON = [None, True, False, "false", "1.5", "", -1, 0, 2**70, 1e308, float("inf"), float("nan"), [], {},
                [[]], {"x": True, "y": 0}, "x" * 1000]


@functools.lru_cache(maxsize=None)
def pristine(base: str) -> dict[str, Path]:
    """{kind: an item folder or file} under `base`, copied from the real data when there is some."""
    root = Path(base) / "pristine"
    if root.exists():
        return _items(root)
    root.mkdir(parents=True)
    if DATA and (Path(DATA) / "scenarios").is_dir():
        shutil.copytree(sorted((Path(DATA) / "scenarios").iterdir())[0], root / "argoverse2")
        shutil.copytree(sorted((Path(DATA) / "sensor_logs").iterdir())[0], root / "sensor_log")
        for p in root.rglob("*"):
            p.chmod(0o755 if p.is_dir() else 0o644)  # the shared copies are read-only
    else:
        scene = generate_scene(2, num_steps=60, history_steps=20)
        write_av2_scenario(scene, root / "argoverse2", scenario_id="fuzz")
        write_sensor_log(scene, root / "sensor_log")
    write_argoverse1_csv(generate_scene(3, num_steps=50, history_steps=20), root / "argoverse1" / "seq.csv")
    return _items(root)


def _items(root: Path) -> dict[str, Path]:
    return {"argoverse2": root / "argoverse2", "sensor_log": root / "sensor_log",
            "argoverse1": root / "argoverse1" / "seq.csv"}


def _files(item: Path) -> list[Path]:
    return [item] if item.is_file() else sorted(p for p in item.rglob("*") if p.is_file())


def _walk(node, path=()):
    yield path
    if isinstance(node, dict):
        for k in list(node)[:50]:
            yield from _walk(node[k], path + (k,))
    elif isinstance(node, list):
        for k in range(min(len(node), 8)):
            yield from _walk(node[k], path + (k,))


def mutate_json(path: Path, draw) -> None:
    data = json.loads(path.read_text())
    paths = list(_walk(data))
    target = paths[draw(st.integers(0, len(paths) - 1))]
    value = draw(st.sampled_from(HOSTILE_JSON + ["deep"]))
    if value == "deep":
        value = json.loads("[" * 500 + "]" * 500)
    if not target:
        data = value
    else:
        node = data
        for k in target[:-1]:
            node = node[k]
        if draw(st.booleans()) or not isinstance(node, dict):
            node[target[-1]] = value
        else:
            del node[target[-1]]
    text = json.dumps(data)
    if draw(st.integers(0, 9)) == 0:
        text = text[:-1] + ', "z": ' + "[" * 100_000 + "]" * 100_000 + "}"  # beyond the parser's recursion
    path.write_text(text)


def mutate_table(path: Path, draw) -> None:
    table = feather.read_table(path) if path.suffix == ".feather" else pq.read_table(path)
    name = draw(st.sampled_from(table.column_names))
    n = table.num_rows
    kind = draw(st.sampled_from(["bool", "string", "nan", "inf", "huge", "2^62", "negative", "null", "duplicate",
                                 "drop rows", "drop column", "empty", "shuffle"]))
    values = {"bool": lambda: pa.array(np.arange(n) % 2 == 0), "string": lambda: pa.array([str(k) for k in range(n)]),
              "nan": lambda: pa.array(np.full(n, np.nan)), "inf": lambda: pa.array(np.full(n, -np.inf)),
              "huge": lambda: pa.array(np.full(n, 1e308)), "2^62": lambda: pa.array(np.full(n, 2**62, dtype=np.int64)),
              "negative": lambda: pa.array(-np.arange(n, dtype=np.int64)),
              "null": lambda: pa.array([None] * n, type=table.schema.field(name).type)}
    if kind in values:
        column = values[kind]()
        if draw(st.booleans()) and n > 1:  # only one row changed
            k = draw(st.integers(0, n - 1))
            try:
                original = table.column(name).combine_chunks().cast(column.type)
                column = pa.concat_arrays([original.slice(0, k), column.slice(k, 1), original.slice(k + 1)])
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                pass
        table = table.set_column(table.schema.get_field_index(name), name, column)
    elif kind == "duplicate":
        table = pa.concat_tables([table, table.slice(0, max(1, n // 10))])
    elif kind == "drop rows":
        table = table.slice(draw(st.integers(0, max(0, n - 1))))
    elif kind == "drop column":
        table = table.drop_columns([name])
    elif kind == "empty":
        table = table.slice(0, 0)
    else:
        table = table.take(np.random.default_rng(draw(st.integers(0, 2**32 - 1))).permutation(n))
    if path.suffix == ".feather":
        feather.write_feather(table, path)
    else:
        pq.write_table(table, path)


def mutate_csv(path: Path, draw) -> None:
    lines = path.read_text().splitlines()
    row = draw(st.integers(0, len(lines) - 1))
    cells = lines[row].split(",")
    col = draw(st.integers(0, len(cells) - 1))
    cells[col] = draw(st.sampled_from(["", "nan", "inf", "-inf", "1e308", "true", "x", "AGENT", "\x00", "1e400",
                                       "\"", "9" * 400, "0.05", "-1"]))
    lines[row] = ",".join(cells)
    if draw(st.integers(0, 5)) == 0:
        del lines[draw(st.integers(0, len(lines) - 1))]
    path.write_text("\n".join(lines) + "\n")


def mutate_bytes(path: Path, draw) -> None:
    data = bytearray(path.read_bytes())
    if not data:
        return
    kind = draw(st.sampled_from(["flip", "flips", "truncate", "zero"]))
    if kind == "flip":
        data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif kind == "flips":
        for k in draw(st.lists(st.integers(0, len(data) - 1), min_size=2, max_size=32)):
            data[k] ^= draw(st.integers(1, 255))
    elif kind == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    else:
        start = draw(st.integers(0, len(data) - 1))
        data[start: start + 256] = bytes(len(data[start: start + 256]))
    path.write_bytes(bytes(data))


def _encode_a_few(scene) -> None:
    encoder = SceneEncoder(scene, CONFIG, EncodingOptions(targets="all", steps="all"))
    pairs = encoder.selection()[:3]
    if pairs:
        validate_batch(stack_samples(list(encoder.iter_samples(pairs))), CONFIG, require_future=True)


@examples(short=36, long=6000)
@given(st.sampled_from(list(READERS)), st.data())  # every dataset reader (entry_points.READERS)
def test_loaders_on_mutated_copies_of_real_files(tmp_path_factory, kind, data):
    source = pristine(str(tmp_path_factory.getbasetemp()))[kind]
    folder = tmp_path_factory.mktemp("item")
    item = folder / source.name
    (shutil.copy if source.is_file() else shutil.copytree)(source, item)
    target = data.draw(st.sampled_from(_files(item)))
    how = data.draw(st.sampled_from(["bytes", "structure", "structure"]))
    if how == "bytes":
        mutate_bytes(target, data.draw)
    elif target.suffix == ".json":
        mutate_json(target, data.draw)
    elif target.suffix in (".parquet", ".feather"):
        mutate_table(target, data.draw)
    else:
        mutate_csv(target, data.draw)

    def load():
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a RuntimeWarning (overflow, invalid value) is no outcome
            found = list(discover(item))
            assert len(found) <= 1, found
            if not found:
                raise ValueError(f"{item}: no longer recognised as an item")
            scene = load_item(found[0], CONFIG, allow_empty_map=True)
            _encode_a_few(scene)
            return scene

    probe(f"scenes.load_item ({kind}, {how})", load, [str(item)], errors=(ValueError, FileNotFoundError))

"""Poisoned copies of the loaders' files: one function per class of hostile input in issue 11.

Each `poison_<kind>(folder)` writes one item (an Argoverse 2 scenario folder, a sensor-log
folder or an Argoverse 1 CSV) under `folder`, built from a synthetic scene and then damaged
one way, and returns (item path, the text its error must contain). `good_items(folder)`
writes items that must encode. Used by tests/test_scenes_hostile.py (one class at a time) and
by the dataset test that encodes all of them in one run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq

from mmtp.scenes.argoverse2 import load_scenario
from mmtp.scenes.synthetic import generate_scene
from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario, write_sensor_log

NUM_STEPS, HISTORY = 60, 20


def scene(seed: int = 21):
    return generate_scene(seed, num_steps=NUM_STEPS, history_steps=HISTORY)


def _scenario(folder: Path, name: str, seed: int = 21) -> Path:
    return write_av2_scenario(scene(seed), Path(folder) / name, scenario_id=name)


def _parquet(item: Path) -> Path:
    return next(item.glob("scenario_*.parquet"))


def _map(item: Path) -> Path:
    return next(item.rglob("log_map_archive_*.json"))


def _set_column(table: pa.Table, name: str, values) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, pa.array(values))


def _rewrite_parquet(item: Path, change) -> None:
    path = _parquet(item)
    pq.write_table(change(pq.read_table(path)), path)


def _rewrite_map(item: Path, change) -> None:
    path = _map(item)
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _first_lane(data: dict) -> dict:
    return next(iter(data["lane_segments"].values()))


def good_items(folder: Path) -> list[Path]:
    """Two scenarios, a sensor log and an Argoverse 1 CSV (encoded with allow_empty_map)."""
    folder = Path(folder)
    return [_scenario(folder, "good-a", 3), _scenario(folder, "good-b", 4),
            write_sensor_log(scene(5), folder / "good-log"),
            write_argoverse1_csv(scene(6), folder / "good-av1.csv")]


def flip_string_offsets(path: Path, column: str) -> None:
    """Rewrite a feather file uncompressed and push one offset of a string column ~1 GiB past
    its data buffer: converting the column without validation reads out of bounds (SIGSEGV)."""
    table = feather.read_table(path)
    feather.write_feather(table, path, compression="uncompressed")
    col = table.column(column).combine_chunks()
    offsets = np.frombuffer(col.buffers()[1], dtype=np.int32)[: len(col) + 1]
    data = bytearray(path.read_bytes())
    k = bytes(data).index(offsets[1:9].tobytes())
    data[k + 4 * 3 + 3] ^= 0x40
    path.write_bytes(bytes(data))


def poison_flipped_feather(folder: Path) -> tuple[Path, str]:
    item = write_sensor_log(scene(7), Path(folder) / "flipped-feather")
    flip_string_offsets(item / "annotations.feather", "track_uuid")
    return item, "annotations.feather: not a readable feather file"


def poison_snappy_parquet(folder: Path) -> tuple[Path, str]:
    """A scenario whose parquet has a corrupt snappy page (the first byte of the position_x
    column chunk that, inverted, breaks the snappy stream rather than a page header)."""
    item = _scenario(folder, "bad-page", 8)
    path = _parquet(item)
    original = path.read_bytes()
    md = pq.ParquetFile(path).metadata.row_group(0)
    chunk = next(md.column(i) for i in range(md.num_columns) if md.column(i).path_in_schema == "position_x")
    start = chunk.dictionary_page_offset or chunk.data_page_offset
    for k in range(start, start + chunk.total_compressed_size):
        data = bytearray(original)
        data[k] ^= 0xFF
        path.write_bytes(bytes(data))
        try:
            load_scenario(item)
        except ValueError as exc:
            if "corrupt snappy" in str(exc).lower():
                return item, "not a readable parquet file (OSError: Corrupt snappy compressed data"
    raise AssertionError("no byte of the column chunk gives a snappy error")


def poison_huge_timestep(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "huge-timestep", 9)
    _rewrite_parquet(item, lambda t: _set_column(t, "timestep", np.r_[t.column("timestep").to_numpy()[:-1], 10**12]))
    return item, "the timesteps span 1e+12 steps"


def poison_deep_map(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "deep-map", 10)
    path = _map(item)
    text = path.read_text()
    path.write_text(text[:-1] + ', "nested": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return item, "not valid JSON (RecursionError"


def poison_bool_position(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "bool-position", 11)
    _rewrite_parquet(item, lambda t: _set_column(t, "position_x", t.column("position_x").to_numpy() > 0))
    return item, "column 'position_x' has type bool"


def poison_string_observed(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "string-observed", 12)
    _rewrite_parquet(item, lambda t: _set_column(t, "observed", np.where(t.column("observed").to_numpy(), "True",
                                                                         "False")))
    return item, "column 'observed' has type string; expected bool"


def poison_string_intersection(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "string-intersection", 13)
    _rewrite_map(item, lambda d: _first_lane(d).update(is_intersection="false"))
    return item, "is_intersection is 'false'; expected true, false or null"


def poison_bool_point(folder: Path) -> tuple[Path, str]:
    item = _scenario(folder, "bool-point", 14)
    _rewrite_map(item, lambda d: _first_lane(d)["centerline"][0].update(x=True))
    return item, "point 0 is {'x': True"


def poison_bool_tx(folder: Path) -> tuple[Path, str]:
    item = write_sensor_log(scene(15), Path(folder) / "bool-tx")
    path = item / "city_SE3_egovehicle.feather"
    table = feather.read_table(path)
    feather.write_feather(_set_column(table, "tx_m", table.column("tx_m").to_numpy() > 0), path)
    return item, "column 'tx_m' has type bool"


def poison_empty_poses(folder: Path) -> tuple[Path, str]:
    item = write_sensor_log(scene(16), Path(folder) / "empty-poses")
    path = item / "city_SE3_egovehicle.feather"
    feather.write_feather(feather.read_table(path).slice(0, 0), path)
    return item, "no ego poses (the table is empty)"


def poison_float32_overflow(folder: Path) -> tuple[Path, str]:
    """A lane 1e39 m away: fine in float64, beyond float32 (a float32 cache must refuse it)."""
    item = _scenario(folder, "float32-overflow", 17)

    def far_lane(data: dict) -> None:
        lane = json.loads(json.dumps(_first_lane(data)))
        lane["id"] = 999_999
        for key in ("centerline", "left_lane_boundary", "right_lane_boundary"):
            lane[key] = [{"x": 1e39 + 0.0, "y": float(y), "z": 0.0} for y in (0.0, 1e38)]
        kept = dict(list(data["lane_segments"].items())[:2])  # fewer than L (5 in small_config): all are used
        data["lane_segments"] = {**kept, "999999": lane}

    _rewrite_map(item, far_lane)
    return item, "beyond what float32 can hold"


def poison_garbage_csv(folder: Path) -> tuple[Path, str]:
    path = Path(folder) / "garbage.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n" + bytes(range(256)) * 4)
    return path, "garbage.csv"


POISONS = {name.removeprefix("poison_"): fn for name, fn in dict(globals()).items() if name.startswith("poison_")}

DYING_MAP_MODULE = '''
import os
from mmtp.scenes.map_protocol import LaneSet


def factory():
    def city_map(city):
        if city == "DIE":
            os._exit(3)  # a worker killed mid-item (a crash in a library, the OOM killer)
        if city == "RAISE":
            raise RuntimeError("this map factory fails for city RAISE")
        return LaneSet([], name=city, allow_empty=True)
    return city_map
'''


def dying_map_items(folder: Path) -> tuple[str, dict[str, Path]]:
    """A `module:factory` for --av1-map whose map kills its worker for city DIE and raises for
    city RAISE, and three CSVs (cities DIE, RAISE, PIT). Put `folder` on sys.path / PYTHONPATH."""
    folder = Path(folder)
    (folder / "dying_map.py").write_text(DYING_MAP_MODULE)
    items = {city: write_argoverse1_csv(scene(30 + k), folder / "csv" / f"city-{city.lower()}.csv", city=city)
             for k, city in enumerate(("DIE", "RAISE", "PIT"))}
    return "dying_map:factory", items


def children(pid: int) -> list[int]:
    """The child processes of `pid` (Linux /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False

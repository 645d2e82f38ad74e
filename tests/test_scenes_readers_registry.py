"""The table of dataset readers (`mmtp.scenes.sources.READERS`).

A fifth reader, the one docs/scenes.md shows ("Adding a dataset reader": its file, written out
here as it stands in the docs, and one registration line), is read by `mmtp scenes inspect`
and `mmtp scenes encode` in process, found by `discover` inside a folder among the other
kinds, listed in the help and in the errors, and reaches encoding workers however they are
started. Its samples are checked against the closed form of the scene written (a straight
drive). And every reader in the table is reached from the command line by a path of its kind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mmtp.cli import main
from mmtp.scenes import sources
from mmtp.scenes.cache import load_samples
from mmtp.scenes.reader import Reader
from mmtp.scenes.sources import describe_kinds, detect, discover, kinds, load_item, register_reader
from mmtp.scenes.synthetic import generate_scene
from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario, write_sensor_log
from mmtp.spec import Config

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "scenes.md"
SMALL = Config.named("small")  # 8 history, 6 future steps

# the straight drive written into each tracks file: the target "a" from ORIGIN along HEADING at SPEED
ORIGIN, HEADING, SPEED, STEPS = np.array([1200.0, -340.0]), 0.6, 8.0, 20


def docs_block(first_line: str) -> str:
    text = DOCS.read_text()
    start = text.index(first_line)
    return text[start: text.index("```", start)]


@pytest.fixture
def table():
    """The readers' table, restored after the test (register_reader changes it in place)."""
    saved = list(sources.READERS)
    yield sources.READERS
    sources.READERS[:] = saved


@pytest.fixture
def my_tracks(tmp_path, monkeypatch, table):
    """The docs' reader module, written to a file on sys.path and imported, not yet registered."""
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "my_tracks.py").write_text(docs_block("# my_tracks.py"))
    monkeypatch.syspath_prepend(str(plugins))
    monkeypatch.delitem(sys.modules, "my_tracks", raising=False)
    import my_tracks

    yield my_tracks
    sys.modules.pop("my_tracks", None)


def write_tracks(path: Path, shift: float = 0.0) -> Path:
    """A tracks file: the target "a" drives straight; "b" drives beside it 3 m to its left;
    "p", a pedestrian 200 m away, is missing for two steps; two lanes along the road."""
    direction = np.array([np.cos(HEADING), np.sin(HEADING)])
    left = np.array([-direction[1], direction[0]])
    start = ORIGIN + shift * left
    a = [start + SPEED * 0.1 * t * direction for t in range(STEPS)]
    b = [p + 3.0 * left for p in a]
    ped = [None if t in (5, 6) else (start + 200.0 * left + [0.1 * t, 0.0]).tolist() for t in range(STEPS)]
    lane = [start + s * direction for s in (-20.0, 0.0, 40.0)]
    data = {"city": "PIT", "focal": "a",
            "tracks": {"a": {"type": "vehicle", "xy": [p.tolist() for p in a]},
                       "b": {"type": "vehicle", "xy": [p.tolist() for p in b]},
                       "p": {"type": "pedestrian", "xy": ped}},
            "lanes": {"l0": [p.tolist() for p in lane], "l1": [(p + 3.5 * left).tolist() for p in lane]}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


def check_straight_drive(samples) -> None:
    """The closed form of `write_tracks`' scene in the target's frame: the future k steps on is
    (SPEED * 0.1 * k, 0); now the target is at rest in its frame with velocity (SPEED, 0) and
    heading 0, and "b" sits at (0, 3)."""
    assert [s.current_step for s in samples] == list(range(7, 14))  # full 8-step history, 6-step future
    for s in samples:
        want = np.stack([SPEED * 0.1 * np.arange(1, 7), np.zeros(6)], axis=-1)
        np.testing.assert_allclose(s.future, want, atol=1e-4)
        np.testing.assert_allclose(s.agents[0, -1], [0.0, 0.0, SPEED, 0.0, 0.0], atol=1e-4)
        assert s.agents_mask.tolist() == [True, True, False, False]  # "p" is beyond the 30 m radius
        np.testing.assert_allclose(s.agents[1, -1, :2], [0.0, 3.0], atol=1e-4)
        assert s.lanes_mask.sum() == 2 and s.target_id == "a"


def test_the_docs_reader_is_read_by_inspect_and_encode_and_found_in_a_folder(tmp_path, capsys, my_tracks):
    src = tmp_path / "src"
    first = write_tracks(src / "town" / "0001.tracks.json")
    write_tracks(src / "town" / "0002.tracks.json", shift=40.0)
    (src / "town" / "notes.json").write_text("{}")  # no reader's item
    scene = generate_scene(3, SMALL.history_steps + SMALL.future_steps, SMALL.history_steps)
    write_av2_scenario(scene, src / "scn")
    write_argoverse1_csv(scene, src / "seq.csv")
    assert detect(first) is None  # not yet registered: no kind claims it

    register_reader(my_tracks.READER)  # the one line

    assert detect(first) == "my_tracks" and detect(src) is None
    assert sorted(item.key for item in discover(src)) == [
        "argoverse1-seq", "argoverse2-scn", "my_tracks-0001", "my_tracks-0002"]
    assert main(["scenes", "inspect", str(first), "--config", "small"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"my_tracks 0001 (PIT)  {first}\n"), out
    assert "samples (8 history / 6 future steps): 7 from 1 target tracks" in out
    assert main(["scenes", "inspect", str(src / "town"), "--json", "--limit", "2", "--config", "small"]) == 0
    captured = capsys.readouterr().out
    summaries = json.loads(captured[captured.index("\n") + 1:])
    assert [s["scene_id"] for s in summaries] == ["0001", "0002"] and {s["source"] for s in summaries} == {"my_tracks"}

    out_dir = tmp_path / "out"
    assert main(["scenes", "encode", str(src), str(out_dir), "--config", "small", "--allow-empty-map",
                 "--no-progress"]) == 0
    assert "4 items: 4 encoded" in capsys.readouterr().out
    assert sorted(p.name for p in out_dir.glob("*.npz")) == [
        "argoverse1-seq.npz", "argoverse2-scn.npz", "my_tracks-0001.npz", "my_tracks-0002.npz"]
    for name in ("my_tracks-0001.npz", "my_tracks-0002.npz"):
        check_straight_drive(load_samples(out_dir / name))


def test_a_registered_reader_reaches_forked_workers(tmp_path, capsys, my_tracks):
    register_reader(my_tracks.READER)
    for k in range(3):
        write_tracks(tmp_path / "src" / f"{k}.tracks.json", shift=10.0 * k)
    assert main(["scenes", "encode", str(tmp_path / "src"), str(tmp_path / "out"), "--config", "small",
                 "--workers", "2", "--no-progress"]) == 0
    assert "3 items: 3 encoded" in capsys.readouterr().out
    for k in range(3):
        check_straight_drive(load_samples(tmp_path / "out" / f"my_tracks-{k}.npz"))


def test_a_registered_reader_reaches_workers_started_by_spawn(tmp_path, my_tracks):
    """Spawned workers import the package afresh: the table travels with the pool."""
    for k in range(2):
        write_tracks(tmp_path / "src" / f"{k}.tracks.json", shift=10.0 * k)
    script = textwrap.dedent(f"""
        import multiprocessing, sys
        from mmtp.scenes import encode_dataset, register_reader
        from mmtp.spec import Config
        if __name__ == "__main__":
            multiprocessing.set_start_method("spawn")
            sys.path.insert(0, {str(tmp_path / "plugins")!r})
            import my_tracks
            register_reader(my_tracks.READER)
            report = encode_dataset({str(tmp_path / "src")!r}, {str(tmp_path / "out")!r}, Config.named("small"),
                                    workers=2, progress=False)
            print(report.summary(), report.failures)
    """)
    (tmp_path / "run.py").write_text(script)
    done = subprocess.run([sys.executable, str(tmp_path / "run.py")], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert done.returncode == 0 and "2 items: 2 encoded" in done.stdout, done.stdout + done.stderr
    check_straight_drive(load_samples(tmp_path / "out" / "my_tracks-1.npz"))


def test_the_docs_usage_block_runs_as_written(tmp_path, capsys, monkeypatch, my_tracks):
    monkeypatch.chdir(tmp_path)
    write_tracks(tmp_path / "town" / "0001.tracks.json")
    usage = docs_block("from mmtp.cli import main\nfrom mmtp.scenes import register_reader")
    exec(compile(usage, "docs/scenes.md, Adding a dataset reader", "exec"), {})
    printed = capsys.readouterr().out.splitlines()
    claimed = usage.split('# prints "', 1)[1].split('"', 1)[0]
    assert printed[0] == claimed
    assert [p.name for p in (tmp_path / "out" / "town").glob("*.npz")] == ["my_tracks-0001.npz"]


def test_help_and_errors_list_the_kinds_of_the_table(tmp_path, capsys, my_tracks):
    register_reader(my_tracks.READER)
    for command in ("inspect", "encode"):
        assert main(["scenes", command, "--help"]) == 0  # main returns argparse's exit status
        help_text = capsys.readouterr().out
        for reader in sources.READERS:  # every kind, in the table's order, with its description
            assert f"  {reader.kind:<10}  {reader.description}" in help_text
        order = [help_text.index(f"  {kind} ") for kind in kinds()]
        assert order == sorted(order)
    stray = tmp_path / "stray.txt"
    stray.write_text("hello")
    assert main(["scenes", "inspect", str(stray)]) == 2  # a file of no kind: the kinds it could have been
    err = capsys.readouterr().err.strip()
    message = "not an item of a known kind"
    assert err == f"mmtp scenes: error: {stray}: {message}" + err.split(message, 1)[1]
    assert "my_tracks (a JSON file of tracks and lanes: *.tracks.json)" in err
    assert all(f"{kind} (" in err for kind in kinds())
    missing = tmp_path / "missing"  # no such path: refused as the argument is parsed, naming it
    assert main(["scenes", "inspect", str(missing)]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("mmtp scenes inspect: error: argument path: no such file or folder") and str(missing) in last
    (tmp_path / "empty").mkdir()
    assert main(["scenes", "inspect", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no item of a known kind found" in err and "my_tracks (" in err and "synthetic (" not in err


def test_detection_order_and_registration_errors(tmp_path, table):
    csv = tmp_path / "seq.csv"
    write_argoverse1_csv(generate_scene(1, 20, 8), csv)

    def load(item, config, **options):
        raise ValueError(f"{item.path}: the probe reads nothing")

    def is_csv(name):
        return name.endswith(".csv")

    last = Reader(kind="csv_probe", description="claims what Argoverse 1 claims", load=load, file_item=is_csv)
    register_reader(last)
    assert detect(csv) == "argoverse1" and kinds()[-1] == "csv_probe"  # the first in order wins
    table.remove(last)
    register_reader(last, before="argoverse1")
    assert detect(csv) == "csv_probe" and [i.key for i in discover(tmp_path)] == ["csv_probe-seq"]
    with pytest.raises(ValueError, match="the probe reads nothing"):
        load_item(next(discover(csv)))
    with pytest.raises(ValueError, match="the kind 'csv_probe' is already registered"):
        register_reader(last)
    with pytest.raises(ValueError, match=r"unknown source kind 'nope'; expected one of \('synthetic'"):
        register_reader(Reader(kind="other", description="x", load=load, file_item=is_csv), before="nope")
    with pytest.raises(TypeError, match="expected a mmtp.scenes.reader.Reader, got dict"):
        register_reader({"kind": "x"})
    assert sources.KINDS == kinds() and "csv_probe" in sources.KINDS


@pytest.mark.parametrize("fields, message", [
    (dict(kind="My-Kind"), "Reader.kind: expected lowercase letters"),
    (dict(kind="a-b"), "Reader.kind: expected lowercase"),
    (dict(kind=""), "Reader.kind: expected lowercase"),
    (dict(description="two\nlines"), "expected a one-line description"),
    (dict(description=" "), "expected a one-line description"),
    (dict(file_item=None), "give file_item, folder_item or text_item"),
    (dict(load="not callable"), "load must be callable"),
    (dict(name=3), "name must be callable"),
])
def test_a_malformed_reader_is_refused_by_field(fields, message):
    good = dict(kind="tiny", description="a tiny format", load=print, file_item=str.isupper)
    with pytest.raises(ValueError, match=message):
        Reader(**{**good, **fields})


def test_load_item_refuses_an_unknown_kind_with_the_known_ones():
    item = sources.SourceItem("argoverse3", "/data/x")
    assert item.key == "argoverse3-x"  # a key, so a run records the failure by name
    with pytest.raises(ValueError, match=r"unknown source kind 'argoverse3'; expected one of \('synthetic', "
                                         r"'sensor_log', 'argoverse2', 'argoverse1'\)"):
        load_item(item)


# every reader in the built-in table, with paths of its kind; a reader added to the table
# without one here fails test_every_kind_of_the_table_has_a_command_line_example
def _examples(root: Path) -> dict[str, list[tuple[str, list[str], list[str]]]]:
    """{kind: [(path, flags of both commands, flags of encode only)]}"""
    scene = generate_scene(5, SMALL.history_steps + SMALL.future_steps, SMALL.history_steps)
    scenario = write_av2_scenario(scene, root / "scn")
    return {
        "synthetic": [("synthetic", [], ["--synthetic", "2"]), ("synthetic:12", [], ["--synthetic", "1"])],
        "sensor_log": [(str(write_sensor_log(scene, root / "log")), [], [])],
        "argoverse2": [(str(scenario), [], []), (str(next(scenario.glob("scenario_*.parquet"))), [], [])],
        "argoverse1": [(str(write_argoverse1_csv(scene, root / "seq.csv")), ["--allow-empty-map"], [])],
    }


def test_every_kind_of_the_table_has_a_command_line_example(tmp_path):
    assert sorted(_examples(tmp_path)) == sorted(kinds())


@pytest.mark.parametrize("kind", ["synthetic", "sensor_log", "argoverse2", "argoverse1"])
def test_every_kind_is_reached_from_the_command_line(tmp_path, capsys, kind):
    for k, (path, flags, encode_flags) in enumerate(_examples(tmp_path)[kind]):
        assert detect(path) == kind
        (item,) = discover(path)
        assert item.kind == kind
        assert main(["scenes", "inspect", path, "--json", "--config", "small", "--targets", "all"] + flags) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["source"] == kind and summary["samples"] > 0, summary
        out = tmp_path / f"out-{k}"
        assert main(["scenes", "encode", path, str(out), "--config", "small", "--no-progress"] + flags
                    + encode_flags) == 0
        written = [p.name for p in out.glob("*.npz")]  # `synthetic:SEED` encodes the run seeded SEED
        assert written and all(name.startswith(f"{kind}-") for name in written), written
        assert encode_flags or written == [f"{item.key}.npz"]
        capsys.readouterr()


def _shared_data() -> Path:
    root = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not root:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the shared Argoverse 2 samples)")
    return Path(root)


@pytest.mark.parametrize("where, kind", [("scenarios/0a1e6f0a-1817-4a98-b02e-db8c9327d151", "argoverse2"),
                                         ("scenarios/0a1e6f0a-1817-4a98-b02e-db8c9327d151/"
                                          "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet", "argoverse2"),
                                         ("sensor_logs/adcf7d18-0510-35b0-a2fa-b4cea13a6d76", "sensor_log")])
def test_the_shared_argoverse_2_data_is_detected_by_kind(capsys, where, kind):
    path = _shared_data() / where
    name = "0a1e6f0a-1817-4a98-b02e-db8c9327d151" if kind == "argoverse2" else path.name
    assert detect(path) == kind and [i.key for i in discover(path)] == [f"{kind}-{name}"]
    assert main(["scenes", "inspect", str(path), "--json", "--max-samples-per-scene", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == kind


def test_the_shared_folders_hold_the_items_the_table_finds():
    root = _shared_data()
    keys = [i.key for i in discover(root)]
    assert keys == ["argoverse2-0a1e6f0a-1817-4a98-b02e-db8c9327d151"] + sorted(
        f"sensor_log-{p.name}" for p in (root / "sensor_logs").iterdir())
    assert "synthetic (" not in describe_kinds(on_disk=True) and "synthetic (" in describe_kinds()


# --- the table against the chain of `if kind == ...` it replaced, on generated folder trees ---

def _chain_detect(path) -> str | None:
    """Detection as one chain of kinds, written out (the form the table replaced)."""
    text = str(path)
    if text == "synthetic" or text.startswith("synthetic:"):
        return "synthetic"
    p = Path(path)
    if p.is_file():
        if p.suffix == ".parquet" and p.name.startswith("scenario_"):
            return "argoverse2"
        if p.suffix.lower() == ".csv":
            return "argoverse1"
        return None
    if p.is_dir():
        if (p / "annotations.feather").is_file():
            return "sensor_log"
        if any(p.glob("scenario_*.parquet")):
            return "argoverse2"
    return None


def _chain_key(kind: str, path: str) -> str:
    p = Path(path)
    if kind == "synthetic":
        name = path.split(":", 1)[1]
    elif kind == "argoverse2" and p.is_file():
        name = p.stem.removeprefix("scenario_")
    else:
        name = p.stem if p.is_file() else p.name
    return f"{kind}-{name}"


def _chain_discover(root: Path) -> list[str]:
    """The keys under `root`, walked as the chain walked: sorted, depth first, each folder once,
    `map` folders never searched, files by their `.csv` ending."""
    keys, stack, seen = [], [root], {root.stat().st_ino}
    while stack:
        folder = stack.pop()
        subfolders = []
        for entry in sorted(os.scandir(folder), key=lambda e: e.name):
            try:
                is_dir = entry.is_dir()
            except OSError:
                is_dir = False
            if is_dir:
                kind = _chain_detect(entry.path)
                if kind is not None:
                    keys.append(_chain_key(kind, entry.path))
                elif entry.name != "map":
                    try:
                        ino = Path(entry.path).stat().st_ino
                    except OSError:
                        continue
                    if ino not in seen:
                        seen.add(ino)
                        subfolders.append(Path(entry.path))
            elif entry.name.lower().endswith(".csv"):
                keys.append(_chain_key("argoverse1", entry.path))
        stack.extend(reversed(subfolders))
    return keys


FILE_NAMES = ["scenario_1.parquet", "scenario_.parquet", "SCENARIO_2.parquet", "scenario_3.PARQUET", "x.parquet",
              "annotations.feather", "annotations.FEATHER", "a.csv", "B.CSV", "c.Csv", ".csv", "d.csv.bak", "csv",
              "log_map_archive_1.json", "synthetic", "synthetic:4", "notes.txt"]
FOLDER_NAMES = ["map", "s1", "s2", "synthetic", "annotations.feather", "scenario_9.parquet", "e.csv", "MAP"]
LINKS = {"up": "..", "loop": "loop", "gone.csv": "nowhere", "gone": "nowhere", "twin": "."}


def _tree(draw, folder: Path, depth: int) -> None:
    from hypothesis import strategies as st

    folder.mkdir(exist_ok=True)
    for name in draw(st.lists(st.sampled_from(FILE_NAMES), max_size=4, unique=True)):
        (folder / name).write_text("")
    for name in draw(st.lists(st.sampled_from(sorted(LINKS)), max_size=2, unique=True)):
        (folder / name).symlink_to(LINKS[name])
    if depth:
        for name in draw(st.lists(st.sampled_from(FOLDER_NAMES), max_size=3, unique=True)):
            if not (folder / name).exists():
                _tree(draw, folder / name, depth - 1)


def test_the_table_detects_and_discovers_what_the_chain_of_kinds_did(tmp_path_factory):
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=30, deadline=None, database=None)
    @given(st.data())
    def check(data):
        root = tmp_path_factory.mktemp("tree")
        _tree(data.draw, root / "root", depth=3)
        root = root / "root"
        if _chain_detect(root) is None:
            assert [i.key for i in discover(root)] == _chain_discover(root)
        for path in [root, *root.rglob("*")]:
            if path.name.lower() == ".csv" and path.is_file():
                # the chain's one inconsistency: a walk took ".csv" for a CSV, `detect` did not; now both do
                assert detect(path) == "argoverse1"
            else:
                assert detect(path) == _chain_detect(path), path
        for text in ("synthetic", "synthetic:7", "synthetic:x", "synthetics", str(root / "nothing")):
            assert detect(text) == _chain_detect(text)

    check()


def test_the_table_agrees_with_the_chain_on_every_pair_of_names(tmp_path):
    """Every file name beside every other, and inside every folder name, and every link: one
    tree, walked whole and each path detected."""
    root = tmp_path / "root"
    for i, first in enumerate(FILE_NAMES):
        for j, second in enumerate(FILE_NAMES[i:]):
            pair = root / f"pair-{i}-{j}"
            pair.mkdir(parents=True)
            (pair / first).write_text("")
            (pair / second).write_text("")
        for k, folder in enumerate(FOLDER_NAMES):
            (root / f"in-{i}-{k}" / folder).mkdir(parents=True)
            (root / f"in-{i}-{k}" / folder / first).write_text("")
    for name, target in LINKS.items():
        (root / "links").mkdir(exist_ok=True)
        (root / "links" / name).symlink_to(target)
    keys = [i.key for i in discover(root)]
    assert keys == _chain_discover(root)
    assert {"sensor_log-pair-5-0", "argoverse2-pair-0-0", "argoverse1-a", "argoverse2-in-0-5"} <= set(keys)
    for path in root.rglob("*"):
        assert detect(path) == ("argoverse1" if path.name == ".csv" and path.is_file() else _chain_detect(path)), path

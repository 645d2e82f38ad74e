"""Invariant 3: what is read is what was written.

Every format the project writes and reads back (`entry_points.FORMATS` with `written`) is read
through checks of its own: a zip's CRC-32s and unique member names (weights, caches,
checkpoints, vector cases: PyTorch's reader checks neither), a digest beside data whose
container has none (a consolidated folder's .npy files; the layout and the vector manifest
carry the digest of their own content), and every index or manifest held to the files it
describes (counts, shapes, names, duplicates). So a damaged copy is refused, naming the file,
or reads back exactly what was written: never a sample more or less, never a changed number.

    test_a_damaged_copy_is_refused_or_reads_back_unchanged   every written format, damaged the
        ways its container can be: bytes flipped, cut, zeroed or grown; a zip member duplicated,
        dropped or renamed; a JSON index's numbers, names and keys changed, duplicated or dropped;
        a file of a folder removed
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
import zipfile
from pathlib import Path

from conftest import examples, probe
from entry_points import FORMATS, same
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_readers import damage

WRITTEN = sorted(name for name, f in FORMATS.items() if f.written)


def _files_of(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file() and not p.name.startswith(".")) if path.is_dir() \
        else [path]


@st.composite
def zip_damage(draw, path: Path) -> None:
    """One member of a zip archive duplicated (a second copy with other bytes), dropped or renamed."""
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        contents = {i.filename: z.read(i) for i in infos}
    victim = draw(st.sampled_from([i.filename for i in infos]))
    how = draw(st.sampled_from(["duplicate", "drop", "rename"]))
    tmp = path.with_name(path.name + ".rewritten")
    with zipfile.ZipFile(tmp, "w") as z:
        for info in infos:
            if how == "drop" and info.filename == victim:
                continue
            name = info.filename + ".renamed" if how == "rename" and info.filename == victim else info.filename
            z.writestr(name, contents[info.filename])
        if how == "duplicate":
            other = draw(st.sampled_from(sorted(contents)))
            z.writestr(victim, contents[other] if other != victim else contents[victim][::-1])
    os.replace(tmp, path)


def _json_paths(value, prefix=()):
    """Every (path, value) in a JSON document."""
    yield prefix, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _json_paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _json_paths(v, prefix + (i,))


@st.composite
def json_damage(draw, path: Path) -> None:
    """A JSON index or manifest changed as an editor, a bug or a bit flip could: a number moved by
    a little or a lot, a string or a key changed, an entry dropped, added or given twice."""
    text = path.read_text()
    doc = json.loads(text)
    places = [(p, v) for p, v in _json_paths(doc) if p]
    where, value = draw(st.sampled_from(places))
    parent = doc
    for key in where[:-1]:
        parent = parent[key]
    last = where[-1]
    how = draw(st.sampled_from(["number", "string", "drop", "duplicate key", "add", "type"]))
    if how == "duplicate key" and isinstance(parent, dict):  # textual: json.dumps cannot write one
        key = json.dumps(last)
        out = text.replace(f"{key}:", f"{key}: {json.dumps(value)}, {key}:", 1) if f"{key}:" in text else \
            text.replace(f"{key}: ", f"{key}: {json.dumps(value)}, {key}: ", 1)
        path.write_text(out)
        return
    if how == "number" and isinstance(value, (int, float)) and not isinstance(value, bool):
        parent[last] = value + draw(st.sampled_from([1, -1, 2, 10, -10**6])) * (1 if isinstance(value, int) else 0.5)
    elif how == "string" and isinstance(value, str):
        parent[last] = value[:-1] + ("x" if not value.endswith("x") else "y") if value else "x"
    elif how == "drop":
        del parent[last]
    elif how == "add":
        if isinstance(parent, dict):
            parent[f"{last}-copy"] = value
        else:
            parent.append(value)
    else:
        parent[last] = None if value is not None else 0
    path.write_text(json.dumps(doc, indent=1))


@examples(short=30, long=8000)
@given(data=st.data())
def test_a_damaged_copy_is_refused_or_reads_back_unchanged(samples, scratch, data):
    name = data.draw(st.sampled_from(WRITTEN), label="format")
    fmt = FORMATS[name]
    original = fmt.read(samples.path(name))
    copy = samples.copy(name, scratch())
    victim = data.draw(st.sampled_from(_files_of(copy)), label="file")
    kinds = ["bytes"]
    if zipfile.is_zipfile(victim):
        kinds.append("zip")
    if victim.suffix == ".json":
        kinds.append("json")
    if copy.is_dir() and name != "cache folder":  # a cache folder is the files it holds (see below)
        kinds.append("remove")
    how = data.draw(st.sampled_from(kinds), label="damage")
    if how == "bytes":
        victim.write_bytes(data.draw(damage(victim.read_bytes())))
    elif how == "zip":
        data.draw(zip_damage(victim))
    elif how == "json":
        data.draw(json_damage(victim))
    else:
        victim.unlink()
    named = [str(copy), repr(str(copy)), str(victim.name)]
    ok, result = probe(f"read {name} ({how})", lambda: fmt.read(copy), named, errors=(ValueError, FileNotFoundError))
    if ok:
        assert same(result, original), f"{name}: {victim.relative_to(copy.parent)} damaged ({how}) read back changed"


def test_a_cache_file_the_index_does_not_list_is_counted(samples, tmp_path):
    """Why no file of a cache folder is removed above: the folder is the files it holds. A file its
    index does not list (its run was killed before it wrote the index) is counted; the index's
    claims about the files it lists are held to them (the damage above)."""
    from mmtp.scenes.cache import count_samples
    from mmtp.scenes.dataset import EncodedDataset

    folder = samples.copy("cache folder", tmp_path)
    first = sorted(folder.glob("*.npz"))[0]
    shutil.copy(first, folder / "unindexed.npz")
    assert len(EncodedDataset(folder)) == len(EncodedDataset(samples.path("cache folder"))) + count_samples(first)


def test_the_damage_reaches_every_part_of_every_format(samples):
    """The strategies are not vacuous: every written format has files of the kinds damaged above."""
    for name in WRITTEN:
        paths = _files_of(samples.path(name))
        assert paths, name
        if FORMATS[name].folder:
            assert any(p.suffix == ".json" for p in paths), name  # its index or manifest
    zips = [p for name in WRITTEN for p in _files_of(samples.path(name)) if zipfile.is_zipfile(p)]
    assert {p.suffix for p in zips} >= {".npz", ".pt"}


def test_an_index_claiming_more_or_fewer_samples_is_a_named_error(samples, tmp_path):
    """The issue's example, as the property above finds it: index.json claiming more, or fewer,
    samples than a file holds."""
    from mmtp.scenes.dataset import EncodedDataset

    for change in (+1, -1):
        folder = samples.copy("cache folder", tmp_path / f"c{change}")
        index = json.loads((folder / "index.json").read_text())
        first = max(sorted(index), key=index.get)  # a file of 2 samples: 1 is a claim too (0 means "count it")
        assert index[first] >= 2
        index[first] += change
        (folder / "index.json").write_text(json.dumps(index))
        data = EncodedDataset(folder)
        ok, error = probe("EncodedDataset (index off by one)", lambda: [data[i] for i in range(len(data))],
                          [str(folder / "index.json")])
        assert not ok and re.search(f"says {first} holds", str(error)), error


def test_a_weights_file_with_two_members_of_one_name_is_refused(samples, tmp_path):
    """The issue's example: a weights .npz holding two members of the same name."""
    import numpy as np

    from mmtp.spec import load_weights

    path = tmp_path / "w.npz"
    shutil.copy(samples.path("weights"), path)
    with zipfile.ZipFile(path) as z:
        name = z.namelist()[-1]
    with warnings.catch_warnings(), zipfile.ZipFile(path, "a") as z:
        warnings.simplefilter("ignore")  # zipfile warns of the duplicate it writes
        with z.open(name, "w") as member:
            np.lib.format.write_array(member, np.zeros(3))
    ok, error = probe("load_weights (duplicate member)", lambda: load_weights(path), [str(path)])
    assert not ok and "duplicate member" in str(error), error

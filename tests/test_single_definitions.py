"""A name, a configuration and a window preset are written once: in the contract (`spec/`).

The source of every installed module outside `mmtp.spec` is read (as `test_architecture`
reads its imports) and must hold no second copy of:
- a loss-term or metric name of `mmtp.spec.schema` as a string literal (use the constants);
- a named configuration's sizes (a `Config(...)` or `.replace(...)` with literal sizes), in
  code or in a JSON file of the repository;
- a window preset's lengths (`history_steps=50`, or a `(50, 60)` pair).
"""

from __future__ import annotations

import ast
import json
import subprocess
from dataclasses import fields

import pytest

from mmtp.spec import NAMED_CONFIGS, WINDOWS, Config
from mmtp.spec import schema
from source_tree import ROOT, project_modules, string_constants

OUTSIDE_THE_CONTRACT = {name: path for name, path in project_modules().items()
                        if not (name == "mmtp.spec" or name.startswith("mmtp.spec."))}
NAMES = set(schema.LOSS_KEYS) | set(schema.METRIC_KEYS) | set(schema.SAMPLE_METRIC_KEYS)
# "loss" is also the name of the loss function and of an adapter capability; as a loss term it is
# a key, so only its use as a subscript (`terms["loss"]`) is a second copy of the term's name.
KEY_ONLY = {schema.LOSS}
CONFIG_FIELDS = {f.name for f in fields(Config)}
WINDOW_FIELDS = {"history_steps", "future_steps"}


def _trees():
    for name, path in sorted(OUTSIDE_THE_CONTRACT.items()):
        yield name, path, ast.parse(path.read_text(), str(path))


def test_the_scan_reads_the_layers_above_the_contract():
    assert "mmtp.reference.loss" in OUTSIDE_THE_CONTRACT and "mmtp.torch_impl.training.trainer" in OUTSIDE_THE_CONTRACT
    assert not any(n.startswith("mmtp.spec") for n in OUTSIDE_THE_CONTRACT)
    assert {"minFDE", "brier-minFDE", "score_loss", "min_fde"} <= NAMES


def test_no_loss_term_or_metric_name_is_spelled_outside_the_contract():
    found = []
    for name, path, tree in _trees():
        found += [f"{name}:{line}: {value!r}" for line, value in string_constants(path)
                  if value in NAMES - KEY_ONLY]
        found += [f"{name}:{node.lineno}: [{node.slice.value!r}]" for node in ast.walk(tree)
                  if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant)
                  and node.slice.value in KEY_ONLY]
    assert found == [], "use the constants of mmtp.spec.schema:\n" + "\n".join(found)


def _literal_keywords(call: ast.Call) -> dict[str, object]:
    out = {}
    for kw in call.keywords:
        if kw.arg in CONFIG_FIELDS:
            try:
                out[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                pass
    return out


def test_no_configuration_is_defined_outside_the_registry():
    """A Config built from three or more literal sizes is a configuration of its own: it belongs in
    NAMED_CONFIGS (Config.named) so that every command can name it."""
    found = []
    for name, path, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                literal = _literal_keywords(node)
                if func in ("Config", "replace") and len(literal) >= 3:
                    found.append(f"{name}:{node.lineno}: {func}({', '.join(literal)})")
    assert found == [], "named configurations live in mmtp.spec.config.NAMED_CONFIGS:\n" + "\n".join(found)


def test_no_window_length_is_written_outside_the_contract():
    presets = set(WINDOWS.values())
    found = []
    for name, path, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                found += [f"{name}:{node.lineno}: {k}={v}" for k, v in _literal_keywords(node).items()
                          if k in WINDOW_FIELDS]
            if isinstance(node, ast.Tuple) and len(node.elts) == 2:
                try:
                    value = ast.literal_eval(node)
                except ValueError:
                    continue
                if isinstance(value, tuple) and all(isinstance(v, int) for v in value) and value in presets:
                    found.append(f"{name}:{node.lineno}: {value}")
    assert found == [], "window presets live in mmtp.spec.config.WINDOWS (Config.with_windows):\n" + "\n".join(found)


def _tracked_json():
    listed = subprocess.run(["git", "ls-files", "*.json"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip(f"git ls-files failed here ({listed.stderr.strip()}): not a git checkout")
    return [ROOT / line for line in listed.stdout.splitlines() if not line.startswith("tests/data/")]


def test_no_json_file_copies_a_named_configuration():
    named = {n: Config.named(n).to_dict() for n in NAMED_CONFIGS}
    found = []
    for path in _tracked_json():
        try:
            data = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(data, dict) and len(CONFIG_FIELDS & set(data)) >= len(CONFIG_FIELDS) // 2:
            found += [f"{path.relative_to(ROOT)} == Config.named({n!r})" for n, d in named.items()
                      if json.loads(json.dumps(d)) == data]
    assert found == [], "use --config NAME instead of a copy:\n" + "\n".join(found)

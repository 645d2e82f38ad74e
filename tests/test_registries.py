"""Every entry of every registry is reachable from the command line.

The registries: named configurations and window presets (`mmtp.spec.config`), built-in
adapters (`mmtp.conformance.adapters.ADAPTERS`). The parser is walked, so that a command
added tomorrow with a `--config`, `--windows` or `--impl` is covered without a new test.
(The dataset readers' registry has its own test beside the readers.)
"""

from __future__ import annotations

import argparse
import importlib

import pytest

from mmtp.cli import build_parser, main
from mmtp.conformance.adapter import resolve_factory
from mmtp.conformance.adapters import ADAPTERS
from mmtp.spec import NAMED_CONFIGS, WINDOWS, Config


def _commands(parser: argparse.ArgumentParser, prefix=()):
    """(command words, its parser) for every leaf command."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
        return
    for action in subs:
        for name, sub in action.choices.items():
            yield from _commands(sub, prefix + (name,))


COMMANDS = list(_commands(build_parser()))


def _option(parser, flag):
    return next((a for a in parser._actions if flag in a.option_strings), None)


def with_option(flag):
    found = [(" ".join(words), parser) for words, parser in COMMANDS if _option(parser, flag) is not None]
    assert found, f"no command has {flag}"
    return found


def test_the_walk_finds_the_commands():
    names = {" ".join(w) for w, _ in COMMANDS}
    assert {"train", "conform", "scenes encode", "vectors check", "params"} <= names


@pytest.mark.parametrize("command, parser", with_option("--config"), ids=lambda v: v if isinstance(v, str) else "")
def test_every_named_configuration_is_a_config_value_of_every_command(command, parser):
    action = _option(parser, "--config")
    for name in NAMED_CONFIGS:
        assert name in action.metavar, f"mmtp {command} --config's metavar does not list {name!r}"
        assert name in (action.help or ""), f"mmtp {command} --config's help does not describe {name!r}"
        assert Config.resolve(name) == Config.named(name)


@pytest.mark.parametrize("name", list(NAMED_CONFIGS))
def test_each_named_configuration_runs_through_a_command(name, capsys):
    assert main(["params", "--config", name]) == 0
    total = capsys.readouterr().out.splitlines()[-1 if name != "paper" else -2]
    from mmtp.spec import count_by_layer, parameter_shapes

    expected = sum(count_by_layer(parameter_shapes(Config.named(name))).values())
    assert f"{expected:,}" in total


@pytest.mark.parametrize("command, parser", with_option("--windows"), ids=lambda v: v if isinstance(v, str) else "")
def test_every_window_preset_is_a_choice_of_every_command(command, parser):
    assert set(_option(parser, "--windows").choices) == set(WINDOWS)


def test_the_window_presets_reach_the_encoder(capsys):
    for name, (history, future) in WINDOWS.items():
        assert main(["scenes", "inspect", "synthetic:3", "--windows", name, "--json"]) == 0
        out = capsys.readouterr().out
        assert f'"history_steps": {history}' in out and f'"future_steps": {future}' in out


@pytest.mark.parametrize("command, parser", [(c, p) for c, p in with_option("--impl") if c in ("conform", "vectors check")],
                         ids=lambda v: v if isinstance(v, str) else "")
def test_every_builtin_adapter_is_listed_by_the_commands_that_take_one(command, parser):
    text = parser.format_help()
    missing = [name for name, entry in ADAPTERS.items() if entry.fast and name not in text]
    assert missing == [], f"mmtp {command} --help does not list {missing}"


@pytest.mark.parametrize("name", list(ADAPTERS))
def test_every_builtin_adapter_names_an_importable_factory(name):
    module, _, attr = ADAPTERS[name].factory.partition(":")
    entry = ADAPTERS[name]
    target, factory = resolve_factory(name)
    assert target == entry.factory and callable(factory)
    assert callable(getattr(importlib.import_module(module), attr))


def test_bench_times_the_suite_on_every_builtin_adapter():
    from mmtp.benchmarks.parts import PARTS

    missing = [name for name, entry in ADAPTERS.items() if entry.fast and f"suite.{name}.ci" not in PARTS]
    assert missing == []


def test_the_docs_list_every_builtin_adapter():
    from source_tree import ROOT

    text = (ROOT / "docs" / "conformance.md").read_text()
    missing = [name for name in ADAPTERS if f"`{name}`" not in text]
    assert missing == [], f"docs/conformance.md does not list {missing}"

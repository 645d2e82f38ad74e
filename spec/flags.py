"""What each command-line argument admits, declared where the argument is: a value is checked
where it enters (by argparse, before the command runs), so a batch size of 0 is a usage error
naming the flag, not "range() arg 3 must not be zero" minutes later, and a folder given where a
file is expected is refused by name.

Every argument of every `mmtp` command has one of these kinds as its `type` (or `choices`);
tests walk `mmtp.cli.build_parser()` and hold every argument to its kind, so a new argument
is covered without a new test:

    Integer(low, high)              an int in [low, high] (`SEED`, `COUNT`, ...)
    Real(low, high, open_low, open_high)   a finite number in the interval
    InputFile(formats)              an existing file, not a folder, of one of `formats`
    InputFolder(formats)            an existing folder of one of `formats`
    InputPath(formats, text_items)  an existing file or folder, or a text naming an item (`synthetic:3`)
    ConfigArg()                     a named configuration or a Config JSON file
    OutputFile(suffixes)            a file to write: its folder exists, it is not a folder, and its
                                    suffix is one the command writes (no other format is written
                                    under a name that promises this one)
    OutputFolder(locked)            a folder the command fills over time; `locked`: one writer at a
                                    time (`mmtp.spec.files.folder_lock`)
    NewFolder()                     a folder the command creates whole (`mmtp.spec.files.atomic_folder`)
    Text(what, pattern)             free text: a name, `module:factory`, a device, a glob
    NameList(choices, what)         comma-separated names, each one of `choices`

Each kind is also a checker of Python values (`kind.check(value, where)`, a ValueError naming
`where`), so a record whose fields are set from flags (training settings, encoding options)
can hold its fields to the flag's domain; a test checks that they agree.

NumPy-free: argparse and the standard library only.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

INT64_MAX = 2**63 - 1


class Kind:
    """An argument's kind: `__call__(text)` parses a command-line value (argparse's `type`),
    raising `argparse.ArgumentTypeError` with the reason; `describe()` says what is admitted."""

    kind = "text"

    def __call__(self, text: str) -> Any:  # pragma: no cover - every kind overrides it
        raise NotImplementedError

    def describe(self) -> str:
        return self.kind

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.describe()})"


def _refuse(message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(message)


class Integer(Kind):
    """An int in [low, high] (written in decimal: "1e3" and "1.5" are refused)."""

    kind = "integer"

    def __init__(self, low: int | None = None, high: int | None = INT64_MAX) -> None:
        self.low, self.high = low, high

    def admits(self, value: Any) -> bool:
        return (isinstance(value, int) and not isinstance(value, bool)
                and (self.low is None or value >= self.low) and (self.high is None or value <= self.high))

    def describe(self) -> str:
        if self.low is not None and self.high is not None and self.high < INT64_MAX:
            return f"an integer in {self.low} .. {self.high}"
        if self.low is not None:
            return f"an integer >= {self.low}"
        return "an integer" if self.high is None else f"an integer <= {self.high}"

    def __call__(self, text: str) -> int:
        try:
            value = int(str(text).strip(), 10)
        except ValueError:
            raise _refuse(f"expected {self.describe()}, got {text!r}") from None
        if not self.admits(value):
            raise _refuse(f"expected {self.describe()}, got {text!r}")
        return value

    def check(self, value: Any, where: str, *, optional: bool = False) -> None:
        if optional and value is None:
            return
        if not self.admits(value):
            raise ValueError(f"{where}: expected {'None or ' if optional else ''}{self.describe()}, got {value!r}")


class Real(Kind):
    """A finite number in the interval from `low` to `high` (open at either end if asked)."""

    kind = "real"

    def __init__(self, low: float | None = None, high: float | None = None, *, open_low: bool = False,
                 open_high: bool = False) -> None:
        self.low, self.high, self.open_low, self.open_high = low, high, open_low, open_high

    def admits(self, value: Any) -> bool:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return not (self.high is not None and (value >= self.high if self.open_high else value > self.high))

    def describe(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.open_low else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"{'<' if self.open_high else '<='} {self.high:g}")
        return "a finite number" + (" " + " and ".join(parts) if parts else "")

    def __call__(self, text: str) -> float:
        try:
            value = float(str(text).strip())
        except ValueError:
            raise _refuse(f"expected {self.describe()}, got {text!r}") from None
        if not self.admits(value):
            raise _refuse(f"expected {self.describe()}, got {text!r}")
        return value

    def check(self, value: Any, where: str, *, optional: bool = False) -> None:
        if optional and value is None:
            return
        if not self.admits(value):
            raise ValueError(f"{where}: expected {'None or ' if optional else ''}{self.describe()}, got {value!r}")


SEED = Integer(0, 2**32 - 1)  # every seed: NumPy's, torch's and hypothesis' generators all take these
COUNT = Integer(1)  # a number of things, at least one (a batch size, epochs, scenes)
OPTIONAL_COUNT = Integer(0)  # a number of things or 0 for "none" / "the default" (workers, limits)
PROCESSES = Integer(1, 4096)  # worker processes: more would exhaust the machine, not speed it up
OPTIONAL_PROCESSES = Integer(0, 4096)  # ... or 0 for "in this process" / "the library's default"


SECONDS = Real(0, 24 * 3600, open_low=True)  # a time limit: more than a day bounds nothing
OPTIONAL_SECONDS = Real(0, 24 * 3600)  # ... or 0 for none


class _Path(Kind):
    """`formats`: what the path holds; `names`: texts that are no path but name an input (the named
    configurations); `text_items`: a callable saying whether a text names an item that is no path
    (`synthetic:3`, for a dataset reader's text items), read when called, so a reader registered
    later counts; `example`: a valid value that is no path."""

    def __init__(self, formats: tuple[str, ...] = (), names: tuple[str, ...] = (),
                 text_items: Callable[[str], bool] | None = None, example: str | None = None) -> None:
        self.formats, self.names, self.text_items = tuple(formats), tuple(names), text_items
        self.example = example if example is not None else (names[0] if names else None)

    def special(self, text: str) -> bool:
        return text in self.names or (self.text_items is not None and bool(self.text_items(text)))

    def describe(self) -> str:
        what = f"{self.kind}" + (f" ({' or '.join(self.formats)})" if self.formats else "")
        extra = [*self.names] + ([f"an item such as {self.example}"] if self.text_items is not None else [])
        return what + (f" or one of {', '.join(extra)}" if extra else "")

    def existing(self, text: str, *, folder: bool) -> str:
        """`text` if it is one of the special names, or an existing folder (`folder`) or file;
        else the refusal naming it and what was expected."""
        if self.special(text):
            return text
        path = Path(text)
        what, other = ("folder", "file") if folder else ("file", "folder")
        if not path.exists():
            raise _refuse(f"no such {what}: {text!r}")
        if path.is_dir() != folder:
            raise _refuse(f"{text!r} is a {other}; expected a {what} ({self.describe()})")
        return text


class InputFile(_Path):
    """An existing file (not a folder) of one of `formats`."""

    kind = "input file"

    def __call__(self, text: str) -> str:
        return self.existing(text, folder=False)


class InputFolder(_Path):
    """An existing folder of one of `formats`."""

    kind = "input folder"

    def __call__(self, text: str) -> str:
        return self.existing(text, folder=True)


class InputPath(_Path):
    """An existing file or folder of one of `formats`, or one of `names` / `prefixes`."""

    kind = "input path"

    def __call__(self, text: str) -> str:
        if self.special(text):
            return text
        if not os.path.lexists(text):
            raise _refuse(f"no such file or folder: {text!r}" + (
                f" (nor {self.describe().split(' or ', 1)[1]})" if self.names or self.text_items else ""))
        return text


class ConfigArg(InputFile):
    """A named configuration (`mmtp.spec.NAMED_CONFIGS`) or a Config JSON file."""

    kind = "input file"

    def __init__(self) -> None:
        from .config import NAMED_CONFIGS

        super().__init__(("config",), tuple(NAMED_CONFIGS))


class OutputFile(_Path):
    """A file the command writes: in an existing folder, not a folder, ending in one of `suffixes`."""

    kind = "output file"

    def __init__(self, suffixes: tuple[str, ...], formats: tuple[str, ...] = ()) -> None:
        super().__init__(formats)
        self.suffixes = tuple(suffixes)

    def describe(self) -> str:
        return f"an output file ending in {' or '.join(self.suffixes)}"

    def __call__(self, text: str) -> str:
        path = Path(text)
        if path.suffix.lower() not in self.suffixes:
            raise _refuse(f"{text!r}: expected a file name ending in {' or '.join(self.suffixes)} (the format this "
                          f"command writes), got {path.suffix or 'no suffix'!r}")
        if path.is_dir():
            raise _refuse(f"{text!r} is a folder; expected a file name")
        parent = path.parent
        if not parent.is_dir():
            raise _refuse(f"{text!r}: its folder {str(parent)!r} does not exist" if not parent.exists()
                          else f"{text!r}: {str(parent)!r} is not a folder")
        return text


class OutputFolder(_Path):
    """A folder the command fills over time (created if missing); `locked`: it holds
    `mmtp.spec.files.folder_lock` while it writes, so a second writer is refused by name."""

    kind = "output folder"

    def __init__(self, *, locked: bool = True) -> None:
        super().__init__()
        self.locked = locked

    def __call__(self, text: str) -> str:
        path = Path(text)
        if path.exists() and not path.is_dir():
            raise _refuse(f"{text!r} is a file; expected a folder")
        for parent in path.absolute().parents:  # the first existing ancestor must be a folder
            if parent.exists():
                if not parent.is_dir():
                    raise _refuse(f"{text!r}: {str(parent)!r} is a file, not a folder")
                break
        return text


class NewFolder(OutputFolder):
    """A folder the command creates whole: built beside it and renamed into place when complete."""

    kind = "new folder"

    def __init__(self) -> None:
        super().__init__(locked=True)


class Text(Kind):
    """Free text (`what` says which): a name, `module:factory`, a device, a pattern; `pattern`,
    if given, is a regular expression the whole value must match; `example`, a valid value."""

    kind = "text"

    def __init__(self, what: str, pattern: str | None = None, example: str | None = None) -> None:
        self.what, self.pattern, self.example = what, pattern, example

    def describe(self) -> str:
        return self.what

    def __call__(self, text: str) -> str:
        if self.pattern is not None and not re.fullmatch(self.pattern, text):
            raise _refuse(f"expected {self.what}, got {text!r}")
        if not text:
            raise _refuse(f"expected {self.what}, got an empty value")
        return text


class NameList(Kind):
    """Comma-separated names, each one of `choices` (`what` says what they are): a tuple."""

    kind = "names"

    def __init__(self, choices: tuple[str, ...], what: str) -> None:
        self.choices, self.what = tuple(choices), what

    def describe(self) -> str:
        return f"{self.what}, comma-separated: some of {', '.join(self.choices)}"

    def __call__(self, text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in str(text).split(","))
        unknown = [n for n in names if n not in self.choices]
        if not text.strip() or unknown:
            raise _refuse(f"expected {self.describe()}; got {text!r}"
                          + (f" ({', '.join(map(repr, unknown))} unknown)" if text.strip() else ""))
        return names


class IntegerList(Text):
    """Comma-separated integers, each in [low, high]: a tuple."""

    kind = "integers"

    def __init__(self, low: int, high: int, example: str) -> None:
        super().__init__(f"comma-separated integers in {low} .. {high}", r"\s*[0-9]+(\s*,\s*[0-9]+)*\s*", example)
        self.item = Integer(low, high)

    def __call__(self, text: str) -> tuple[int, ...]:
        super().__call__(text)
        try:
            return tuple(self.item(t) for t in text.split(","))
        except argparse.ArgumentTypeError:
            raise _refuse(f"expected {self.what}, got {text!r}") from None


IMPLEMENTATION = Text("a built-in adapter, package.module:factory or exec:COMMAND",
                      r"exec:.+|[A-Za-z_][\w.]*(:[A-Za-z_]\w*)?", "reference")
FACTORY = Text("package.module:factory", r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*", "json:loads")
DEVICE = Text("a torch device: cpu, cuda or cuda:N", r"cpu|cuda(:[0-9]+)?|mps", "cpu")


def kind_of(action: argparse.Action) -> Kind | tuple | None:
    """What an argparse action admits: its `Kind`, its `choices`, or None when it takes no value
    (a switch) or declares nothing (which the tests refuse)."""
    if action.nargs == 0 or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        return None
    if isinstance(action.type, Kind):
        return action.type
    if action.choices is not None and not isinstance(action.choices, dict):
        return tuple(action.choices)
    return None


__all__ = ["COUNT", "ConfigArg", "DEVICE", "FACTORY", "IMPLEMENTATION", "INT64_MAX", "InputFile", "InputFolder",
           "InputPath", "Integer", "IntegerList", "Kind", "NameList", "NewFolder", "OPTIONAL_COUNT", "OPTIONAL_PROCESSES", "OutputFile",
           "OutputFolder", "OPTIONAL_SECONDS", "PROCESSES", "Real", "SECONDS", "SEED", "Text", "kind_of"]

"""A dataset reader: which paths hold one format's items, what each is called, how to load one.

Every format `mmtp.scenes` reads is one `Reader`, defined in the format's own module
(`argoverse2.READER`, `sensor_logs.READER`, `argoverse1.READER`, `synthetic.READER`) and
listed once in `sources.READERS`, the table that `detect`, `discover`, `SourceItem` and
`load_item` read (docs/scenes.md, "Adding a dataset reader"). A reader holds:

    kind          the format's name: what `detect` answers, the first part of each item's key
                  `<kind>-<name>` (the name of its cache file); lowercase letters, digits, "_"
    description   one line, for the command line's help and for errors about unknown paths
    load(item, config, **options) -> Scene
                  `item` a `sources.SourceItem`, `config` the model's `Config` (for the sizes
                  of a generated scene); `options` are `load_item`'s keywords, all passed to
                  every reader, each taking those it uses: `allow_empty_map`, `on_bad_lane`
                  (every reader), `av1_map` (Argoverse 1)
    which paths are its items (at least one of the three):
      file_item(name) -> bool      a file with this name is an item. Judged on the name alone:
                                   a walk over a folder tree decides without a stat, and a
                                   broken link with such a name is an item that fails by name
      folder_item(folder) -> bool  this folder (known to be one) is an item; it may stat or glob
                                   inside the folder, but reads no file
      text_item(text) -> bool      a text that is no path names an item (`synthetic:3`)
    item_path(text) -> str         the path an item is recorded under (`synthetic` -> `synthetic:0`)
    name(path) -> str              the item's name (`path_name`: a file's stem, a folder's name)
    skip_folders                   names of folders holding this format's other files (a sensor
                                   log's `map/`): a walk never searches them for items
    has_future                     False where the source's scenes end at the present (a test
                                   split): its items have no ground-truth future to encode
    check_options(**options)       a run-level check of the options, made once before any item
                                   (`encode_dataset`); None for none

A reader must pickle (module-level functions, no lambdas) to reach worker processes that are
started fresh (`spawn`, `forkserver`) rather than forked.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .scene import Scene

KIND_PATTERN = re.compile(r"[a-z][a-z0-9_]*")


def path_name(path: str) -> str:
    """An item's name from its path: a file's stem, a folder's (or anything else's) name."""
    p = Path(path)
    return p.stem if p.is_file() else p.name


def same_path(text: str) -> str:
    return text


@dataclass(frozen=True)
class Reader:
    """One format's items and their loader; the fields are described in the module docstring."""

    kind: str
    description: str
    load: Callable[..., Scene]
    file_item: Callable[[str], bool] | None = None
    folder_item: Callable[[Path], bool] | None = None
    text_item: Callable[[str], bool] | None = None
    item_path: Callable[[str], str] = same_path
    name: Callable[[str], str] = path_name
    skip_folders: tuple[str, ...] = ()
    has_future: bool = True
    check_options: Callable[..., None] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not KIND_PATTERN.fullmatch(self.kind):
            raise ValueError(f"Reader.kind: expected lowercase letters, digits and '_' (it starts each item's key "
                             f"'<kind>-<name>'), got {self.kind!r}")
        if not isinstance(self.description, str) or not self.description.strip() or "\n" in self.description:
            raise ValueError(f"Reader {self.kind}: expected a one-line description, got {self.description!r}")
        if self.file_item is None and self.folder_item is None and self.text_item is None:
            raise ValueError(f"Reader {self.kind}: give file_item, folder_item or text_item (which paths are items)")
        for field in ("load", "file_item", "folder_item", "text_item", "item_path", "name", "check_options"):
            value = getattr(self, field)
            if value is not None and not callable(value):
                raise ValueError(f"Reader {self.kind}: {field} must be callable, got {value!r}")

    def detect(self, path: str | Path) -> bool:
        """Whether `path` (given by a user: a text, a file or a folder) is one of this reader's items."""
        if self.text_item is not None and self.text_item(str(path)):
            return True
        p = Path(path)
        if self.file_item is not None and self.file_item(p.name) and p.is_file():
            return True
        return self.folder_item is not None and p.is_dir() and self.folder_item(p)

    def summary(self) -> str:
        """`kind (description)`, saying `no future` for a reader whose items have none."""
        return f"{self.kind} ({self.description}{'' if self.has_future else '; no future'})"


__all__ = ["KIND_PATTERN", "Reader", "path_name", "same_path"]

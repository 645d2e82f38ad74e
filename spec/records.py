"""Settings as data: JSON round trips for the frozen dataclasses that configure a run.

`Config` (the model), and the settings of training runs and encodes, are records that
files, checkpoints, caches and reports carry. This mixin gives each of them the same
`to_dict` / `to_json` / `from_dict` / `from_json` / `from_file` / `replace`, with the
same refusals: a JSON value that is not an object, an unknown field, invalid JSON, an
unreadable file, each a ValueError that names the record (and the file).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any


class JsonRecord:
    """Mixin for frozen dataclasses whose fields are JSON values (tuples travel as lists)."""

    FILE_KIND = "file"  # how messages name a file of this record ("config file", "settings file")

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        return {key: list(value) if isinstance(value, tuple) else value for key, value in out.items()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        name = f"{cls.__name__}.from_dict"
        if not isinstance(data, dict):
            raise ValueError(f"{name}: expected a JSON object (a dict), got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{name}: unknown fields {unknown}; known fields are {sorted(known)}")
        return cls(**{key: tuple(value) if isinstance(value, list) else value for key, value in data.items()})

    @classmethod
    def from_json(cls, text: str):
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise ValueError(f"{cls.__name__}.from_json: not valid JSON ({exc})") from None
        return cls.from_dict(data)

    @classmethod
    def from_file(cls, path: str | os.PathLike):
        """A record read from a JSON file; any problem is a ValueError naming the file
        (FileNotFoundError for a missing one)."""
        where = f"{cls.FILE_KIND} {os.fspath(path)!r}"
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise
        except (OSError, UnicodeDecodeError) as exc:  # a folder, no permission, a binary file
            raise ValueError(f"{where}: cannot be read as JSON text ({type(exc).__name__}: {exc})") from None
        try:
            return cls.from_json(text)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{where}: {exc}") from None

    def replace(self, **changes: Any):
        return dataclasses.replace(self, **changes)


__all__ = ["JsonRecord"]

"""The one safe reader of `.npz` files: weights, scene caches and vector sets all go through it.

An `.npz` file is a zip archive of `.npy` members. Reading one can go wrong in more ways
than NumPy names: a torn or byte-flipped archive raises `BadZipFile`, `EOFError`,
`zlib.error` or `OSError`; a member may need pickle; a few hundred kilobytes of compressed
zeros may declare gigabytes. Here every one of those is a `ValueError` that names the file,
nothing is ever unpickled (`allow_pickle=False`), and each member's declared shape and
dtype are read from its `.npy` header *before* any data is inflated, so a caller can refuse
a file by its headers (`check_headers`) without paying for its contents. What is read is
what was written: two members of one name (NumPy would return the last) are refused, and
every member read is read to its end, so that its CRC-32 is checked (`zipfile` checks it
there) and trailing bytes after its array are refused.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Callable, Mapping

import numpy as np

from .files import zip_member_names

# Members larger than this (declared in their headers) are refused before inflation unless
# the caller raises the limit: 2 GiB is far above any weight file (6.3 M float64 = 51 MB)
# or scene cache, and far below what a hostile header could ask for.
DEFAULT_MAX_MEMBER_BYTES = 2 * 1024**3

Header = tuple[tuple[int, ...], np.dtype]


def _fail(what: str, path, problem: str, exc: BaseException | None = None) -> ValueError:
    detail = f" ({type(exc).__name__}: {exc})" if exc is not None else ""
    return ValueError(f"{what}: {os.fspath(path)!r} {problem}{detail}")


def read_headers(archive: zipfile.ZipFile, what: str, path) -> dict[str, Header]:
    """{member name (without .npy): (shape, dtype)} from each member's `.npy` header only."""
    headers: dict[str, Header] = {}
    zip_member_names(archive, f"{what}: {os.fspath(path)!r}")
    for info in archive.infolist():
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        with archive.open(info) as member:
            version = np.lib.format.read_magic(member)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(member)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(member)
        if dtype.hasobject:
            raise _fail(what, path, f"holds an entry that would need pickle ({name!r}, dtype {dtype})")
        headers[name] = (tuple(int(s) for s in shape), dtype)
    return headers


def read_npz(path: str | os.PathLike, what: str = "npz",
             check_headers: Callable[[Mapping[str, Header]], None] | None = None,
             max_member_bytes: int = DEFAULT_MAX_MEMBER_BYTES,
             only: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """Every entry of an `.npz` file as a NumPy array, read with `allow_pickle=False`.

    Args:
        path: the file.
        what: who is reading, for the messages ("load_weights", "cache file", ...).
        check_headers: called with {name: (shape, dtype)} before any member is inflated; it
            raises ValueError to refuse the file (for example, shapes that do not fit a
            configuration).
        max_member_bytes: a member whose header declares more bytes than this is refused.
        only: read just these members (those present); the others are not inflated.

    Raises:
        FileNotFoundError for a missing file; ValueError naming the file for anything else
        (not a zip archive, a damaged member, an entry that needs pickle, too large a member).
    """
    try:
        file = open(path, "rb")  # we own the handle, so a damaged file never leaks it
    except FileNotFoundError:
        raise
    except OSError as exc:  # a directory, no permission, a symlink loop, ...
        raise _fail(what, path, "is not a readable .npz file", exc) from exc
    with file:
        try:
            archive = zipfile.ZipFile(file)
        except Exception as exc:  # BadZipFile, EOFError, OSError, ... on a file that is no archive
            raise _fail(what, path, "is not a readable .npz file", exc) from exc
        with archive:
            try:
                headers = read_headers(archive, what, path)
            except ValueError as exc:
                if str(exc).startswith(f"{what}: "):
                    raise
                raise _fail(what, path, "is truncated or corrupt", exc) from exc
            except Exception as exc:  # any failure to parse a header is the file's fault
                raise _fail(what, path, "is truncated or corrupt", exc) from exc
            if only is not None:
                headers = {n: h for n, h in headers.items() if n in only}
            too_big = [n for n, (shape, dtype) in headers.items()
                       if int(np.prod(shape, dtype=np.float64)) * dtype.itemsize > max_member_bytes]
            if too_big:
                raise _fail(what, path, f"declares entries larger than {max_member_bytes} bytes: {too_big}")
            if check_headers is not None:
                check_headers(headers)
            entries = {}
            for info in archive.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                if only is not None and name not in only:
                    continue
                try:
                    with archive.open(info) as member:
                        entries[name] = np.lib.format.read_array(member, allow_pickle=False)
                        trailing = member.read()  # to the member's end: zipfile checks the CRC-32 there
                except Exception as exc:  # a CRC error, a short member, a bad deflate stream, ...
                    raise _fail(what, path, f"is truncated or corrupt in entry {name!r}", exc) from exc
                if trailing:
                    raise _fail(what, path, f"has {len(trailing)} bytes after the array of entry {name!r}")
            return entries


__all__ = ["DEFAULT_MAX_MEMBER_BYTES", "read_headers", "read_npz"]

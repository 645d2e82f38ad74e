"""Files on disk: what a command writes appears only complete, a folder it fills has one writer,
and what is read is what was written. Every writer and reader of the project goes through this
module (tests/test_invariants_writes.py reads the source of every module to hold it so).

Writing
    atomic_write(path)            a with-block yielding a binary file object: a temporary in the
                                  same folder, flushed and fsynced, renamed onto `path` when the
                                  block ends, and the folder fsynced (the rename survives a power
                                  cut). A block that raises, or a process that is killed, leaves
                                  `path` as it was: the old file, byte for byte, or none.
    atomic_path(path)             the same for writers that need a path (pyarrow, matplotlib,
                                  torch.onnx): yields the temporary's path
    write_bytes / write_text / write_json     the one-call forms
    append_line(path, line)       one line added to a log in one `write` (O_APPEND): whole or absent
    atomic_folder(out)            a new folder built as a temporary beside `out`, renamed into
                                  place when complete (`replace=True`: an existing one swapped out)
    temporary_name(path)          `.<name>.tmp-<host>-<pid>-<token>`: hidden (readers skip names
                                  starting with "."), and traceable to the process writing it
    clean_temporaries(folder)     removes the temporaries of writers that are gone (this host's
                                  whose process is dead, anyone's older than an hour); atomic writes
                                  do it for their own name, so the next run cleans up a killed one

One writer per folder
    folder_lock(folder)           a with-block holding `folder/.mmtp-lock` (an advisory `flock`,
                                  which the kernel drops when its process dies: the lock of a
                                  killed run is taken over by the next one); the holder's pid,
                                  host, command and start time are written inside, so a second
                                  writer is refused naming it (`FolderLocked`, a ValueError)

Reading
    sha256_of(path), check_digest(path, sha256, what)   the digest the project writes beside data
                                  whose container has none (a consolidated folder's .npy files)
    with_digest / check_document_digest   an index or manifest (JSON) carrying the sha256 of its own
                                  canonical content, so that no edit of it passes unseen
    check_zip(path, what)         a zip archive (an .npz, a torch checkpoint) with unique member
                                  names and every member's CRC-32 correct; PyTorch's own reader
                                  checks neither
    read_json(path, what)         one JSON document; a duplicate key, NaN, invalid UTF-8, a folder
                                  are ValueErrors naming the file (and the key)
    check_input(path, what, kind) a path of the wrong kind (a folder where a file is expected) refused

NumPy-free: the standard library only.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import secrets
import shutil
import socket
import sys
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
TEMPORARY = re.compile(r"\.(?P<target>.+)\.tmp-(?:(?P<host>[A-Za-z0-9_]+)-)?(?P<pid>[0-9]+)(?:-(?P<token>[0-9a-f]{8}))?")
"""The name of a temporary: `.<target>.tmp-<host>-<pid>-<token>` (older writers left out the host
or the token)."""
STALE_SECONDS = 3600.0  # a temporary of another host is stale after this long without a write
LOCK_NAME = ".mmtp-lock"


# ---- writing ------------------------------------------------------------------------------------

def temporary_name(path: str | os.PathLike) -> Path:
    """`.<name>.tmp-<host>-<pid>-<token>` beside `path`."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{HOST}-{os.getpid()}-{secrets.token_hex(4)}")


def is_temporary(name: str) -> bool:
    """Whether a file name is one of `temporary_name`'s."""
    return TEMPORARY.fullmatch(name) is not None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):  # another user's process; an absurd pid
        return True
    return True


def _remove(path: str | os.PathLike) -> None:
    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            os.unlink(path)
    except FileNotFoundError:
        pass


def clean_temporaries(folder: str | os.PathLike, target: str | None = None,
                      stale_seconds: float = STALE_SECONDS) -> int:
    """Remove the temporaries in `folder` (of `target` only, if given) whose writer is gone: this
    host's whose process is dead, and any older than `stale_seconds` (another machine writing into
    a shared folder). Temporaries of writers still running are left alone. -> how many were removed."""
    removed, now = 0, time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        match = TEMPORARY.fullmatch(entry.name)
        if not match or (target is not None and match.group("target") != target):
            continue
        pid = int(match.group("pid"))
        mine = match.group("host") in (None, HOST)
        try:
            stale = (mine and pid != os.getpid() and not _pid_alive(pid)) or \
                now - entry.stat(follow_symlinks=False).st_mtime > stale_seconds
        except FileNotFoundError:  # renamed or removed meanwhile by its own writer
            continue
        if stale:
            _remove(entry.path)
            removed += 1
    return removed


def _fsync_folder(folder: str | os.PathLike) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some filesystems cannot fsync a folder
        pass
    finally:
        os.close(fd)


def _named(exc: OSError, path: Path) -> OSError:
    """The same error (errno, type) naming the file being written rather than its temporary."""
    return OSError(exc.errno, exc.strerror or str(exc), os.fspath(path))


def check_output_file(path: str | os.PathLike, what: str = "output") -> Path:
    """A path a file can be written to: not a folder, in an existing folder (ValueError naming it)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {os.fspath(path)!r}: is a folder; expected a file path")
    parent = path.parent
    if not parent.is_dir():
        raise ValueError(f"{what} {os.fspath(path)!r}: its folder {os.fspath(parent)!r} does not exist"
                         if not parent.exists() else
                         f"{what} {os.fspath(path)!r}: {os.fspath(parent)!r} is not a folder")
    return path


def _commit(tmp: Path, path: Path) -> None:
    """fsync the temporary, rename it onto `path`, fsync the folder; an OSError names `path`."""
    try:
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise _named(exc, path) from exc
    _fsync_folder(path.parent)


@contextmanager
def atomic_path(path: str | os.PathLike, *, clean: bool = True, what: str = "output") -> Iterator[Path]:
    """A temporary path in `path`'s folder; when the block ends without an exception the file
    written there is fsynced and renamed onto `path`, else removed. `clean`: first remove the
    temporaries of `path` left by killed writers (set False when writing thousands of files
    into one folder, which its command cleans once)."""
    path = check_output_file(path, what)
    if clean:
        clean_temporaries(path.parent, path.name)
    tmp = temporary_name(path)
    try:
        yield tmp
        if not tmp.is_file():
            raise ValueError(f"{what} {os.fspath(path)!r}: its writer produced no file")
        _commit(tmp, path)
    finally:
        _remove(tmp)  # gone already when committed


@contextmanager
def atomic_write(path: str | os.PathLike, *, clean: bool = True, what: str = "output") -> Iterator[BinaryIO]:
    """A binary file object on a temporary beside `path`, renamed onto `path` when the block
    ends without an exception, removed when it raises."""
    with atomic_path(path, clean=clean, what=what) as tmp:
        with open(tmp, "wb") as f:
            yield f


def write_bytes(path: str | os.PathLike, data: bytes, **options: Any) -> Path:
    with atomic_write(path, **options) as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, **options: Any) -> Path:
    return write_bytes(path, text.encode("utf-8"), **options)


def write_json(path: str | os.PathLike, value: Any, *, indent: int | None = 2, sort_keys: bool = False,
               **options: Any) -> Path:
    """`value` as JSON (no NaN or Infinity, which JSON does not have), with a final newline."""
    text = json.dumps(value, indent=indent, sort_keys=sort_keys, allow_nan=False)
    return write_text(path, text + "\n", **options)


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append one line to a log (JSON lines) in a single `write` with O_APPEND, fsynced: a line
    appears whole or not at all, whatever else appends to the file (another shard, say)."""
    data = (line.rstrip("\n") + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        if os.write(fd, data) != len(data):
            raise OSError(errno.EIO, "a short write", os.fspath(path))
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    for folder, _, names in os.walk(root):
        for name in names:
            try:
                with open(os.path.join(folder, name), "rb+") as f:
                    os.fsync(f.fileno())
            except OSError:
                pass
        _fsync_folder(folder)


@contextmanager
def atomic_folder(out: str | os.PathLike, *, replace: bool = False, what: str = "output folder") -> Iterator[Path]:
    """A new folder `out`, built in a temporary folder beside it (yielded) and renamed into place
    when the block ends without an exception; removed when it raises. An existing `out` is
    refused (ValueError) unless `replace`, when it is swapped out only once the new one is
    complete. While it is built, a second writer of the same `out` is refused by name."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{what} {os.fspath(out)!r}: is a file; expected a folder")
    if out.exists() and not replace:
        raise ValueError(f"{what} {os.fspath(out)!r}: already exists; write into a new folder")
    parent = out.parent
    if not parent.is_dir():
        raise ValueError(f"{what} {os.fspath(out)!r}: its folder {os.fspath(parent)!r} does not exist")
    with new_folder_lock(out, what=what):
        clean_temporaries(parent, out.name)
        tmp = temporary_name(out)
        tmp.mkdir()
        try:
            yield tmp
            _fsync_tree(tmp)
            _install_folder(tmp, out, replace, what)
        finally:
            _remove(tmp)  # gone already when installed


def _install_folder(tmp: Path, out: Path, replace: bool, what: str) -> None:
    """Rename the complete folder `tmp` onto `out` (swapping an existing one out with `replace`)."""
    old = None
    try:
        if out.exists():
            if not replace:
                raise ValueError(f"{what} {os.fspath(out)!r}: created meanwhile by another process")
            old = temporary_name(out)
            os.rename(out, old)
        os.rename(tmp, out)
    except OSError as exc:
        if old is not None and not out.exists():
            os.rename(old, out)  # the old folder back in place
            old = None
        raise _named(exc, out) from exc
    finally:
        if old is not None and out.exists():
            _remove(old)
    _fsync_folder(out.parent)


# ---- one writer per folder ----------------------------------------------------------------------

class FolderLocked(ValueError):
    """A folder another process is writing into; the message names that process."""


def new_folder_lock(out: str | os.PathLike, what: str = "output folder"):
    """The lock `atomic_folder` holds while it builds `out`: `.<name>.lock` beside it."""
    out = Path(out)
    return folder_lock(out.parent, name=f".{out.name}.lock", what=what, remove=True)


def _process_start(pid: int) -> str | None:
    """The start time of a process (Linux: /proc/<pid>/stat field 22), to tell a reused pid."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[19].decode()
    except (OSError, IndexError):
        return None


def _holder_record() -> dict[str, Any]:
    command = " ".join([Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python", *sys.argv[1:]])
    return {"pid": os.getpid(), "host": HOST, "command": command[:300], "process_start": _process_start(os.getpid()),
            "since": time.strftime("%Y-%m-%d %H:%M:%S %z")}


def _read_holder(path: Path) -> dict[str, Any] | None:
    for _ in range(20):  # a holder writes its record just after it takes the lock
        try:
            holder = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(holder, dict) and "pid" in holder:
                return holder
        except (OSError, ValueError):
            pass
        time.sleep(0.01)
    return None


def _describe(holder: dict[str, Any] | None) -> str:
    if not holder:
        return "another process"
    return (f"pid {holder.get('pid')} on {holder.get('host')} (`{holder.get('command')}`, since "
            f"{holder.get('since')})")


def _holder_alive(holder: dict[str, Any] | None) -> bool:
    """Whether the process a lock record names still runs (no flock: the fallback's test)."""
    if not holder or holder.get("host") != HOST or not isinstance(holder.get("pid"), int):
        return bool(holder)  # another host's lock: assumed alive
    pid = holder["pid"]
    if not _pid_alive(pid):
        return False
    started = holder.get("process_start")
    return started is None or _process_start(pid) in (None, started)  # a reused pid is another process


class Lock:
    """A held folder lock: `path`, and `took_over`, the record of a dead holder it replaced (or None)."""

    def __init__(self, path: Path, took_over: dict[str, Any] | None) -> None:
        self.path, self.took_over = path, took_over


@contextmanager
def folder_lock(folder: str | os.PathLike, *, name: str = LOCK_NAME, shared: bool = False,
                what: str = "output folder", remove: bool = False) -> Iterator[Lock]:
    """Hold `folder/<name>` for the block (the folder is created if missing).

    Exclusive by default; `shared=True` admits other shared holders (the shards of one encode)
    and refuses an exclusive one. A lock held by a live process is `FolderLocked`, naming the
    holder (pid, host, command, start); the lock of a process that died is taken over (the
    kernel released its flock), and `Lock.took_over` records whose it was. `remove`: delete the
    lock file afterwards (for locks beside a folder rather than inside it).
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{what} {os.fspath(folder)!r}: is a file; expected a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{what} {os.fspath(folder)!r}: cannot be created ({exc.strerror or exc})") from None
    path = folder / name
    try:
        import fcntl
    except ImportError:  # not POSIX: an exclusive create, with the holder's pid checked
        fcntl = None
    if fcntl is None:
        with _exclusive_file_lock(path, what, folder) as lock:
            yield lock
        return
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ValueError(f"{what} {os.fspath(folder)!r}: cannot create its lock {name} ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise ValueError(f"{what} {os.fspath(folder)!r}: cannot lock {name} ({exc.strerror or exc})") from None
            raise FolderLocked(f"{what} {os.fspath(folder)!r}: in use by {_describe(_read_holder(path))}; "
                               f"wait for it to finish, or write into another folder") from None
        previous = _read_holder_once(fd)
        took_over = previous if previous and previous.get("pid") != os.getpid() and not shared else None
        if not shared or not previous:
            _write_holder(fd)
        try:
            yield Lock(path, took_over)
        finally:
            if not shared:  # a record left behind means its holder died holding the lock
                os.ftruncate(fd, 0)
            if remove:
                try:
                    os.unlink(path)
                except OSError:
                    pass
    finally:
        os.close(fd)  # releases the flock


def _read_holder_once(fd: int) -> dict[str, Any] | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 65536)
        holder = json.loads(data.decode("utf-8")) if data else None
        return holder if isinstance(holder, dict) else None
    except (OSError, ValueError):
        return None


def _write_holder(fd: int) -> None:
    data = json.dumps(_holder_record()).encode("utf-8")
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, data)


@contextmanager
def _exclusive_file_lock(path: Path, what: str, folder: Path) -> Iterator[Lock]:
    took_over = None
    for _ in range(2):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            break
        except FileExistsError:
            holder = _read_holder(path)
            if _holder_alive(holder):
                raise FolderLocked(f"{what} {os.fspath(folder)!r}: in use by {_describe(holder)}; wait for it to "
                                   f"finish, or write into another folder") from None
            took_over = holder
            _remove(path)
    else:
        raise FolderLocked(f"{what} {os.fspath(folder)!r}: its lock is being taken by another process")
    try:
        _write_holder(fd)
        yield Lock(path, took_over)
    finally:
        os.close(fd)
        _remove(path)


# ---- reading ------------------------------------------------------------------------------------

def sha256_of(path: str | os.PathLike) -> str:
    """The hex sha256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_digest(path: str | os.PathLike, sha256: Any, what: str, size: Any = None) -> None:
    """Refuse a file whose size or sha256 is not the one written beside it (ValueError naming it)."""
    where = f"{what} {os.fspath(path)!r}"
    if not isinstance(sha256, str) or not re.fullmatch(r"[0-9a-f]{64}", sha256):
        raise ValueError(f"{where}: no valid sha256 recorded for it (got {sha256!r})")
    try:
        actual_size = os.stat(path).st_size
    except FileNotFoundError:
        raise ValueError(f"{where}: missing") from None
    if size is not None and actual_size != size:
        raise ValueError(f"{where}: {actual_size} bytes, {size} recorded; it is not the file that was written")
    actual = sha256_of(path)
    if actual != sha256:
        raise ValueError(f"{where}: sha256 {actual} differs from the recorded {sha256}; it is not the file that "
                         f"was written")


def document_digest(document: dict[str, Any], key: str) -> str:
    """The sha256 of a JSON document without its field `key`, serialised canonically (keys sorted,
    no spaces, ASCII, no NaN): what `with_digest` records and `check_document_digest` verifies."""
    body = {k: v for k, v in document.items() if k != key}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def with_digest(document: dict[str, Any], key: str) -> dict[str, Any]:
    """`document` with `key` set to its own digest (`document_digest`): an index or manifest that
    carries the checksum its JSON container does not have."""
    return {**{k: v for k, v in document.items() if k != key}, key: document_digest(document, key)}


def check_document_digest(document: dict[str, Any], key: str, where: str) -> None:
    """Refuse a document whose field `key` is not the digest of the rest (ValueError naming `where`):
    a changed digit, a dropped entry, an edited name."""
    recorded = document.get(key)
    if not isinstance(recorded, str):
        raise ValueError(f"{where}: has no {key!r} (the digest of its own content)")
    actual = document_digest(document, key)
    if actual != recorded:
        raise ValueError(f"{where}: its content does not match its {key!r} ({actual} computed, {recorded} "
                         f"recorded); it is not the document that was written")


def zip_member_names(archive: zipfile.ZipFile, where: str) -> list[str]:
    """The member names of an open archive, refusing duplicates (a reader would see only one)."""
    names = [info.filename for info in archive.infolist()]
    if len(set(names)) != len(names):
        seen: set[str] = set()
        twice = sorted({n for n in names if n in seen or seen.add(n)})
        raise ValueError(f"{where}: holds {len(names) - len(set(names))} duplicate member name(s) {twice[:5]}; "
                         f"a reader would see only one of each")
    return names


def check_zip(path: str | os.PathLike, what: str) -> None:
    """A readable zip archive whose member names are unique and whose members all match their
    CRC-32 (every byte read once). ValueError naming the file (and the member) otherwise."""
    where = f"{what} {os.fspath(path)!r}"
    try:
        with open(path, "rb") as file, zipfile.ZipFile(file) as archive:
            zip_member_names(archive, where)
            for info in archive.infolist():
                try:
                    with archive.open(info) as member:
                        while member.read(1 << 20):
                            pass
                except Exception as exc:  # BadZipFile (a CRC), zlib.error, EOFError, ...
                    raise ValueError(f"{where}: member {info.filename!r} is damaged ({type(exc).__name__}: "
                                     f"{exc})") from None
    except FileNotFoundError:
        raise
    except ValueError:
        raise
    except Exception as exc:  # not an archive, truncated, a folder
        raise ValueError(f"{where}: not a readable zip archive ({type(exc).__name__}: {exc})") from None


def _no_duplicates(where: str):
    def pairs(items):
        out: dict[str, Any] = {}
        for key, value in items:
            if key in out:
                raise ValueError(f"{where}: key {key!r} appears twice in one object")
            out[key] = value
        return out
    return pairs


def _no_constant(where: str):
    def constant(name):
        raise ValueError(f"{where}: {name} is not a JSON number")
    return constant


def parse_json(text: str | bytes, where: str, *, allow_nan: bool = False) -> Any:
    """One JSON document; a syntax error, a duplicate key, NaN or Infinity (unless `allow_nan`),
    nesting too deep, invalid UTF-8 are ValueErrors beginning with `where`."""
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        return json.loads(text, object_pairs_hook=_no_duplicates(where),
                          **({} if allow_nan else {"parse_constant": _no_constant(where)}))
    except ValueError as exc:
        if str(exc).startswith(where):
            raise
        raise ValueError(f"{where}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ValueError(f"{where}: nested too deeply to be read") from None


def read_json(path: str | os.PathLike, what: str = "JSON file", *, kind: type | None = dict,
              max_bytes: int = 256 * 1024**2, allow_nan: bool = False) -> Any:
    """The JSON document in `path` (`kind`: the type it must be). FileNotFoundError for a missing
    file; ValueError naming the file for a folder, an unreadable file, invalid JSON, a duplicate
    key, NaN or Infinity, a document of another type."""
    where = f"{what} {os.fspath(path)!r}"
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{where}: no such file")
    if path.is_dir():
        raise ValueError(f"{where}: is a folder; expected a JSON file")
    try:
        if path.stat().st_size > max_bytes:
            raise ValueError(f"{where}: larger than {max_bytes} bytes")
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{where}: cannot be read ({exc.strerror or exc})") from None
    value = parse_json(data, where, allow_nan=allow_nan)
    if kind is not None and not isinstance(value, kind):
        raise ValueError(f"{where}: expected a JSON {'object' if kind is dict else kind.__name__}, got "
                         f"{type(value).__name__}")
    return value


INPUT_KINDS = ("file", "folder", "any")


def check_input(path: str | os.PathLike, what: str, kind: str = "file") -> Path:
    """An existing path of the right kind: FileNotFoundError for a missing one, ValueError naming
    it for a folder where a file is expected and the reverse."""
    if kind not in INPUT_KINDS:
        raise ValueError(f"check_input: kind must be one of {INPUT_KINDS}, got {kind!r}")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} {os.fspath(path)!r}: no such {'path' if kind == 'any' else kind}")
    if kind == "file" and path.is_dir():
        raise ValueError(f"{what} {os.fspath(path)!r}: is a folder; expected a file")
    if kind == "folder" and not path.is_dir():
        raise ValueError(f"{what} {os.fspath(path)!r}: is a file; expected a folder")
    return path


def buffer_of(write) -> bytes:
    """The bytes `write(file)` writes into a file object (for writers that need one in memory)."""
    buffer = io.BytesIO()
    write(buffer)
    return buffer.getvalue()


__all__ = ["FolderLocked", "HOST", "append_line", "INPUT_KINDS", "LOCK_NAME", "Lock", "STALE_SECONDS", "TEMPORARY", "atomic_folder",
           "atomic_path", "atomic_write", "buffer_of", "check_digest", "check_input", "check_output_file",
           "check_document_digest", "check_zip", "clean_temporaries", "document_digest", "folder_lock", "is_temporary", "new_folder_lock", "parse_json", "read_json", "sha256_of",
           "temporary_name", "with_digest", "write_bytes", "write_json", "write_text", "zip_member_names"]

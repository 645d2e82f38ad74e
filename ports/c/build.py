"""Build the C port with the system's C compiler.

    python -m mmtp.ports.c.build            build if needed, print the binary's path
    python -m mmtp.ports.c.build --force    rebuild

    from mmtp.ports.c.build import build
    binary = build()                        # pathlib.Path of mmtp-c-port

The compiler is `$CC`, else `cc`; the flags and the source files are the Makefile's
(`CFLAGS`, `SOURCES`: written there only, read here), `$CFLAGS` overriding the flags as it
does for `make`. The binary is written to `$MMTP_C_PORT_DIR` when that is set, else to
`build/mmtp-c-port` beside the sources (where `make` writes it) when that folder is
writable, else to `~/.cache/mmtp/c-port`. It is
rebuilt only when the sources, the flags or the compiler change (a stamp file holds their
sha256); a build is written to a temporary name and moved into place, so a reader never
sees half a binary.
"""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from mmtp.spec.files import write_text

SOURCE_DIR = Path(__file__).resolve().parent
BINARY = "mmtp-c-port"


class BuildError(RuntimeError):
    """No C compiler, or the compiler refused the sources (its output is in the message)."""


def makefile_variable(name: str, makefile: Path = SOURCE_DIR / "Makefile") -> list[str]:
    """A variable of the Makefile (`NAME = ...` or `NAME ?= ...`), split into words."""
    for line in makefile.read_text(encoding="utf-8").splitlines():
        match = re.match(rf"^{name}\s*\??=\s*(.*)$", line)
        if match:
            return shlex.split(match.group(1))
    raise BuildError(f"{makefile}: no {name} variable")


def compiler() -> list[str]:
    """The compiler command: `$CC` (split as a shell would), else `cc`, which must be on the PATH."""
    command = shlex.split(os.environ.get("CC", "")) or ["cc"]
    if shutil.which(command[0]) is None:
        raise BuildError(f"no C compiler: {command[0]!r} is not on the PATH (install one, or set CC)")
    return command


def flags() -> list[str]:
    return shlex.split(os.environ["CFLAGS"]) if os.environ.get("CFLAGS") else makefile_variable("CFLAGS")


def _default_directory() -> Path:
    local = SOURCE_DIR / "build"
    try:
        local.mkdir(exist_ok=True)
        if os.access(local, os.W_OK):
            return local
    except OSError:
        pass
    return Path.home() / ".cache" / "mmtp" / "c-port"


def _fingerprint(cc: list[str], cflags: list[str], sources: list[Path]) -> str:
    digest = hashlib.sha256()
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    for part in (shlex.join(cc), version, shlex.join(cflags)):
        digest.update(part.encode() + b"\0")
    for path in sorted(sources + list(SOURCE_DIR.glob("*.h"))):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def build(directory: str | os.PathLike | None = None, force: bool = False) -> Path:
    """The C port's binary, compiled here if it is missing or out of date; its path."""
    out_dir = Path(directory) if directory is not None else (
        Path(os.environ["MMTP_C_PORT_DIR"]) if os.environ.get("MMTP_C_PORT_DIR") else _default_directory())
    out_dir.mkdir(parents=True, exist_ok=True)
    cc, cflags = compiler(), flags()
    sources = [SOURCE_DIR / name for name in makefile_variable("SOURCES")]
    binary, stamp = out_dir / BINARY, out_dir / (BINARY + ".stamp")
    fingerprint = _fingerprint(cc, cflags, sources)
    if not force and binary.is_file() and stamp.is_file() and stamp.read_text().strip() == fingerprint:
        return binary
    handle, temporary = tempfile.mkstemp(prefix=BINARY + ".", dir=out_dir)
    os.close(handle)
    command = [*cc, *cflags, "-o", temporary, *map(str, sources), "-lm"]
    try:
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise BuildError(f"{shlex.join(command)} failed (exit {done.returncode}):\n{done.stderr.strip()}")
        os.chmod(temporary, 0o755)
        os.replace(temporary, binary)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    write_text(stamp, fingerprint + "\n")  # atomic: a killed build leaves no half stamp
    return binary


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args not in ([], ["--force"]):
        print("usage: python -m mmtp.ports.c.build [--force]", file=sys.stderr)
        return 2
    try:
        print(build(force=args == ["--force"]))
    except BuildError as exc:
        print(f"mmtp.ports.c.build: {exc}", file=sys.stderr)
        return 1
    return 0


__all__ = ["BINARY", "BuildError", "SOURCE_DIR", "build", "compiler", "flags", "makefile_variable"]

if __name__ == "__main__":
    raise SystemExit(main())

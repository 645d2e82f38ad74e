"""Another revision of the package, importable beside this one: `mmtp bench --baseline REV`.

    root, commit = import_root("main", scratch)     # `git archive` of REV under scratch, and
                                                    # an import root whose `mmtp` is that code
    run_part_at(root, name, options)               # one bench part with that code

A change is measured against its base in the same run this way (`mmtp bench --baseline REV`
times the parts of `BASELINE_PARTS` with both codes, alternately), rather than against a
figure from another run on a machine whose speed drifts.

The package installs its top-level folders as sub-packages of `mmtp` (pyproject.toml,
[tool.setuptools.package-dir]); the import root rebuilds that layout from REV's own mapping
with symbolic links, so REV's code runs unchanged. The part runs in a subprocess whose
working folder is the scratch folder and whose PYTHONPATH starts with the root, so neither
this checkout nor its editable install shadows it. Needs a git checkout (the repository this
module sits in) and REV's benchmarks having the part.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import tarfile
import time
from pathlib import Path
from typing import Any

# The parts timed with the baseline's code too: every figure a target of `report.targets` reads.
BASELINE_PARTS = ("forward.torch_fast", "forward.torch_compiled", "latency.torch_fast", "latency.torch_compiled",
                  "train_step", "encode.scenario", "suite.torch.ci", "suite.onnx.ci")


def repository() -> Path:
    """The git checkout this module is part of."""
    here = Path(__file__).resolve().parent
    for folder in (here, *here.parents):
        if (folder / ".git").exists():
            return folder
    raise ValueError(f"--baseline: {here} is not inside a git checkout (install the package in editable mode "
                     "from a clone)")


def _package_dirs(pyproject: str) -> dict[str, str]:
    """[tool.setuptools.package-dir] of a pyproject.toml: {package: folder}."""
    try:
        import tomllib

        return dict(tomllib.loads(pyproject)["tool"]["setuptools"]["package-dir"])
    except ModuleNotFoundError:  # Python 3.10: the table is flat "package" = "folder" lines
        section = pyproject.split("[tool.setuptools.package-dir]", 1)[1].split("\n[", 1)[0]
        return dict(re.findall(r'^\s*"([^"]+)"\s*=\s*"([^"]+)"', section, flags=re.M))


def import_root(revision: str, scratch: Path) -> tuple[Path, str]:
    """Export `revision` into scratch/src and build scratch/root/mmtp from its package mapping.
    Returns (root to put first on PYTHONPATH, the full commit hash)."""
    repo = repository()
    try:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", f"{revision}^{{commit}}"],
                                capture_output=True, text=True, check=True).stdout.strip()
        archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit],
                                 capture_output=True, check=True).stdout
    except subprocess.CalledProcessError as exc:
        stderr = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else exc.stderr or ""
        raise ValueError(f"--baseline {revision!r}: not a revision of {repo}: {stderr.strip()}") from None
    src, root = scratch / "src", scratch / "root"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        try:
            tar.extractall(src, filter="data")
        except TypeError:  # a Python without extraction filters (our own archive: trusted)
            tar.extractall(src)
    mapping = _package_dirs((src / "pyproject.toml").read_text())
    if "mmtp" not in mapping:
        raise ValueError(f"--baseline {revision!r}: its pyproject.toml maps no `mmtp` package")
    package = root / "mmtp"
    package.mkdir(parents=True)
    for entry in (src / mapping["mmtp"]).iterdir():
        (package / entry.name).symlink_to(entry)
    for name, folder in sorted(mapping.items()):
        if name != "mmtp":
            link = root / Path(*name.split("."))
            link.parent.mkdir(parents=True, exist_ok=True)
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(src / folder, target_is_directory=True)
    return root, commit


def environment(root: Path) -> dict[str, str]:
    """This process's environment with `root` first on PYTHONPATH."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), *filter(None, [os.environ.get("PYTHONPATH")])])}


def run_part_at(root: Path, name: str, options: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """One part of `mmtp.benchmarks.parts` with the code under `root`, in its own process
    (working folder: root's parent, so that no checkout in the current folder shadows it)."""
    env = environment(root)
    command = [sys.executable, "-m", "mmtp.benchmarks.parts", name, json.dumps(options)]
    start = time.perf_counter()
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s, cwd=root.parent, env=env)
    except subprocess.TimeoutExpired:
        return {"status": "error", "reason": f"timed out after {timeout_s:.0f} s", "part_s": time.perf_counter() - start}
    lines = done.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        return {"status": "error", "reason": f"the part's process exited {done.returncode}: {done.stderr.strip()[-300:]}",
                "part_s": time.perf_counter() - start}

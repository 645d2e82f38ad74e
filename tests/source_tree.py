"""The repository's folders and the packages they install as, read from pyproject.toml.

`[tool.setuptools.package-dir]` is the one place the mapping is written; the tests that
walk the source (import directions, the package list, the single-definition scans) read it
from there instead of keeping a copy.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def package_folders() -> dict[str, str]:
    """{folder at the repository root: the package it installs as}, in pyproject's order."""
    mapping = PYPROJECT["tool"]["setuptools"]["package-dir"]
    return {folder: package for package, folder in mapping.items()}


def declared_packages() -> set[str]:
    return set(PYPROJECT["tool"]["setuptools"]["packages"])


FOLDERS = package_folders()


def module_name(path: Path) -> str:
    """The dotted module name a source file installs as."""
    folder = path.relative_to(ROOT).parts[0]
    rel = path.relative_to(ROOT / folder).with_suffix("").parts
    if rel[-1] == "__init__":
        rel = rel[:-1]
    return ".".join((FOLDERS[folder], *rel))


def project_modules() -> dict[str, Path]:
    """Every installed module of the project: {dotted name: source file}."""
    out = {}
    for folder in FOLDERS:
        for path in (ROOT / folder).rglob("*.py"):
            if "__pycache__" not in path.parts:
                out[module_name(path)] = path
    return out


def string_constants(path: Path) -> list[tuple[int, str]]:
    """(line, value) of every string literal in a file (f-string pieces included, docstrings not)."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docstrings.add(id(first.value))
    return [(node.lineno, node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings]

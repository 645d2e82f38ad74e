"""Import directions, enforced: the contract below everything, the implementations as peers.

Every `import` and `from ... import` in every module is read from the source (module level
and inside functions alike, so a lazy import cannot hide an arrow), resolved to an absolute
module name, and checked against the layers below (an equivalent of import-linter's layers
and forbidden contracts, written out so that it needs no tool and reads the folder mapping
of pyproject.toml through `tests/source_tree.py`).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from source_tree import project_modules

STDLIB = set(sys.stdlib_module_names) | {"__future__"}


def imports_of(name: str, path: Path) -> set[str]:
    """Absolute names of every module `path` imports, anywhere in the file."""
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module or ""
            else:
                parts = name.split(".")
                parts = parts if is_package else parts[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return found


def within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


MODULES = project_modules()
IMPORTS = {name: imports_of(name, path) for name, path in MODULES.items()}


def offending(package: str, allowed) -> list[str]:
    """Imports from modules of `package` that `allowed(imported)` refuses, as 'module -> import'."""
    bad = []
    for name, imported in IMPORTS.items():
        if within(name, package):
            bad += [f"{name} -> {m}" for m in sorted(imported)
                    if (within(m, "mmtp") or m.split(".")[0] not in STDLIB) and not allowed(m)
                    and not (within(m, "mmtp") and not any(within(m, p) for p in MODULES))]
    return bad


def test_the_scan_sees_the_whole_project():
    assert "mmtp.spec.batch" in MODULES and "mmtp.reference.model.forward" in MODULES
    assert "mmtp.torch_impl.model.transformer" in MODULES and "mmtp.conformance.runner" in MODULES
    assert "mmtp.spec" in IMPORTS["mmtp.reference.model.forward"]  # a real arrow is found
    # relative imports resolve: torch_impl/model/transformer.py's `from ..layers import ...`
    assert "mmtp.torch_impl.layers" in IMPORTS["mmtp.torch_impl.model.transformer"]


def test_the_contract_imports_numpy_and_itself_only():
    assert offending("mmtp.spec", lambda m: within(m, "numpy") or within(m, "mmtp.spec")) == []


def test_the_reference_imports_numpy_and_the_contract_only():
    allowed = ("numpy", "mmtp.spec", "mmtp.reference")
    assert offending("mmtp.reference", lambda m: any(within(m, p) for p in allowed)) == []


@pytest.mark.parametrize("package, forbidden", [
    ("mmtp.torch_impl", ("mmtp.reference", "mmtp.conformance", "mmtp.scenes.cli")),
    ("mmtp.scenes", ("mmtp.reference", "mmtp.torch_impl", "mmtp.conformance")),
    ("mmtp.ports", ("mmtp.reference", "mmtp.conformance")),
])
def test_implementations_are_peers(package, forbidden):
    """The production model, the data pipeline and the ports build on the contract, never on
    the oracle they are checked against (nor on the suite that checks them)."""
    assert offending(package, lambda m: not any(within(m, p) for p in forbidden)) == []


def test_only_the_suites_adapters_import_an_implementation():
    """The suite's checks see an implementation only through the adapter protocol."""
    implementations = ("mmtp.torch_impl", "mmtp.ports")
    bad = [f"{name} -> {m}" for name, imported in IMPORTS.items()
           if within(name, "mmtp.conformance") and not within(name, "mmtp.conformance.adapters")
           and not within(name, "mmtp.conformance.vectors")
           for m in imported if any(within(m, p) for p in implementations)]
    assert bad == []


def test_nothing_below_the_command_line_imports_the_glue_above_it():
    """`mmtp.cli`, `mmtp.params`, `mmtp.demo`, the benchmarks and the figures sit on top."""
    glue = ("mmtp.cli", "mmtp.params", "mmtp.demo", "mmtp.benchmarks")
    lower = ("mmtp.spec", "mmtp.reference", "mmtp.torch_impl", "mmtp.conformance", "mmtp.scenes")
    bad = [f"{name} -> {m}" for name, imported in IMPORTS.items() if any(within(name, p) for p in lower)
           for m in imported if any(within(m, g) for g in glue)]
    assert bad == []

"""Under mutation testing only (`python tests/mutation.py`, mutmut): import `mmtp.*` from the
mutated copy of the tree.

mutmut copies the folders into `mutants/` and runs the tests there; the editable install maps
`mmtp.spec` and the other sub-packages to the original folders (pyproject's package-dir), so
without this the tests would import the unmutated code. mutmut also names a mutant by its file's
path (`reference/loss.py` -> `reference.loss`) and switches it on by comparing that with its
functions' `__module__`, so the modules it mutates are executed under that name (and reachable
as it in `sys.modules`). Outside a mutmut run nothing here does anything.
"""

from __future__ import annotations

import fnmatch
import importlib.machinery
import importlib.util
import sys
from pathlib import Path


class _AsMutmutNamesIt(importlib.machinery.SourceFileLoader):
    """Executes a mutated module under its path's dotted name, then gives it back its own."""

    def __init__(self, fullname: str, path: str, path_name: str):
        super().__init__(fullname, path)
        self.path_name = path_name

    def exec_module(self, module) -> None:
        code = self.get_code(self.name)
        module.__name__ = self.path_name  # what its functions' and classes' __module__ become
        sys.modules[self.path_name] = module
        try:
            exec(code, module.__dict__)
        finally:
            module.__name__ = self.name


class _MutatedTree:
    """A meta path finder: `mmtp` and `mmtp.*` from the folders beside this tests/ folder."""

    def __init__(self, root: Path, mapping: dict[str, str], mutated: list[str]):
        self.root, self.mapping, self.mutated = root, mapping, mutated

    def find_spec(self, fullname, path=None, target=None):
        parts = fullname.split(".")
        for cut in range(len(parts), 0, -1):
            folder = self.mapping.get(".".join(parts[:cut]))
            if folder is not None:
                break
        else:
            return None
        base = self.root.joinpath(folder, *parts[cut:])
        if (base / "__init__.py").exists():
            init = base / "__init__.py"
            return importlib.util.spec_from_file_location(fullname, init, submodule_search_locations=[str(base)])
        file = base.with_suffix(".py")
        if not file.exists():
            return None
        relative = file.relative_to(self.root).as_posix()
        if any(fnmatch.fnmatch(relative, pattern) for pattern in self.mutated):
            path_name = relative[:-3].replace("/", ".")
            return importlib.util.spec_from_file_location(fullname, file,
                                                          loader=_AsMutmutNamesIt(fullname, str(file), path_name))
        return importlib.util.spec_from_file_location(fullname, file)


def _install() -> None:
    import tomllib

    root = Path(__file__).resolve().parents[1]
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    mapping = pyproject["tool"]["setuptools"]["package-dir"]
    if any(type(finder).__name__ == "_MutatedTree" for finder in sys.meta_path):
        return  # pytest runs again in the same process (mutmut's stats, then its clean run)
    if "mmtp" in sys.modules:
        raise RuntimeError("mmtp was imported before the mutated tree could be installed")
    sys.meta_path.insert(0, _MutatedTree(root, mapping, pyproject["tool"]["mutmut"]["only_mutate"]))


if "mutmut" in sys.modules and Path(__file__).resolve().parents[1].name == "mutants":
    _install()

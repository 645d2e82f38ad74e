"""Under mutation testing only (`python tests/mutation.py`, mutmut): import `mmtp.*` from the
mutated copy of the tree.

mutmut copies the folders into `mutants/` and runs the tests there; the editable install maps
`mmtp.spec` and the other sub-packages to the original folders (pyproject's package-dir), so
without this the tests would import the unmutated code. Outside a mutmut run nothing here does
anything.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path


class _MutatedTree:
    """A meta path finder: `mmtp` and `mmtp.<package>` from the folders beside this tests/ folder."""

    def __init__(self, root: Path, mapping: dict[str, str]):
        self.root, self.mapping = root, mapping

    def find_spec(self, fullname, path=None, target=None):
        folder = self.mapping.get(fullname)
        if folder is None:
            return None
        init = self.root / folder / "__init__.py"
        return importlib.util.spec_from_file_location(fullname, init, submodule_search_locations=[str(init.parent)])


def _install() -> None:
    import tomllib

    root = Path(__file__).resolve().parents[1]
    mapping = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    if any(name == "mmtp" or name.startswith("mmtp.") for name in sys.modules):
        raise RuntimeError("mmtp was imported before the mutated tree could be installed")
    sys.meta_path.insert(0, _MutatedTree(root, mapping))


if "mutmut" in sys.modules and Path(__file__).resolve().parents[1].name == "mutants":
    _install()

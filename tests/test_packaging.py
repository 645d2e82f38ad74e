"""Every package folder of the project is installed (pyproject's explicit package list)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"mmtp": "mmtp", "reference": "mmtp.reference", "torch_impl": "mmtp.torch_impl",
           "conformance": "mmtp.conformance", "scenes": "mmtp.scenes", "ports": "mmtp.ports", "viz": "mmtp.viz",
           "benchmarks": "mmtp.benchmarks"}


def declared_packages() -> set[str]:
    text = (ROOT / "pyproject.toml").read_text()
    block = re.search(r"^packages = \[(.*?)\]", text, re.S | re.M).group(1)
    return set(re.findall(r'"([\w.]+)"', block))


def test_every_package_folder_is_listed_in_pyproject():
    found = set()
    for folder, dotted in FOLDERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((dotted, *rel)))
    declared = declared_packages()
    assert found - declared == set(), f"package folders missing from pyproject's packages: {sorted(found - declared)}"
    assert declared - found == set(), f"pyproject lists packages with no folder: {sorted(declared - found)}"

"""Every package folder of the project is installed (pyproject's explicit package list)."""

from source_tree import FOLDERS, ROOT, declared_packages


def test_every_package_folder_is_listed_in_pyproject():
    found = set()
    for folder, dotted in FOLDERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((dotted, *rel)))
    declared = declared_packages()
    assert found - declared == set(), f"package folders missing from pyproject's packages: {sorted(found - declared)}"
    assert declared - found == set(), f"pyproject lists packages with no folder: {sorted(declared - found)}"

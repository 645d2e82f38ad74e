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


SHADOWED = """
import sys
# as with mmtp installed as a wheel (or not at all): no editable install's finder to map mmtp.spec -> spec/
sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
import mmtp.spec, mmtp.reference
print(mmtp.__file__, mmtp.spec.__file__, mmtp.reference.__file__, sep="\\n")
"""


def test_the_sub_packages_import_from_a_checkouts_root_without_an_editable_install():
    """From the root, ./mmtp shadows any installed mmtp; its sub-packages are its siblings
    (spec/, reference/, ...), which mmtp/__init__.py adds to its path in a checkout only."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", SHADOWED], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(ROOT / "mmtp" / "__init__.py"), str(ROOT / "spec" / "__init__.py"),
                                   str(ROOT / "reference" / "__init__.py")]

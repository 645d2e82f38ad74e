"""mmtp: the multi-modal Transformer motion predictor of Huang, Mo and Lv (ICRA 2022).

Sub-packages (each a folder at the repository root), bottom-up:

- ``mmtp.spec``       -- the contract: configuration, schema, batch checks, canonical weights.
- ``mmtp.reference``  -- the NumPy reference: every layer, the forward pass, loss and metrics.
- ``mmtp.torch_impl`` -- the production PyTorch model.
- ``mmtp.conformance`` -- the property-based suite any implementation is put through.
- ``mmtp.scenes``     -- dataset readers, scene encoding and synthetic scenes.
- ``mmtp.ports``, ``mmtp.viz``, ``mmtp.benchmarks`` -- exports, figures, measurements.

This folder, ``mmtp/``, holds only the command line on top of them.

Importing ``mmtp`` imports none of them (and never torch).

Run from a checkout's root, Python finds this folder (``./mmtp``) before any installed copy of
the package, and the sub-packages are its siblings, not its children: the checkout's root is
then added to this package's path, so ``import mmtp.spec`` from the root imports the
checkout's ``spec/``, whether mmtp is installed editable, as a wheel or not at all (its
dependencies still need installing). An installed copy is left as it is.
"""

import os as _os

__version__ = "0.1.0"


def _checkout_root() -> str | None:
    """The repository root when this file is a checkout's ``mmtp/`` (its parent holds
    pyproject.toml and the contract's folder ``spec/``), else None (an installed copy)."""
    root = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
    markers = (_os.path.join(root, "pyproject.toml"), _os.path.join(root, "spec", "__init__.py"))
    return root if all(_os.path.isfile(m) for m in markers) else None


_root = _checkout_root()
if _root is not None and _root not in __path__:
    __path__.append(_root)

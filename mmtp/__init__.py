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
"""

__version__ = "0.1.0"

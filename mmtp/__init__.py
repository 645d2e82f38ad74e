"""mmtp: the multi-modal Transformer motion predictor of Huang, Mo and Lv (ICRA 2022).

Sub-packages (each a folder at the repository root):

- ``mmtp.reference``  -- the NumPy reference: every layer, the forward pass, loss and metrics.
- ``mmtp.torch_impl`` -- the production PyTorch model.
- ``mmtp.conformance`` -- the property-based suite any implementation is put through.
- ``mmtp.scenes``     -- scene encoding, Argoverse readers and synthetic scenes.

Importing ``mmtp`` imports none of them (and never torch).
"""

__version__ = "0.1.0"

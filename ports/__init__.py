"""Ports of the model to other runtimes (docs/ports.md), installed with the `ports` extra.

    onnx_export    `mmtp export onnx`: the torch model as an ONNX graph (dynamic B, N, L, W)
    onnx_weights   canonical weights onto the graph's initializers (NumPy and onnx, no torch)
    keras_model    the model in Keras 3 (JAX backend): Conv1D, LSTM, Dense, LayerNormalization,
                   MultiHeadAttention and one MultiModalAttention layer
    keras_weights  canonical weights to and from the Keras port
    cli            the `mmtp export` command

The adapters that put them through the conformance suite and the golden vectors are
`mmtp.conformance.adapters.onnx` and `.keras` (`--impl onnx`, `--impl keras`). Nothing here
is imported by the core package.
"""

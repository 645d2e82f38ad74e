"""Ports of the model to other runtimes: ONNX Runtime and Keras 3 (issue 10: in progress)."""

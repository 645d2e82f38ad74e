"""The built-in adapters, one table: `ADAPTERS`.

Each entry names the factory (`module:callable`, imported only when the adapter is asked
for, so that listing them imports nothing heavy), what it runs, and the extra of
pyproject.toml it needs. `mmtp conform --impl NAME`, `mmtp vectors check --impl NAME`,
`mmtp bench` and the docs read this table; a new built-in adapter is one module here and
one line below.

`mmtp.conformance.adapters.pytorch` imports torch; nothing else in `mmtp.conformance` does.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BuiltinAdapter:
    factory: str  # "module:callable", called with the Config
    description: str  # what it runs, for --help and the docs
    extra: str  # the pyproject extra that installs what it needs ("" for none)
    fast: bool = True  # runs the CI profile in seconds (bench's suite timings, the docs' list)


ADAPTERS: dict[str, BuiltinAdapter] = {
    "reference": BuiltinAdapter("mmtp.conformance.adapters.reference:make_adapter",
                                "the NumPy reference itself, float64", ""),
    "torch": BuiltinAdapter("mmtp.conformance.adapters.pytorch:make_float32",
                            "the production torch model, float32", "torch"),
    "torch32": BuiltinAdapter("mmtp.conformance.adapters.pytorch:make_float32",
                              "the same as torch", "torch", fast=False),
    "torch64": BuiltinAdapter("mmtp.conformance.adapters.pytorch:make_float64",
                              "the production torch model, float64", "torch"),
    "torch-literal": BuiltinAdapter("mmtp.conformance.adapters.pytorch:make_literal_float32",
                                    "the readable literal torch model (the reference's torch twin), float32", "torch"),
    "torch64-literal": BuiltinAdapter("mmtp.conformance.adapters.pytorch:make_literal_float64",
                                      "the readable literal torch model, float64", "torch"),
    "onnx": BuiltinAdapter("mmtp.conformance.adapters.onnx:make_adapter",
                           "the ONNX export run by ONNX Runtime, float32", "ports"),
    "keras": BuiltinAdapter("mmtp.conformance.adapters.keras:make_adapter",
                            "the Keras 3 port on the JAX backend, float32", "ports"),
    "c": BuiltinAdapter("mmtp.conformance.adapters.c_port:make_adapter",
                        "the C port (ports/c), compiled with cc, over the process protocol, float32", ""),
}


def adapters_help() -> str:
    """One phrase per built-in adapter, for `--impl`'s help."""
    return "; ".join(f"{name}: {entry.description}" for name, entry in ADAPTERS.items() if entry.fast)


__all__ = ["ADAPTERS", "BuiltinAdapter", "adapters_help"]

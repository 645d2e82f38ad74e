"""Golden vectors: a language-neutral conformance set (docs/vectors.md).

    format   the folder, the manifest, sha256 and safe paths, safetensors
    cases    the cases: padding and junk, no neighbours / lanes, ties, the miss threshold, K = 1, ...
    export   `mmtp vectors export DIR`: the reference's float64 outputs on each case
    check    `mmtp vectors check DIR --impl ...`: any adapter against a set, per case and output
    cli      the `mmtp vectors` command

Imports NumPy, the contract and the reference only (an adapter imports its implementation).
"""

from .check import VectorReport, check_vectors
from .export import export_vectors

__all__ = ["VectorReport", "check_vectors", "export_vectors"]

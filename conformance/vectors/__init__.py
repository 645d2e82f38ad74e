"""Golden vectors: a language-neutral conformance set (issue 10: in progress)."""

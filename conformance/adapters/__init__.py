"""The built-in adapters: `reference` (NumPy, float64) and `pytorch` (the torch model, float32/float64).

`mmtp.conformance.adapters.pytorch` imports torch; nothing else in `mmtp.conformance` does.
"""

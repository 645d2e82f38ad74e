"""Benchmarks of the implementations, the suite and the data pipeline (`mmtp bench`)."""

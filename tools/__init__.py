"""Benchmarks, the fuzzer and maintenance tools, importable from the repository root."""

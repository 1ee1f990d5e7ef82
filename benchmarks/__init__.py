"""Benchmark and report scripts (run as `python benchmarks/<name>.py`; importable as `benchmarks.<name>` from the repo root)."""

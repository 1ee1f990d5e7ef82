"""Test helpers (importable as `support`: pyproject.toml puts tests/ on pytest's path)."""

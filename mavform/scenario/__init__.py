"""Scenario files: the TOML format, its strict loader, and the bundled scenarios."""

"""Scenarios: the parameter dataclasses, their validation, TOML in and out, the built-ins."""

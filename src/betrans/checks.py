"""Validation of configuration values, one wording for every config of the project."""

from __future__ import annotations


def check_int(name: str, value: object, lo: int) -> None:
    """Raise ValueError unless ``value`` is an integer (not a bool) >= ``lo``.

    ``name`` is how the user knows the parameter, e.g. ``"BeTransConfig.chunk"``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")

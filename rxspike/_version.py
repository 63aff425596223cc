"""The version of rxspike: the one place it is written (pyproject.toml reads it)."""

__version__ = "0.1.0"
"""rxspike's version, ``MAJOR.MINOR.PATCH`` (semantic versioning)."""

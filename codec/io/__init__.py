"""Sequence formats. Importing this package registers every built-in reader and writer."""

from . import npz, obj  # noqa: F401

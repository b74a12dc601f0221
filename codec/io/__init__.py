"""Sequence formats. Importing this package registers every built-in reader and writer."""

from . import gltf, npz, obj, pointcache, usd, vhma_format, volume  # noqa: F401

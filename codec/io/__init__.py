"""Sequence formats. Importing this package registers every built-in reader and writer."""

from . import gltf, npz, obj, pointcache, volume  # noqa: F401

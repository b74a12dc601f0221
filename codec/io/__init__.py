"""Sequence formats: one module per file format, each declaring its ``FORMATS``; the registry
(:mod:`vhma.io.registry`) imports them on first use."""

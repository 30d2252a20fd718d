"""Fieldbus layer: the I/O station interface and its backends (modbus, can, sim)."""

"""Reliability: the fault-injection matrix on the HIL bench (station and daemon as processes over Modbus TCP)."""
from __future__ import annotations

__all__: list[str] = []

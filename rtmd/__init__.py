"""rtmd: model predictive temperature control for resin transfer molding tools."""
from __future__ import annotations

__all__ = ["__version__"]
__version__ = "0.1.0"

"""rtmd.plant layer."""

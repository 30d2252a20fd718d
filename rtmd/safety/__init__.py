"""rtmd.safety layer."""

"""rtmd.daemon layer."""

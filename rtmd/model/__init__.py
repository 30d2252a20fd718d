"""rtmd.model layer."""

"""rtmd.control layer."""

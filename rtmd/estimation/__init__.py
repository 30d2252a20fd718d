"""rtmd.estimation layer."""

"""Subcommands of the rtmd CLI, one module each (discovered by rtmd.cli)."""

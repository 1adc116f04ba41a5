"""Subcommands of the hacoll CLI, one module each."""

"""Subcommands of the arcpro CLI (one module each, see processing/cli.py)."""

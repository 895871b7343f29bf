"""Subcommands of ``gal``: one module each, light at import (see :mod:`gal_ppl.cli`)."""

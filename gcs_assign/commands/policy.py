"""`gcs-assign policy`: inspect policy artifacts: `export` the explicit matrices, `query` one situation, `trends`."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Inspect policy artifacts: `export` the explicit matrices, `query` one situation, `trends`."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("policy", 3)

"""`gcs-assign review`: print a summary of a recorded run (.rrd): decisions, uploads, goals achieved, faults."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Print a summary of a recorded run (.rrd): decisions, uploads, goals achieved, faults."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("review", 5)

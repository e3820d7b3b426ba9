"""`gcs-assign demo`: start the mock fleet with the paper layout, run the station until all goals are achieved."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Start the mock fleet with the paper layout, run the station until all goals are achieved."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("demo", 5)

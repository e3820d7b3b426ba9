"""`gcs-assign run`: run the base station on a MAVLink link: telemetry -> state -> bids -> assignment -> missions."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Run the base station on a MAVLink link: telemetry -> state -> bids -> assignment -> missions."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("run", 5)

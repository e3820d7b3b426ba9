"""`gcs-assign goals`: list or change goal priorities of a running station through its control API."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "List or change goal priorities of a running station through its control API."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("goals", 5)

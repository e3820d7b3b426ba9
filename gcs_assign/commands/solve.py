"""`gcs-assign solve`: solve both MDP levels of a model offline and write the bids, central policy and manifest."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Solve both MDP levels of a model offline and write the bids, central policy and manifest."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("solve", 3)

"""`gcs-assign simulate`: run the paper's section 3.3 closed loop at model level from a Table 3 case."""

from __future__ import annotations

import argparse

from gcs_assign.commands import not_built

DESCRIPTION = "Run the paper's section 3.3 closed loop at model level from a Table 3 case."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Not built yet: exits 2 with a one-line message."""
    return not_built("simulate", 7)

"""Command-line entry point `sitl-mock`: run a mock ArduPilot SITL fleet on MAVLink 2 links."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sitl_mock import __version__


def build_parser() -> argparse.ArgumentParser:
    """Build the `sitl-mock` argument parser."""
    p = argparse.ArgumentParser(prog="sitl-mock", description="A mock ArduPilot SITL fleet speaking MAVLink 2.")
    p.add_argument("--version", action="version", version=f"sitl-mock {__version__}")
    p.add_argument("--vehicles", type=int, default=2, help="number of vehicles (sysids 1..N)")
    p.add_argument("--out", action="append", default=[], metavar="URL", help="output link, repeatable")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML")
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed-up factor")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the fleet; returns the exit status."""
    build_parser().parse_args(argv)
    print("sitl-mock: not built yet (tracked in issue #4)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())

"""Command-line entry point `gcs-assign`: one subcommand per job, each in gcs_assign/commands/."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from gcs_assign import __version__

# name -> (module under gcs_assign.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "solve": ("solve", "solve both MDP levels offline and write policy artifacts"),
    "policy": ("policy", "inspect policy artifacts: export matrices, query a situation, derive trends"),
    "simulate": ("simulate", "run the paper's closed loop at model level (no MAVLink)"),
    "run": ("run", "run the base station on a live MAVLink link"),
    "demo": ("demo", "the main job: mock fleet + paper case study + station, Rerun log written"),
    "goals": ("goals", "list or change goal priorities of a running station"),
    "status": ("status", "show the state of a running station"),
    "review": ("review", "summarise a recorded run (.rrd)"),
    "key": ("key", "make a MAVLink 2 signing key file (32 random bytes, mode 0600)"),
    "vehicle": ("vehicle", "operator actions on a vehicle of a running station (battery swap done)"),
    "reproduce": ("reproduce", "the paper's section 4.2 trajectories from the paper profile"),
    "mission": ("mission", "write generated missions (grid layout, goals spread, base in a corner)"),
}


EPILOG = """\
examples:
  gcs-assign demo                                   the paper's case study on a mock fleet (about 20 s)
  gcs-assign solve --preset paper --out policies/   solve both MDP levels offline
  gcs-assign key new fleet.key                      a MAVLink 2 signing key (32 random bytes, mode 0600)
  gcs-assign run --connect udpin:0.0.0.0:14550 --policies policies/ --rrd run.rrd
                                                    the station beside a GCS (Ctrl-C stops it)
  gcs-assign status                                 vehicles, goals and link of the running station
  gcs-assign goals set 2 high                       change a goal's priority
  gcs-assign vehicle charged 1                      UAV 1's battery swap is done
  gcs-assign review run.rrd                         what happened in a recorded run

`gcs-assign COMMAND --help` describes each command; README.md has a complete operator session."""


class CommandError(Exception):
    """A user-facing error: printed as one line, exit status 2, never a traceback."""


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="gcs-assign",
        description="Fault- and battery-aware task assignment for UAV search teams over MAVLink.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"gcs-assign {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(f"gcs_assign.commands.{module_name}")
        p = sub.add_parser(name, help=help_text, description=getattr(module, "DESCRIPTION", help_text))
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the chosen subcommand; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except CommandError as exc:
        print(f"gcs-assign {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `gcs-assign policy trends ... | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())

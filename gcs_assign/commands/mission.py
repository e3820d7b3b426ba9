"""`gcs-assign mission new`: write a generated grid mission (and its derived model) for a team of any size."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_assign.cli import CommandError

DESCRIPTION = "Write generated missions: a grid of regions, the base in a corner, goals spread over the grid."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `mission new`."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser(
        "new",
        help="write a generated grid mission and its model",
        description="Write F.toml (a valid mission: base in region 1, the south-west corner; goals spread over "
        "the grid, priorities high then low) and F.model.toml (the model derived from its geometry).",
    )
    p.add_argument("--vehicles", type=int, required=True, metavar="Z", help="number of UAVs (sysids 1..Z)")
    p.add_argument("--goals", type=int, required=True, metavar="K", help="number of goals")
    p.add_argument("--rows", type=int, required=True, metavar="R", help="grid rows (south to north)")
    p.add_argument("--cols", type=int, required=True, metavar="C", help="grid columns (west to east)")
    p.add_argument("--cell-m", type=float, default=250.0, metavar="M", help="cell side in metres (default 250)")
    p.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON",
        help="south-west corner of the grid (default: ArduPilot SITL's home, -35.363261,149.165230)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="F.toml", help="mission file to write")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")


def run(args: argparse.Namespace) -> int:
    """Validate the request, write the mission and its model, report."""
    # imported here: the mission model pulls in pymavlink, which every `gcs-assign` start would pay for
    from gcs_assign.layout_model import PAPER_ORIGIN, GridSpec, LayoutError, parse_origin, write_mission
    from gcs_assign.mission import MissionError

    try:
        origin = parse_origin(args.origin) if args.origin else PAPER_ORIGIN
        spec = GridSpec(args.vehicles, args.goals, args.rows, args.cols, args.cell_m, origin)
        spec.check()
        mission_path, model_path = write_mission(spec, args.out)
    except LayoutError as exc:
        raise CommandError(str(exc)) from None
    except MissionError as exc:  # a generated mission that does not load: say so, never a traceback
        raise CommandError(f"generated mission is invalid: {exc}") from None
    except OSError as exc:
        raise CommandError(f"{args.out}: cannot write: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps({"mission": str(mission_path), "model": str(model_path)}))
    else:
        print(f"mission {mission_path} ({spec.vehicles} UAVs, {spec.goals} goals, {spec.rows} x {spec.cols} cells)")
        print(f"model   {model_path}")
    return 0

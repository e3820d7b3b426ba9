"""`gcs-assign solve`: solve both MDP levels of a model offline and write the bids, central policy and manifest."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs_assign.cli import CommandError
from policies.artifacts import METHOD_EXACT, ROLLOUT_SETTINGS, ArtifactError, check_writable, solve_to_dir
from policies.config import PRESETS, PROFILES, Model, ModelError, load_model, preset, with_profile

DESCRIPTION = (
    "Solve both MDP levels of a model offline and write the bids, central policy and manifest (a team whose "
    "central level is too large: level 1 exactly, the central level decided online by multiagent rollout)."
)
PROGRESS_EVERY = 25


def add_model_args(parser: argparse.ArgumentParser) -> None:
    """--preset NAME | --model FILE | --mission F.toml (exactly one)."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--preset", choices=PRESETS, help="a built-in model (paper = Table 2, tiny = cross-check size)")
    group.add_argument("--model", type=Path, metavar="FILE", help="a model TOML file (see docs/model.md)")
    group.add_argument("--mission", type=Path, metavar="F.toml",
                       help="a mission file: the model is derived from its geometry (docs/teams.md)")  # fmt: skip


def model_from_args(args: argparse.Namespace) -> Model:
    """The model named by --preset or --model (in --profile, if given); a bad file or field is a CommandError."""
    if getattr(args, "mission", None):
        from gcs_assign.layout_model import load_mission_model
        from gcs_assign.mission import MissionError

        try:
            model = load_mission_model(args.mission)
        except (MissionError, ModelError) as exc:
            raise CommandError(str(exc)) from None
        except OSError as exc:
            raise CommandError(f"--mission {args.mission}: {exc.strerror or exc}") from None
        profile = getattr(args, "profile", None)
        return model if profile is None else with_profile(model, profile)
    try:
        model = preset(args.preset) if args.preset else load_model(args.model)
        profile = getattr(args, "profile", None)
        return model if profile is None else with_profile(model, profile)
    except ModelError as exc:
        raise CommandError(str(exc)) from None


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    add_model_args(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="artifact directory to write")
    parser.add_argument("--json", action="store_true", help="print the solver figures as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.add_argument("--profile", choices=PROFILES, default=None,
                        help="operation (the presets' default: switching cost, no achieved goals) or paper "
                        "(Table 2 as section 4.2 needs it); docs/model.md section 4")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Solve, write the artifact, report."""
    model = model_from_args(args)
    try:
        check_writable(args.out)  # before any solving (issue 11)
    except ArtifactError as exc:
        raise CommandError(str(exc)) from None
    thr = model.threshold

    def progress(level: str, iteration: int, residual: float) -> None:
        if not args.quiet and (iteration % PROGRESS_EVERY == 0 or residual < thr or iteration == 1):
            print(f"solve {level}: iteration {iteration} residual {residual:.3e}", file=sys.stderr, flush=True)

    try:
        manifest = solve_to_dir(model, args.out, progress)
    except (ArtifactError, ModelError) as exc:
        raise CommandError(str(exc)) from None
    lv = manifest["levels"]
    keys = ("states", "actions", "iterations", "residual", "seconds")
    central = lv["central"]
    exact = central["method"] == METHOD_EXACT
    # the exact summary keeps its keys (other tools read it); a team's names its method and settings
    c_keys = ("states", "actions", "x", *keys[2:]) if exact else ("method", "states", "actions", "x", *ROLLOUT_SETTINGS)
    summary = {
        "model_hash": manifest["model_hash"],
        "levels": {"uav": {k: lv["uav"][k] for k in keys}, "central": {k: central[k] for k in c_keys}},
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"model {model.name} ({model.hash[:12]}) -> {args.out}")
    d = lv["uav"]
    print(
        f"  {'uav':8s} {d['states']:>9,} states x {d['actions']:>2} actions: "
        f"{d['iterations']} iterations, residual {d['residual']:.2e}, {d['seconds']:.2f} s"
    )
    if exact:
        print(
            f"  {'central':8s} {central['states']:>9,} states x {central['actions']:>2} actions: "
            f"{central['iterations']} iterations, residual {central['residual']:.2e}, {central['seconds']:.2f} s"
        )
    else:
        print(
            f"  {'central':8s} {central['states']:,} states, {central['actions']:,} assignments: too large to solve "
            f"and store; decided online by {central['method']} (base {central['base']}, horizon "
            f"{central['horizon']}, {central['samples']} samples; docs/teams.md)"
        )
    return 0

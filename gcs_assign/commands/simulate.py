"""`gcs-assign simulate`: run the paper's section 3.3 closed loop at model level from a Table 3 case.

No MAVLink: each epoch computes every UAV's bids (eq. 18) and preference, the central assignment
(eq. 12), then samples the next state from the model's transition probabilities (policies.simulate
documents the dynamics and how the central state maps to each UAV's level-1 state).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from gcs_assign.cli import CommandError

DESCRIPTION = (
    "Run the paper's section 3.3 closed loop at model level (no MAVLink) from a Table 3 initial state: bids, "
    "preferences and the central assignment each epoch, then a transition sampled from the model."
)
POLICY_CHOICES = ("mdp", "greedy", "hungarian", "fault-blind", "battery-blind")
PLANNER_CHOICES = ("exact", "rollout", "greedy", "hungarian")
PROFILE_CHOICES = ("paper", "operation")


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("--case", type=int, choices=(1, 2, 3), default=None,
                        help="Table 3 initial state: 1 normal (default), 2 UAV 2 severe fault, 3 UAV 1 low "
                        "battery")  # fmt: skip
    parser.add_argument("--start", choices=("case", "random"), default="case",
                        help="initial state: the --case (default) or random per episode "
                        "(policies.simulate.random_world)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=None, metavar="M",
                        help="episodes with seeds S..S+M-1 (planner report; default 1)")  # fmt: skip
    parser.add_argument("--planner", choices=PLANNER_CHOICES, default=None,
                        help="planner report: exact (the solved MDP), rollout (policies.rollout), greedy, hungarian; "
                        "--json then gives planner, episodes, cost_mean, cost_ci95, decision_ms, epochs")  # fmt: skip
    parser.add_argument("--profile", choices=PROFILE_CHOICES, default=None,
                        help="model profile of the cached policies: operation (default) or paper "
                        "(section 4.2)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="episode seed (numpy default_rng; default 0)")
    parser.add_argument("--epochs", type=int, default=10, help="decision epochs to run (default 10)")
    parser.add_argument("--json", action="store_true", help="print the episode as one JSON object")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="draw goal flags and assignments (needs matplotlib)")
    parser.add_argument("--policies", type=Path, metavar="DIR",
                        help="solved policy artifacts (default: the station's cache of the paper model, solved if "
                        "missing)")  # fmt: skip
    parser.add_argument("--most-likely", action="store_true",
                        help="every random event takes its outcome of probability >= 0.5 (seed ignored)")  # fmt: skip
    parser.add_argument("--policy", choices=POLICY_CHOICES, default="mdp",
                        help="decision rule: the MDP (default) or a baseline of policies.baselines")  # fmt: skip
    parser.add_argument("--range-loss", type=float, default=0.0, metavar="P",
                        help="simulator-only battery drain: a UAV flying a goal loses all range flags with "
                        "probability P per epoch (default 0: the model's persistent range)")  # fmt: skip


def load(policies_dir: Path | None, profile: str | None = None) -> Any:
    """The solved policies: `policies_dir`, else the station's cache of the default mission's model (in the
    given profile: the mission's own, operation, by default; paper solves and caches the paper profile)."""
    from policies.artifacts import ArtifactError, load_policies

    if policies_dir is not None:
        try:
            pol = load_policies(policies_dir)
        except ArtifactError as exc:
            raise CommandError(str(exc)) from None
        if profile is not None and pol.model.profile != profile:
            raise CommandError(f"{policies_dir}: artifact has profile {pol.model.profile}, --profile asks {profile}")
        return pol
    from gcs_assign.mission import default_mission
    from gcs_assign.provision import ProvisionError, mission_model, obtain_policies

    try:
        mission = default_mission()
        if profile is None or mission_model(mission).profile == profile:
            return obtain_policies(mission)
        return cached_profile(mission_model(mission), profile)
    except ProvisionError as exc:
        raise CommandError(str(exc)) from None


def cached_profile(model: Any, profile: str) -> Any:
    """The policies of `model` in another profile, from the station's cache (solved there if missing)."""
    from gcs_assign.provision import cache_dir
    from policies.artifacts import ArtifactError, load_policies, solve_to_dir
    from policies.config import with_profile

    m = with_profile(model, profile)
    target = cache_dir() / m.hash
    try:
        return load_policies(target, expect_hash=m.hash)
    except ArtifactError:
        print(f"policies: solving model {m.name} (profile {profile}) into {target}", file=sys.stderr)
    try:
        solve_to_dir(m, target)
        return load_policies(target, expect_hash=m.hash)
    except ArtifactError as exc:
        raise CommandError(str(exc)) from None


def make_policy(name: str, pol: Any) -> Any:
    """The BatchPolicy named on the command line."""
    from policies import baselines
    from policies.simulate import MdpPolicy

    return {
        "mdp": lambda: MdpPolicy(pol),
        "greedy": lambda: baselines.Greedy(pol.model),
        "hungarian": lambda: baselines.Hungarian(pol),
        "fault-blind": lambda: baselines.fault_blind(pol),
        "battery-blind": lambda: baselines.battery_blind(pol),
    }[name]()


def plot_episode(result: dict[str, Any], path: str | Path, k: int, title: str | None = None) -> None:
    """Figures 7-12 of the paper for one episode: goal flags (top) and assignments (bottom) over epochs."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise CommandError("--plot needs matplotlib (pip install 'gcs-assign[report]')") from None
    epochs = result["epochs"]
    t = [e["epoch"] for e in epochs]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for j in range(k):
        ax1.step(t, [e["goals"][j] + 0.04 * (j - 1) for e in epochs], where="post", label=f"goal {j + 1}", lw=2)
    ax1.set_yticks([0, 1, 2], ["none", "low", "high"])
    ax1.set_ylabel("goal priority")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.grid(alpha=0.3)
    z = len(epochs[0]["assignment"])
    for i in range(z):
        (line,) = ax2.step(
            t, [e["assignment"][i] + 0.05 * (i - 0.5) for e in epochs], where="post", label=f"UAV {i + 1}", lw=2
        )
        away = [e["epoch"] for e in epochs if not e["available"][i]]
        if away:
            ax2.plot(away, [-0.3 - 0.1 * i] * len(away), "x", ms=6, color=line.get_color(),
                     label=f"UAV {i + 1} unavailable")  # fmt: skip
    ax2.set_yticks(list(range(k + 1)), ["none", *[f"goal {j + 1}" for j in range(k)]])
    ax2.set_ylabel("assignment")
    ax2.set_xlabel("decision epoch")
    ax2.legend(loc="upper right", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(title or f"case {result['case']}, seed {result['seed']}")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise CommandError(f"{path}: cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def text_summary(result: dict[str, Any]) -> str:
    """One line per epoch: goals, availability, faults, preferences and the chosen assignment."""
    lines = [f"case {result['case']}, seed {result['seed']}"]
    for e in result["epochs"]:
        avail = "".join("A" if a else "-" for a in e["available"])
        lines.append(
            f"  epoch {e['epoch']:>3}  goals {e['goals']}  faults {e['faults']}  available {avail}  "
            f"preferences {','.join(e['preferences'])}  -> assignment {e['assignment']}"
        )
    return "\n".join(lines)


def run_planner_report(args: argparse.Namespace, pol: Any = None) -> int:
    """`--planner` / `--episodes` / `--start random`: the issue 14 planner report (on `pol`, else loaded)."""
    from policies.baselines import PlannerError, make_planner
    from policies.simulate import run_planner

    episodes = 1 if args.episodes is None else args.episodes
    if not 1 <= episodes <= 100_000:
        raise CommandError(f"--episodes must be in 1..100000, got {episodes}")
    if args.start == "random" and args.case is not None:
        raise CommandError("give --case or --start random, not both")
    if args.plot is not None or args.most_likely:
        raise CommandError("--plot and --most-likely apply to one episode without --planner/--episodes")
    from policies.artifacts import TeamPolicies

    try:
        pol = load(args.policies, args.profile) if pol is None else pol
        team = isinstance(pol, TeamPolicies)
        name = args.planner or ("rollout" if team else "exact")  # what the artifact's central level is
        planner = make_planner(name, pol)
    except PlannerError as exc:
        raise CommandError(str(exc)) from None
    case = None if args.start == "random" else (args.case or 1)
    if case is not None and pol.model.z < 2:
        raise CommandError(f"model {pol.model.name} has {pol.model.z} UAV; the Table 3 cases need two or more")
    if team:
        from policies.teamsim import run_team_planner

        if args.range_loss:
            raise CommandError("--range-loss: not simulated for a team artifact (central level by multiagent rollout)")
        out = run_team_planner(pol, planner, seed=args.seed, epochs=args.epochs, episodes=episodes, case=case)
    else:
        out = run_planner(pol, planner, seed=args.seed, epochs=args.epochs, episodes=episodes, case=case,
                          range_loss=args.range_loss)  # fmt: skip
    out["planner"] = name
    if args.json:
        print(json.dumps(out))
    else:
        ci = "-" if out["cost_ci95"] is None else f"{out['cost_ci95']:.1f}"
        print(f"planner {out['planner']}: {episodes} episodes x {args.epochs} epochs, eq. 21 discounted cost "
              f"{out['cost_mean']:.1f} +- {ci} (95 %), decision p50 {out['decision_ms']['p50']:.3f} ms, "
              f"p99 {out['decision_ms']['p99']:.3f} ms")  # fmt: skip
    return 0


def run(args: argparse.Namespace) -> int:
    """Simulate one episode and print it (text or JSON); optionally plot it."""
    if args.epochs < 1 or args.epochs > 100_000:
        raise CommandError(f"--epochs must be in 1..100000, got {args.epochs}")
    if not 0.0 <= args.range_loss <= 1.0:
        raise CommandError(f"--range-loss must be a probability in [0, 1], got {args.range_loss}")
    if args.planner is not None or args.episodes is not None or args.start == "random":
        return run_planner_report(args)
    pol = load(args.policies, args.profile)
    if pol.model.z < 2:
        raise CommandError(f"model {pol.model.name} has {pol.model.z} UAV; the Table 3 cases need two or more")
    from policies.artifacts import TeamPolicies

    if isinstance(pol, TeamPolicies):  # a team artifact: the planner report serves it
        return run_planner_report(args, pol)
    from policies.simulate import simulate_case

    result = simulate_case(
        pol,
        args.case or 1,
        args.seed,
        args.epochs,
        policy=make_policy(args.policy, pol),
        range_loss=args.range_loss,
        mode=args.most_likely,
    )
    if args.plot is not None:
        plot_episode(result, args.plot, pol.model.k)
        print(f"plot: {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        print(text_summary(result))
    return 0

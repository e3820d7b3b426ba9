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


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("--case", type=int, choices=(1, 2, 3), default=1,
                        help="Table 3 initial state: 1 normal, 2 UAV 2 severe fault, 3 UAV 1 low battery")  # fmt: skip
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


def load(policies_dir: Path | None) -> Any:
    """The solved policies: `policies_dir`, else the station's cache of the default mission's model."""
    from policies.artifacts import ArtifactError, load_policies

    if policies_dir is not None:
        try:
            return load_policies(policies_dir)
        except ArtifactError as exc:
            raise CommandError(str(exc)) from None
    from gcs_assign.mission import default_mission
    from gcs_assign.provision import ProvisionError, obtain_policies

    try:
        return obtain_policies(default_mission())
    except ProvisionError as exc:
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


def run(args: argparse.Namespace) -> int:
    """Simulate one episode and print it (text or JSON); optionally plot it."""
    if args.epochs < 1 or args.epochs > 100_000:
        raise CommandError(f"--epochs must be in 1..100000, got {args.epochs}")
    if not 0.0 <= args.range_loss <= 1.0:
        raise CommandError(f"--range-loss must be a probability in [0, 1], got {args.range_loss}")
    pol = load(args.policies)
    if pol.model.z < 2:
        raise CommandError(f"model {pol.model.name} has {pol.model.z} UAV; the Table 3 cases need two or more")
    from policies.simulate import simulate_case

    result = simulate_case(
        pol,
        args.case,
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

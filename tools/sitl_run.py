"""Fly a mission with the station in-process against N real ArduCopter SITL instances, printing every station
event (simulated and wall seconds) and the figures at the end. For diagnosis and docs/sitl.md.

    python tools/sitl_run.py --mission gcs_assign/missions/cmac.toml --n 2 --speedup 5 --max-wall 420
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

import sitl_harness  # noqa: E402

from gcs_assign.mission import load_mission  # noqa: E402
from gcs_assign.provision import obtain_policies  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Start the instances and the station; stop when all goals are achieved or --max-wall passes."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(REPO / "gcs_assign" / "missions" / "cmac.toml"))
    ap.add_argument("--n", type=int, default=2, help="instances (sysid 1..n)")
    ap.add_argument("--speedup", type=float, default=5.0, help="per instance; keep n * speedup near 10 on 2 cores")
    ap.add_argument("--max-wall", type=float, default=420.0, metavar="S")
    ap.add_argument("--status-every", type=float, default=20.0, metavar="S", help="print the vehicles this often")
    args = ap.parse_args(argv)
    sitl_dir = sitl_harness.find_sitl_dir()
    why = sitl_harness.skip_reason(sitl_dir)
    if why is not None or sitl_dir is None:
        print(f"sitl_run: {why}", file=sys.stderr)
        return 2
    mission = load_mission(args.mission)
    policy = obtain_policies(mission)
    port = sitl_harness.free_udp_port()
    run = sitl_harness.StationRun(mission, policy, f"udpin:127.0.0.1:{port}", label=mission.name)
    with sitl_harness.fleet(args.n, sitl_dir=sitl_dir, speedup=args.speedup, port=port,
                            max_wall_s=args.max_wall + 30) as f:  # fmt: skip
        print(f"sitl_run: {args.n} instances (-I {[i.instance for i in f.instances]}) -> {f.connect}")
        next_status = time.monotonic() + args.status_every
        try:
            while run.wall_s < args.max_wall and not run.station.all_goals_achieved():
                run.run_for(0.5)
                if time.monotonic() >= next_status:
                    next_status += args.status_every
                    print(f"  status {run.vehicles()}")
        finally:
            run.report()
            run.close()
    return 0 if run.station.all_goals_achieved() else 1


if __name__ == "__main__":
    sys.exit(main())

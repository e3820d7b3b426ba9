"""Subcommands of `gcs-assign`; each module exposes `configure(parser)` and `run(args) -> int`."""

from __future__ import annotations

import sys


def not_built(command: str, issue: int) -> int:
    """Report a subcommand that is not built yet: one line on stderr, exit status 2 (never a fake result)."""
    print(f"gcs-assign {command}: not built yet (tracked in issue #{issue})", file=sys.stderr)
    return 2

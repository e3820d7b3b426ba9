"""Output paths checked before any slow work: can a file be written here (tried for real, nothing left behind)?"""

from __future__ import annotations

import contextlib
from pathlib import Path


def unwritable_reason(path: str | Path, what: str = "") -> str | None:
    """Why a file cannot be written at `path` (one phrase), or None when it can; a new file is removed again.
    `what` names the file in the reason ("cannot write recording")."""
    target = Path(path)
    if target.is_dir():
        return "is a directory, not a file"
    if not target.parent.is_dir():
        return f"directory {target.parent} does not exist"
    existed = target.exists()
    try:
        with open(target, "ab"):
            pass
    except OSError as exc:
        return f"cannot write{' ' + what if what else ''} ({exc.strerror or exc})"
    if not existed:
        with contextlib.suppress(OSError):
            target.unlink()
    return None

"""`gcs-assign key new FILE`: write a fresh MAVLink 2 signing key (32 random bytes, mode 0600)."""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
from pathlib import Path

from gcs_assign.cli import CommandError

DESCRIPTION = (
    "Make a MAVLink 2 signing key for `run --signing-key FILE` (and the vehicles: sitl-mock --signing-key, or "
    "ArduPilot's SETUP_SIGNING through MAVProxy `signing setup`). The file holds 32 random bytes, readable by its "
    "owner only."
)
KEY_BYTES = 32  # MAVLink 2 signing: a 32-byte secret key


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `key new FILE [--force]`."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("new", help="write a new random 32-byte signing key", description=DESCRIPTION)
    p.add_argument("file", type=Path, metavar="FILE", help="where to write the key (mode 0600)")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists (the old key stops working)")


def write_key(path: Path, *, force: bool = False) -> Path:
    """Write 32 random bytes to `path` with mode 0600 (atomically); CommandError if it exists and not `force`."""
    if path.is_dir():
        raise CommandError(f"{path}: is a directory")
    if path.exists() and not force:
        raise CommandError(f"{path}: exists; not overwriting a key (pass --force to replace it)")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise CommandError(f"{path}: directory {folder} does not exist")
    tmp = folder / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(secrets.token_bytes(KEY_BYTES))
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)
        if force:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # fails if someone created `path` meanwhile: never overwrite without --force
            os.unlink(tmp)
    except FileExistsError:
        raise CommandError(f"{path}: exists; not overwriting a key (pass --force to replace it)") from None
    except OSError as exc:
        raise CommandError(f"{path}: cannot write key ({exc.strerror or exc})") from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    return path


def run(args: argparse.Namespace) -> int:
    """Write the key and say where it is and how to use it."""
    path = write_key(args.file, force=args.force)
    print(f"{path}: new {KEY_BYTES}-byte signing key (mode 0600); use it with --signing-key {path}")
    return 0

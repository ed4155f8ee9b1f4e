"""The sessions folder's check, light on purpose (the standard library only): `serve` runs it before it starts
anything (app/startcheck.py), and the session log runs it again when it opens (log.py)."""

from __future__ import annotations

import os
from pathlib import Path


class LogUnwritable(OSError):
    """The sessions folder cannot take a log (not a folder, read-only, full)."""


def check_sessions_dir(directory) -> None:
    """Make the sessions folder if needed and check that logs can be written there, or LogUnwritable."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogUnwritable(f"cannot use {str(d)!r} for session logs: {exc.strerror or exc}") from None
    if not d.is_dir():
        raise LogUnwritable(f"cannot use {str(d)!r} for session logs: it is not a folder")
    if not os.access(d, os.W_OK | os.X_OK):
        raise LogUnwritable(f"cannot write session logs to {str(d)!r}: permission denied (read-only?)")

"""Where numba caches the compiled kernels: one folder per version of ctr_core's sources.

numba checks a cached kernel only against the source file of the function it was compiled from, so a kernel
that inlines code from another file (every kernel here does) would load stale machine code after that other file
changed.  Keying the cache folder on a hash of every ``ctr_core/**/*.py`` makes any change of the sources start
from an empty cache (and removes the folders of older versions).  ``NUMBA_CACHE_DIR`` in the environment, when set,
is used as given.  Imported first by ``ctr_core/__init__.py``, before any kernel is defined.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def sources_hash() -> str:
    h = hashlib.sha256()
    for p in sorted(ROOT.rglob("*.py")):
        h.update(str(p.relative_to(ROOT)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def configure() -> str | None:
    """Point numba's cache at ``ctr_core/__pycache__/numba-<hash>`` unless NUMBA_CACHE_DIR is set; returns it."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    from numba.core import config

    base = ROOT / "__pycache__"
    folder = base / f"numba-{sources_hash()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for old in base.glob("numba-*"):
            if old != folder:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # a read-only install: numba falls back to its own user-wide cache locator
        return None
    config.CACHE_DIR = str(folder)
    return str(folder)

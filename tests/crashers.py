"""Task functions for the engine tests (importable by Dask workers, which inherit the test's sys.path)."""

import os


def crash_on(item):
    """Return item, except that 'crash' kills the worker process outright, every time it runs."""
    if item == "crash":
        os._exit(13)
    return item

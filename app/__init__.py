"""ctr-teleop's applications: the live server (app/live), the paper's figures (app/paper), the studies (app/studies)
and the command line (app/cli.py).

Importing ``app`` chooses pyarrow's allocator for this process and every process it starts (they inherit the
environment): Arrow's C++ code (the Parquet and CSV writers of the session log and the exports) allocates from
the pool ``ARROW_DEFAULT_MEMORY_POOL`` names, read once when pyarrow is imported; its default, the bundled
mimalloc, reserves 1 GiB and keeps what it frees, so a process that writes the log grew with every part.
``pyarrow.set_memory_pool`` (app/live/control/memory.py) reaches only what Python allocates.
"""

import os

os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")

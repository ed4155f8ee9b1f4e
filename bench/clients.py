"""Memory left behind by viewer clients: websocket clients connect to the 3D view, send their camera, receive for
a second and leave, in rounds of 50.

    python bench/clients.py [--rounds 4] [--per-round 50]

A real App in this process (its control loop in a process of its own, as `serve` runs it), so tracemalloc sees
the server's Python heap.  Prints one line per round: the server's RSS above its value before the first client
(the baseline of the same run), Python's traced heap, and the clients still counted.  The first round includes the
warm-up of every per-connection code path; the later rounds' growth is what each client leaves.
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import msgspec
import viser
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from app.live.server import App  # noqa: E402

CAMERA = dict(
    wxyz=[1.0, 0.0, 0.0, 0.0], position=[0.1, 0.1, 0.1], fov=1.0, near=0.01, far=10.0, image_height=600,
    image_width=800, look_at=[0.0, 0.0, 0.05], up_direction=[0.0, 0.0, 1.0],
)  # fmt: skip


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def one_client(app: App, seconds: float = 1.0) -> int:
    """A client as a page is one: it sends its camera, then receives the scene and updates until it leaves."""
    ws = connect(
        f"ws://127.0.0.1:{app.port}",
        subprotocols=[f"viser-v{viser.__version__}"],
        additional_headers={"Origin": app.viewer_url.rstrip("/")},
        max_size=None,
        open_timeout=10,
    )
    ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", **CAMERA}))
    got, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        try:
            ws.recv(timeout=0.2)
            got += 1
        except TimeoutError:
            pass
    ws.close()
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--per-round", type=int, default=50)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        app = App(port=0, api_port=0, sessions_dir=Path(tmp) / "sessions").start()
        try:
            tracemalloc.start()
            time.sleep(3.0)
            base = rss_mb()
            print(f"baseline: RSS {base:.1f} MB before any client")
            for r in range(a.rounds):
                for _ in range(a.per_round):
                    one_client(app)
                time.sleep(6.0)  # the server's malloc_trim runs every 5 s (app/live/control/memory.py)
                gc.collect()
                print(
                    f"round {r + 1}: {(r + 1) * a.per_round:4d} clients gone  RSS +{rss_mb() - base:5.1f} MB  "
                    f"python heap {tracemalloc.get_traced_memory()[0] / 1e6:5.2f} MB  "
                    f"clients still counted {len(app.viewer.server.get_clients())}"
                )
        finally:
            app.stop()


if __name__ == "__main__":
    main()

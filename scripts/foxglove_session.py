"""A Foxglove client session against a live server, printed as a transcript, and one ``/robot`` frame drawn.

    .venv/bin/python scripts/foxglove_session.py [--out docs/foxglove-robot.png]

Starts the app on the Table 3 robot with the Foxglove bridge (``foxglove_port``), connects a client that speaks
Foxglove's WebSocket protocol (tests/foxglove_client.py), and shows: the server's ``serverInfo``, the channels it
advertises, a decoded ``/robot`` message's first tube beside the session log's tip at that step, a target
published on ``/target`` moving the robot, and the session's MCAP export read back with the ``mcap`` package.
The Foxglove app itself is not reachable from this machine, so the frame is drawn here with matplotlib from the
decoded message (each tube's line strip as wide as its diameter, the tip coloured by S, the target, the
compliance ellipsoid).
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

TOPICS = ["/robot", "/tf", "/joint_states", "/stability", "/compliance", "/events"]


def _rotation(q) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def draw(update, path: Path) -> None:
    """One decoded foxglove.SceneUpdate, drawn in mm (matplotlib stands in for Foxglove's 3D panel)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6.4, 6.4), dpi=110)
    ax = fig.add_subplot(projection="3d")
    pts = []
    for ent in update.entities:
        for ln in ent.lines:
            xyz = np.array([[p.x, p.y, p.z] for p in ln.points]) * 1e3
            pts.append(xyz)
            c = (ln.color.r, ln.color.g, ln.color.b, ln.color.a)
            ax.plot(*xyz.T, color=c, linewidth=ln.thickness * 1e3 * 3.0, solid_capstyle="round")
        for sp in ent.spheres:
            c = (sp.color.r, sp.color.g, sp.color.b, max(sp.color.a, 0.15))
            centre = np.array([sp.pose.position.x, sp.pose.position.y, sp.pose.position.z]) * 1e3
            size = np.array([sp.size.x, sp.size.y, sp.size.z]) * 1e3
            if ent.id == "compliance":
                u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
                unit = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
                e = centre + (unit * size / 2) @ _rotation(sp.pose.orientation).T
                ax.plot_wireframe(e[..., 0], e[..., 1], e[..., 2], color=c[:3], alpha=0.35, linewidth=0.5)
                pts.append(e.reshape(-1, 3))
            else:
                ax.scatter(*centre, color=c, s=60, depthshade=False)
    allp = np.vstack(pts)
    mid, half = (allp.min(0) + allp.max(0)) / 2, max(np.ptp(allp, 0).max() / 2, 20.0)
    ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half))
    ax.set(zlim=(min(0.0, mid[2] - half), max(2 * half, mid[2] + half)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=18, azim=-60)
    ax.set_title(
        "one /robot message (foxglove.SceneUpdate) as a client received it\n(drawn with matplotlib; the compliance "
        "ellipsoid at 0.5 N)"
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "foxglove-robot.png"))
    args = ap.parse_args(argv)
    import httpx
    from foxglove_client import FoxgloveClient
    from mcap.reader import make_reader

    from app.live.server import App

    app = App(port=0, api_port=0, sessions_dir=tempfile.mkdtemp(prefix="ctr-fox-"), foxglove_port=0).start()
    try:
        url = f"ws://127.0.0.1:{app.bridge.port}/"
        c = FoxgloveClient(url)
        c.pump(5.0, until=lambda: len(c.channels) >= len(TOPICS))
        print(f"connected to {url} (subprotocol {c.ws.subprotocol})")
        print("serverInfo:", {k: c.server_info[k] for k in ("name", "capabilities", "supportedEncodings")})
        print("channels advertised:")
        for ch in sorted(c.channels.values(), key=lambda ch: ch["topic"]):
            print(f"  {ch['topic']:14s} {ch['encoding']:8s} {ch['schemaName']}")
        c.subscribe(TOPICS)
        cid = c.advertise("/target")
        app.viewer.scene.ellipsoid_force = 0.5  # as the Control tab's "Compliance ellipsoid" checkbox does (0.5 N)
        c.pump(1.0)
        goal = np.array([0.015, -0.005, 0.065])
        print(f"publish on /target: foxglove.Point3 {dict(zip('xyz', goal.tolist()))} (m)")
        t0 = time.monotonic()
        c.publish(cid, {"x": goal[0], "y": goal[1], "z": goal[2]})
        for _ in range(6):
            c.pump(0.5)
            tip = app.session.snapshot().tip_physical
            print(f"  t = {time.monotonic() - t0:3.1f} s: tip {np.round(tip * 1e3, 3)} mm, "
                  f"{np.linalg.norm(tip - goal) * 1e3:.3f} mm from the target")  # fmt: skip
        c.pump(1.0)
        t_ns, su = next((t, m) for t, m in reversed(c.messages("/robot")) if m.entities)
        robot = su.entities[0]
        ts = robot.timestamp.seconds + robot.timestamp.nanos * 1e-9
        tube1 = np.array([[p.x, p.y, p.z] for p in robot.lines[0].points])
        app.session.log.flush()
        table = app.session.log.table()
        k = int(np.argmin(np.abs(table.column("time").to_numpy() - ts)))
        logged = np.array([table.column(f"tip_physical_{a}")[k].as_py() for a in "xyz"])
        print(f"/robot at simulation time {ts:.3f} s (log time {datetime.fromtimestamp(t_ns * 1e-9, UTC)}):")
        print(f"  entities {[e.id for e in su.entities]}, tube line strips {[len(ln.points) for ln in robot.lines]} "
              f"points, widths {[round(ln.thickness * 1e3, 2) for ln in robot.lines]} mm")  # fmt: skip
        print(f"  tube 1 from {np.round(tube1[0] * 1e3, 3)} to {np.round(tube1[-1] * 1e3, 3)} mm")
        print(f"  the log's tip at step {k} (t = {table.column('time')[k].as_py():.3f} s): {np.round(logged * 1e3, 3)} "
              f"mm; difference {np.linalg.norm(tube1[-1] - logged) * 1e6:.2f} µm")  # fmt: skip
        stab = c.messages("/stability")[-1][1]
        print(f"/stability: {stab}")
        draw(su, Path(args.out))
        print(f"wrote {args.out}")
        c.close()
        data = httpx.get(f"{app.api_url}api/log.mcap", timeout=60).content
        reader = make_reader(io.BytesIO(data))
        summary = reader.get_summary()
        st = summary.statistics
        print(f"GET /api/log.mcap: {len(data)} bytes, {st.message_count} messages, log time "
              f"{datetime.fromtimestamp(st.message_start_time * 1e-9, UTC)} to "
              f"{datetime.fromtimestamp(st.message_end_time * 1e-9, UTC)}")  # fmt: skip
        for ch in sorted(summary.channels.values(), key=lambda ch: ch.topic):
            print(f"  {ch.topic:18s} {summary.schemas[ch.schema_id].name:26s} {st.channel_message_counts[ch.id]:6d} "
                  "messages")  # fmt: skip
    finally:
        app.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

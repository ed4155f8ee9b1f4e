"""The live teleoperation server: one robot under real-time control, its 3D view and its HTTP API.

startup.py   the first seconds: both ports answer while the kernels compile (ctr_core/warm.py), ready means ready
commands.py  the Robot state and the Commands that change it (validated, frozen, applied in the loop)
loop.py      ControlLoop: the real-time loop, the only writer of robot state; period timing; the session log
process.py   the control loop in a process of its own (what `serve` runs): commands in, snapshots out
prestart.py  that process started first, before the server's imports (a warm start's critical path)
memory.py    allocators that give memory back, in every process of `serve`
pool.py      the bounded process pool for expensive requests (tube checks, maps): 429 when full
snapshot.py  Snapshot (what the robot is doing now) and its builder
session.py   Session: the façade the GUI, API and scripts call
log.py       SessionLog: the CSV written as the session runs (schema: ctr_core/logschema.py)
scene.py     the 3D scene: tube meshes, target gizmo, ghost, snaps, reach cue
viewer.py    the viser GUI (tabs, controls, readouts, plots, maps) around the scene
meshes.py    tube mesh geometry;  heatmaps.py  the background S / σ_C maps
api.py       FastAPI routes;  server.py  App (Session + Viewer + API) and `serve`
access.py    who may drive the robot: served hosts and origins, the token beyond loopback
client_guard.py  what viewer clients may send (validated before viser dispatches it)
"""

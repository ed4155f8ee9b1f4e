"""The control side: the control loop and everything it owns or speaks through.

The loop (loop.py) runs in a process of its own (process.py, started first by prestart.py) and is the only writer
of robot state.  The server's side of it is the Session (session.py): commands in (commands.py), Snapshots out
(snapshot.py), the session log and its formats (log.py, formats.py), the kernels ready before it runs
(kernels.py), the work pool for expensive requests (pool.py), the scene clearance (clearance.py) and the
allocator settings (memory.py).  Nothing here imports the view, the API, replay or Foxglove.
"""

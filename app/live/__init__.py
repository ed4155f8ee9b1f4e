"""The live teleoperation server: one robot under real-time control, its 3D view and its HTTP API.

Two processes and five rooms (docs/house.md has the picture):

control/   the control side: the loop (the only writer of robot state) in its own process, its commands,
           Snapshots and session log, and the Session through which the server reaches it
view/      the viser GUI: one builder per tab, the 3D scene, plots and maps
api/       FastAPI: one router per resource, access control for every port, the exports
foxglove/  the Foxglove bridge and the MCAP export
replay/    a saved session read back and served like the live one
server.py  App: the rooms joined, both ports open from the first second
"""

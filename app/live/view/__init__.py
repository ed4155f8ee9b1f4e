"""The 3D view (viser): the Viewer and one builder per tab (viewer.py, tabs/), the robot's scene (scene.py,
meshes.py), the plots (plots.py), the maps (heatmaps.py, workspace.py), the compile panel (start_panel.py) and the
page and websocket it serves (client_page.py, client_guard.py).  It reads Snapshots and sends commands through
the Session; it never writes robot state.
"""

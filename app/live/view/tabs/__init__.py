"""One builder per tab of the 3D view's panel, as in viser's own examples: each class adds its handles under the
tab the Viewer opened for it, wires them to the Session's validated setters, and draws what it shows from a
Snapshot.  common.py holds what they share (the callback wrapper, colours, plot series)."""

"""Foxglove: the live bridge (bridge.py), the messages it sends (messages.py), and the MCAP export written with the
same messages (mcapfile.py, with its per-step message in steps.py).
"""

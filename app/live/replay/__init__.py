"""Replay of a saved session: reading every format back (reading.py), the recorded steps standing where the live
Session stands (session.py), and ``ctr-teleop replay`` served like the live app (serve.py).
"""

"""The HTTP API (FastAPI): one router per resource (routes.py and its routers), access control for every port
(access.py), the exports, and what it answers while the kernels compile (starting.py).
"""

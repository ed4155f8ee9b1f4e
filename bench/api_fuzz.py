"""Schema-driven fuzzing of the API: schemathesis with every check against a real `ctr-teleop serve`.

    python bench/api_fuzz.py [--max-examples 100] [--seed 0]

Installs schemathesis into the running environment if it is missing (it is not a dependency of the app), starts
``python -m app.cli serve`` on free ports with a temporary sessions folder, and runs

    schemathesis run http://127.0.0.1:<api>/openapi.json --checks all --max-examples N

(positive and negative cases: every documented status code and schema must match what the server sends, no 5xx,
malformed input refused).  Prints schemathesis's report (operations, cases, failures) and exits with its code.

The tube-file operations (PUT /api/robot, POST /api/robot/check) run a second time without the
``positive_data_acceptance`` check: their schema states each field's range, but a tube file has constraints JSON
Schema cannot state (an inner diameter below the outer one, tubes that nest, L_s ≤ L, r_min ≤ r_max), so a
schema-valid file can rightly be a 422 naming the tube and the field.  Every other check runs on them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-examples", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    exe = shutil.which("schemathesis", path=os.path.dirname(sys.executable))
    if exe is None:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "schemathesis"], check=True)
        exe = shutil.which("schemathesis", path=os.path.dirname(sys.executable))
    api = free_port()
    with tempfile.TemporaryDirectory() as sessions:
        server = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(free_port()), "--api-port", str(api)]
            + ["--sessions-dir", sessions],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 300:
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{api}/api/health", timeout=1).read()
                    break
                except OSError:
                    time.sleep(0.5)
            base = [exe, "--no-color", "run", f"http://127.0.0.1:{api}/openapi.json", "--checks", "all"]
            base += ["--max-examples", str(args.max_examples), "--seed", str(args.seed)]
            tube_files = "^/api/robot(/check)?$"
            rc = 0
            for cmd in (
                base + ["--exclude-path-regex", tube_files],
                base
                + ["--include-path-regex", tube_files, "--exclude-method", "GET"]
                + ["--exclude-checks", "positive_data_acceptance"],
            ):
                print("$ " + " ".join(cmd), flush=True)
                rc = max(rc, subprocess.run(cmd).returncode)
            alive = server.poll() is None
            print(f"server still running after the fuzzing: {alive}")
            return rc if alive else 1
        finally:
            server.terminate()
            server.wait(30)


if __name__ == "__main__":
    raise SystemExit(main())

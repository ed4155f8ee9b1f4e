"""Compiling the kernels before they are needed: families of entry points, compiled in parallel worker processes.

numba compiles a kernel the first time it is called with new argument types, holding the interpreter lock for
seconds; a real-time loop must never be the one that calls first.  So every entry point a program can reach is
*warmed* before it runs: called once through the program's own code paths (each kernel gets the argument types
the program passes: a read-only array is another signature than a writable one).

A **family** is one warming function (``"module:function"``).  On an empty cache (a first start) numba would
compile them one after another under its global compile lock; :class:`Compiler` instead runs each family in a
worker process of its own (``python -m ctr_core.warm MODULE:FUNCTION``), at most ``jobs`` at once, so the two
cores of a small machine compile in parallel.  The workers fill numba's on-disk cache (``ctr_core/_cache.py``);
the program then only *loads* each family (well under a second) in its own process.  A worker is its own process
group: a server stopped during the first start leaves it to finish, so what it compiled is cached for the next
start (a compile cut short is never cached), and the server's own shutdown never interrupts LLVM.

A worker holds a lock on its family while it compiles (:func:`compile_alone`): two programs starting together
on an empty cache compile each family once; the second's worker waits, finds the family stamped and returns.

A family that finished is stamped in the cache folder (keyed on the sources, numba and Python), so a warm start
loads without starting any worker.  The stamp only saves time: a family whose cache turns out stale is simply
compiled in-process when it is loaded.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["CORE_FAMILIES", "Compiler", "Family", "load_family"]


@dataclass(frozen=True)
class Family:
    """One warming function: ``target`` = "module:function"; ``label`` says what it makes ready."""

    name: str
    target: str
    label: str
    after: tuple[str, ...] = ()  # families whose kernels this one calls: it starts once they are compiled


# The mechanics' families, in the order a first start needs them: the control loop's first (the critical path),
# beside it the loaded model (its own IVP), then those that call the loop's kernels (they load those from the
# cache instead of compiling them again), the maps last.
CORE_FAMILIES = (
    Family("loop", "ctr_core.warm:warm_loop", "control periods in every mode"),
    Family("loaded", "ctr_core.warm:warm_loaded", "the loaded model (a tip load)"),
    Family("landing", "ctr_core.warm:warm_landing", "the landing search after a snap", ("loop",)),
    Family("reach", "ctr_core.warm:warm_reach", "reach judgement and the saddle escape", ("loop",)),
    Family("entry", "ctr_core.warm:warm_entry", "the Python entry points (solve, wdls_step, simulate)", ("loop",)),
    Family("maps", "ctr_core.warm:warm_maps", "the S and σ_C maps, the tube-set check, the workspace", ("loop",)),
)


# ---------------------------------------------------------------------------------------------- the families
def _table3():
    from . import presets

    return presets.get("table3")


def _periods(trajectory, seconds: float, aware: bool, sign: float = 0.0) -> int:
    """``seconds`` of closed-loop periods on the Table 3 robot through ``simulate.control_period`` (the body of
    the live loop and of ``simulate()``), with the plant, the reach monitor and compliance ``sign`` (eq 20);
    returns the snaps.  Not through ``simulate()``: its post-processing (σ_C on every row) belongs to the entry
    family, and compiled in the families the loop waits for it held up the loop's start."""
    from .controller import Gains, JointLimits
    from .controller.reach import Monitor
    from .kinematics import DEFAULT_STEP
    from .plant import Plant
    from .simulate import ModelCache, control_period, home, reach_limit

    ts = _table3()
    gains, limits = Gains(), JointLimits.uniform(ts.n, 1e-3, 40e-3)
    g, lim = gains.to_array(), limits.to_array()
    q = home(ts.n, limits)
    plant = Plant(ts, q, max_step=DEFAULT_STEP)
    monitor, cache = Monitor(reach_limit(limits), gains.dt), ModelCache()
    snaps = 0
    for k in range(round(seconds / gains.dt)):
        t = k * gains.dt
        target = np.array(trajectory(t), dtype=np.float64)
        q, _, ev, _ = control_period(
            ts.params, plant, q, target, g, lim, aware, sign, abs(gains.aC), t, DEFAULT_STEP, monitor, False, cache
        )
        snaps += ev is not None
    return snaps


def warm_loop() -> None:
    """A few closed-loop periods in each mode (:func:`_periods`: the live loop's own body), and the display solves
    (backbone, compliance)."""
    from .controller import Gains, JointLimits
    from .kinematics import DEFAULT_STEP, WANT_BACKBONE, WANT_COMPLIANCE, kernel
    from .simulate import home

    target = np.array([0.0, -0.01, 0.06])
    for aware, sign in ((True, 0.0), (False, 0.0), (True, 1.0)):
        _periods(lambda t: target, 4 * Gains().dt, aware, sign)
    ts = _table3()
    empty = np.empty(0, np.int64)
    q0 = home(ts.n, JointLimits.uniform(ts.n, 1e-3, 40e-3))
    for want in (WANT_COMPLIANCE | WANT_BACKBONE, WANT_COMPLIANCE, WANT_BACKBONE):
        kernel(ts.params, q0, DEFAULT_STEP, 0.0, want, empty, 1e-6)


def warm_landing() -> None:
    """A stability-unaware torus until the robot has snapped and landed (the first snap starts at 0.37 s and
    lands at 0.385 s), and the widened landing search (phase 2 of plant.search_chunk) called directly."""
    from .kinematics import DEFAULT_STEP, WANT_STABILITY, kernel
    from .plant import search_chunk
    from .trajectories import Torus

    if not _periods(Torus(), 0.42, aware=False):  # the premise: a snap, so that the landing search ran
        raise RuntimeError("the landing family's torus did not snap")
    P = _table3().params
    q = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    alpha = kernel(P, q, DEFAULT_STEP, 0.0, np.int64(WANT_STABILITY), np.empty(0, np.int64), 1e-6).alpha
    unused = np.empty((0, 3))  # phase 2 reads neither the grid nor the starts; same types as the live search's
    search_chunk(
        P, 2, q[:3].copy(), q[3:].copy(), alpha, q[None, :3].copy(), np.ones(3), 2e-3, 0, 1, unused, unused,
        np.zeros(10), np.zeros(10),
    )  # fmt: skip


def warm_reach() -> None:
    """A regulation at the home tip: the robot settles, the reach monitor judges it and escapes the saddle."""
    from .trajectories import Regulation

    _periods(Regulation((0.0, 0.0, 0.06), 2.0), 2.0, aware=True)


def warm_loaded() -> None:
    """The loaded equilibrium with the live loop's argument types (a fresh ramp and a follow from the last one),
    and ``solve(tip_force=…)``."""
    from .kinematics import DEFAULT_STEP, solve
    from .kinematics.loaded import LOAD_MAX_ITER, LOAD_TOL, loaded_equilibrium

    ts = _table3()
    q = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    force, zero = np.array([0.0, -0.05, 0.0]), np.zeros(3)
    out = loaded_equilibrium(
        ts.params, q[:3].copy(), q[3:].copy(), force, zero, 0.0, DEFAULT_STEP, np.empty(0), LOAD_TOL, LOAD_MAX_ITER, 300
    )
    loaded_equilibrium(
        ts.params, q[:3].copy(), q[3:].copy(), force, zero, 0.004, DEFAULT_STEP, out[2], LOAD_TOL, LOAD_MAX_ITER, 30
    )
    solve(ts, q, tip_force=(0.0, 0.01, 0.0))
    solve(ts, q, tip_force=(0.0, 0.01, 0.0), load_from_tip=0.004)


def warm_entry() -> None:
    """The Python entry points scripts and the API call: wdls_step in each mode, solve, simulate's
    post-processing (σ_C filled in after a run)."""
    from .controller import MODE_COMPLIANCE, MODE_STABILITY, Gains, wdls_step
    from .kinematics import solve
    from .simulate import simulate
    from .trajectories import Torus

    ts = _table3()
    simulate(ts, Torus(), duration=0.05, stability_aware=True, compliance="max")
    q = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    g = Gains().to_array()
    lim = np.array([[1e-3] * 3, [40e-3] * 3])
    empty = np.empty(0, np.int64)
    for mode in (0, MODE_STABILITY, MODE_STABILITY | MODE_COMPLIANCE):
        wdls_step(ts.params, q, np.array([0.0, -0.03, 0.04]), g, lim, mode, 2e-3, empty)
    solve(ts, q)
    solve(ts, q, jacobian=False, compliance=False, backbone=False)


def warm_maps() -> None:
    """The relative-angle maps (S, σ_C), the tube-set check and the workspace (its grid solve, the flood fill and
    the refinement of the cells the grid left empty), on a small grid."""
    from . import workspace as W
    from .controller import JointLimits
    from .maps import relative_angle_map
    from .snapcheck import _min_over_angles

    ts = _table3()
    r = np.array([0.02, 0.02, 0.02])
    relative_angle_map(ts, r, resolution=2, compliance=True)
    relative_angle_map(ts, r, resolution=2, compliance=False)
    _min_over_angles(ts, r, {2: 3, 3: 3}, 3)
    grid = W.grid_for(ts, JointLimits.uniform(ts.n, 1e-3, 40e-3), 4, 3)
    out = W.solve_block(ts, grid.r_combos(), grid.thetas, 0.5)
    W.classify(grid, *(out[k] for k in ("S", "sigma_c", "R", "z", "ok")), 0.5, 2e-3, tubes=ts)


# ---------------------------------------------------------------------------------------------- loading
_LOADED: set[str] = set()  # families warmed in this process (compiled code stays loaded)
_LOCK = threading.Lock()


def load_family(family: Family) -> float:
    """Warm one family in this process (a load from numba's cache once a worker compiled it); seconds taken."""
    with _LOCK:
        if family.target in _LOADED:
            return 0.0
        t0 = time.perf_counter()
        _call(family.target)
        _LOADED.add(family.target)
        return time.perf_counter() - t0


def _call(target: str) -> None:
    module, _, fn = target.partition(":")
    getattr(importlib.import_module(module), fn)()


# ---------------------------------------------------------------------------------------------- stamps
def _stamp_dir() -> Path | None:
    from numba.core import config

    return Path(config.CACHE_DIR) / "ctr-teleop-warm" if config.CACHE_DIR else None


@functools.cache
def _sources() -> str:
    """ctr_core's sources hash, once a process (its numba cache folder was chosen by it at import, _cache.py)."""
    from ._cache import sources_hash

    return sources_hash()


def _stamp_key(family: Family) -> str:
    import numba

    h = hashlib.sha256()
    h.update(f"{numba.__version__} {sys.version} {_sources()} {family.target}".encode())
    spec = importlib.util.find_spec(family.target.partition(":")[0])
    if spec is not None and spec.origin and os.path.exists(spec.origin):
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()


def stamped(family: Family) -> bool:
    d = _stamp_dir()
    try:
        return d is not None and (d / family.name).read_text() == _stamp_key(family)
    except OSError:
        return False


def _stamp(family: Family) -> None:
    d = _stamp_dir()
    if d is None:
        return
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{family.name}.{os.getpid()}"
        tmp.write_text(_stamp_key(family))
        os.replace(tmp, d / family.name)
    except OSError:
        pass


# ---------------------------------------------------------------------------------------------- the compiler
@dataclass
class _Job:
    family: Family
    state: str = "waiting"  # waiting → compiling → compiled (a failed worker too: loading compiles it) → loaded
    proc: subprocess.Popen | None = None
    err: object = None  # the worker's stderr (a temporary file)
    started: float = float("nan")
    seconds: float = float("nan")
    error: str | None = None
    done: threading.Event = field(default_factory=threading.Event)


class Compiler:
    """Compiles ``families`` in worker processes, at most ``jobs`` at once, in the order given (module docstring).

    ``progress()`` gives (families compiled, total, the labels of those compiling now); :meth:`wait` blocks until
    the named families are compiled.  ``load`` families are then loaded into this process as each is ready
    (``ready(names)`` tells when they all are); the others (``load=False``) are only compiled, for the processes
    that run them (the maps' worker pool)."""

    def __init__(self, families, jobs: int | None = None, load=None):
        self.families = list(families)
        self.jobs = max(1, jobs or min(2, os.cpu_count() or 1))
        self._load = {f.name for f in self.families} if load is None else set(load)
        self._jobs = {f.name: _Job(f) for f in self.families}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = time.monotonic()
        self.error: str | None = None  # a family that could not be compiled or loaded (the program cannot start)

    # ------------------------------------------------------------------ reading
    def progress(self) -> dict:
        with self._lock:
            jobs = list(self._jobs.values())
        done = sum(j.state in ("compiled", "loaded") for j in jobs)
        return {
            "done": done,
            "total": len(jobs),
            "compiling": [j.family.label for j in jobs if j.state == "compiling"],
            "waiting": [j.family.label for j in jobs if j.state == "waiting"],
            "elapsed_s": round(time.monotonic() - self.t0, 1),
            "seconds": {j.family.name: round(j.seconds, 2) for j in jobs if np.isfinite(j.seconds)},
        }

    def compiled(self, name: str) -> bool:
        return self._jobs[name].state in ("compiled", "loaded")

    def ready(self, names) -> bool:
        """Every one of ``names`` is compiled and (if it is loaded here) loaded."""
        return all(self._jobs[n].done.is_set() for n in names)

    def wait(self, names, timeout: float | None = None) -> bool:
        t_end = None if timeout is None else time.monotonic() + timeout
        for n in names:
            left = None if t_end is None else max(0.0, t_end - time.monotonic())
            if not self._jobs[n].done.wait(left):
                return False
        return True

    # ------------------------------------------------------------------ running
    def start(self) -> Compiler:
        self._thread = threading.Thread(target=self._run, name="ctr-compile", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop starting workers (those running finish on their own and fill the cache); do not wait."""
        self._stop.set()

    def run(self) -> None:
        """Compile and load everything in the calling thread (scripts, tests)."""
        self._run()
        if self.error:
            raise RuntimeError(self.error)

    def _run(self) -> None:
        pending = []
        for f in self.families:
            if stamped(f):
                self._finish(self._jobs[f.name], 0.0)
            else:
                pending.append(self._jobs[f.name])
        running: list[_Job] = []
        while (pending or running) and not self._stop.is_set():
            for job in [j for j in pending if all(self.compiled(a) for a in j.family.after if a in self._jobs)]:
                if len(running) >= self.jobs:
                    break
                pending.remove(job)
                self._launch(job)
                running.append(job)
            for job in list(running):
                rc = job.proc.poll()
                if rc is None:
                    continue
                running.remove(job)
                if rc != 0:  # not stamped (the worker stamps what it compiled): loading it here compiles it
                    job.err.seek(0)
                    err = job.err.read().decode(errors="replace").strip().splitlines()
                    job.error = err[-1] if err else f"exit code {rc}"
                job.err.close()
                self._finish(job, time.monotonic() - job.started)
            self._load_ready()
            self._stop.wait(0.05)
        self._load_ready()

    def _launch(self, job: _Job) -> None:
        from numba.core import config

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        if config.CACHE_DIR:  # exactly this process's cache folder, whatever the worker would choose
            env["NUMBA_CACHE_DIR"] = config.CACHE_DIR
        job.started = time.monotonic()
        job.err = tempfile.TemporaryFile()  # not a pipe: a worker's warnings could fill it and block the worker
        job.proc = subprocess.Popen(
            [sys.executable, "-m", "ctr_core.warm", f"{job.family.name}={job.family.target}"],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=job.err,
            start_new_session=True,  # not stopped with the server: what it compiles is cached (module docstring)
        )
        with self._lock:
            job.state = "compiling"

    def _finish(self, job: _Job, seconds: float) -> None:
        with self._lock:
            job.seconds = seconds
            job.state = "compiled"
        if job.family.name not in self._load:
            job.done.set()

    def _load_ready(self) -> None:
        """Load, in order, every family to be loaded here whose worker is done (stops at the first still
        compiling, so the loop's family loads first)."""
        for f in self.families:
            job = self._jobs[f.name]
            if f.name not in self._load or job.state == "loaded":
                continue
            if job.state != "compiled":
                return
            try:
                load_family(f)
            except Exception as exc:  # a kernel that cannot be compiled at all: the program cannot start
                self.error = f"the kernels for {f.label} failed: {exc!r}"
            with self._lock:
                job.state = "loaded"
            job.done.set()


def compile_alone(family: Family) -> None:
    """Warm ``family`` holding a lock on it in the cache folder, so that two programs starting at once on an empty
    cache (two servers, two test workers) never compile one family twice: the second waits for the first, finds
    its stamp and returns without loading anything (its program loads the family itself).  The stamp is written
    here, under the lock.  Without a cache folder it just warms."""
    d = _stamp_dir()
    if d is None:
        _call(family.target)
        return
    import fcntl

    d.mkdir(parents=True, exist_ok=True)
    with open(d / f".{family.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or when the process dies
        if not stamped(family):
            _call(family.target)
            _stamp(family)


def main(argv=None) -> int:
    """``python -m ctr_core.warm NAME=MODULE:FUNCTION …``: warm those families in this process (a compile worker),
    each under its lock (:func:`compile_alone`)."""
    argv = sys.argv[1:] if argv is None else argv
    for arg in argv:
        name, _, target = arg.rpartition("=")
        compile_alone(Family(name or target, target, target))
    return 0


if __name__ == "__main__":
    sys.exit(main())

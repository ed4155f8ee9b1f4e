import numpy as np
import pytest

from ctr_core import Tube, TubeSet, presets

MM = 1e-3


def tube(which: str, **kw) -> Tube:
    """The Table 3 tube cross-sections of docs/model.md §7: 'T1', 'T2', 'T3', with the given lengths etc."""
    od, id_ = {"T1": (1.1, 1.0), "T2": (1.4, 1.3), "T3": (1.7, 1.6)}[which]
    return Tube(outer_diameter=od * MM, inner_diameter=id_ * MM, **kw)


def two_tube_c(t1, t2):
    """c = κ1κ2 (k1b k2b/(k1b+k2b)) (1/k1t + 1/k2t) (docs/model.md §3.3)."""
    k1, k2 = t1.bending_stiffness, t2.bending_stiffness
    return (
        t1.curvature * t2.curvature * (k1 * k2 / (k1 + k2)) * (1 / t1.torsional_stiffness + 1 / t2.torsional_stiffness)
    )


def full_overlap_pair(length):
    """T1 and T2, both fully curved (κ = 30) and of equal length [m]: with r = (0, length) they overlap fully."""
    return TubeSet(
        (
            tube("T1", length=length, straight_length=0.0, curvature=30.0),
            tube("T2", length=length, straight_length=0.0, curvature=30.0),
        )
    )


BROWSER_FILES = ("test_browser.py", "test_browser_replay.py")  # the files that drive chromium (tests/browser.py)


def pytest_collection_modifyitems(config, items):
    """Groups for pytest-xdist's ``--dist loadgroup`` (``./scripts/test`` runs two workers): each test file is one
    group (it runs on one worker with its module's server), and the files that drive chromium share one, so two
    browsers never draw at once (software WebGL takes a core each; a page starved of it reports its camera late)."""
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("browser" if name in BROWSER_FILES else name))


@pytest.fixture(scope="session", autouse=True)
def _temporary_files_stay_in_pytests_folder(tmp_path_factory):
    """Every temporary file of the run (this process's and every process a test starts: servers, browsers, Dask
    workers) goes under pytest's own temporary folder: a server a test kills with SIGKILL cannot remove its client
    page folder, and that folder must not stay behind in the machine's /tmp."""
    import tempfile

    mp = pytest.MonkeyPatch()
    mp.setenv("TMPDIR", str(tmp_path_factory.mktemp("tmp")))
    tempfile.tempdir = None  # gettempdir() reads TMPDIR again
    yield
    mp.undo()
    tempfile.tempdir = None


@pytest.fixture(scope="session", autouse=True)
def _kernels_compiled(_temporary_files_stay_in_pytests_folder):
    """Compile (or load) every kernel once before the first test, so a live loop under test never waits for numba
    in the middle of a timed check (a served app does the same in two parts, tests/test_session.py)."""
    from ctr_core import warm_up

    warm_up()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """A served App (control thread + viser + API on free ports), one per test module."""
    from app.live.server import App

    a = App(port=0, api_port=0, sessions_dir=tmp_path_factory.mktemp("sessions")).start()
    yield a
    a.stop()


@pytest.fixture
def sess(tmp_path):
    """A table3 Session whose loop is not running: tests step it with run_steps()."""
    from app.live.control.session import Session

    s = Session("table3", tmp_path)
    yield s
    s.stop()


def run_steps(session, steps: int) -> None:
    """Run ``steps`` control periods of a Session in the caller's thread."""
    for _ in range(steps):
        session.step_once()


@pytest.fixture(scope="session")
def table3():
    return presets.get("table3")


def kink_free(tubes, q, margin=1.5e-3):
    """True when no two breakpoints of the pose (β_i, onsets, ends, the plate) lie within `margin` [m]."""
    from ctr_core.joints import beta_from_r

    n = len(tubes)
    L = np.array([t.length for t in tubes])
    Ls = np.array([t.straight_length for t in tubes])
    beta = beta_from_r(L, np.asarray(q[n:], float).copy())
    pts = np.sort(np.r_[0.0, beta + Ls, beta + L])
    return bool(np.all(np.diff(pts) > margin))


def random_stable_poses(tubes, count, seed, s_min=0.5):
    """Seeded generic poses: tip 30–90 mm from the plate, S > s_min, away from kinks."""
    from ctr_core import solve

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        q = np.r_[rng.uniform(-np.pi, np.pi, 3), rng.uniform(3e-3, 38e-3, 3)]
        if not kink_free(tubes, q):
            continue
        st = solve(tubes, q, jacobian=False, compliance=False, backbone=False)
        if 0.03 <= np.linalg.norm(st.tip_position) <= 0.09 and st.stability > s_min and st.stable:
            out.append(q)
    return out

"""The ``ctr-teleop`` command line."""

from __future__ import annotations

import argparse
import math
import re
import sys
import time

import numpy as np


def _parse_q(text: str) -> np.ndarray:
    """'psi1,psi2,psi3,r1,r2,r3' in degrees and mm → q in rad and m."""
    vals = [float(v) for v in text.split(",")]
    if len(vals) % 2:
        raise argparse.ArgumentTypeError("give N tip angles (deg) then N exposed lengths (mm)")
    n = len(vals) // 2
    return np.r_[np.radians(vals[:n]), np.asarray(vals[n:]) * 1e-3]


def cmd_demo(args: argparse.Namespace) -> int:
    from ctr_core import presets, solve

    tubes = presets.get(args.preset)
    q = args.q if args.q is not None else np.r_[np.zeros(tubes.n), np.full(tubes.n, 0.02)]
    t0 = time.perf_counter()
    st = solve(tubes, q, smoothing=args.smoothing * 1e-3)
    dt = time.perf_counter() - t0
    np.set_printoptions(precision=5, suppress=True)
    n = tubes.n
    print(f"ctr-teleop demo — preset {tubes.name!r} ({n} tubes), headless")
    print(f"  joints: psi_L = {np.degrees(q[:n])} deg, r = {q[n:] * 1e3} mm")
    print(f"  actuators: alpha = {np.degrees(st.base_angles)} deg, beta = {st.beta * 1e3} mm")
    print(f"  tip position  = {st.tip_position * 1e3} mm")
    print(f"  stability S   = {st.stability:.6f}  ({'stable' if st.stable else 'UNSTABLE'})")
    print(f"  sigma_C       = {st.sigma_c * 1e3:.4f} mm/N")
    print(f"  C_f (mm/N)    =\n{st.compliance_force * 1e3}")
    print(f"  dalpha/dpsi_L =\n{st.dalpha_dpsi}")
    print(f"  position Jacobian (mm/rad | mm/mm) =\n{st.jacobian[:3] * np.r_[np.full(n, 1e3), np.ones(n)]}")
    compiled = " (it compiled the kernels: a first run on this machine only)" if dt > 1.0 else ""
    print(f"  backbone: {len(st.backbone)} nodes; the solve took {dt * 1e3:.1f} ms{compiled}")
    # the two-tube snap in one sweep: S along a relative rotation of tube 2 (paper Fig. 5 direction)
    print("  S along a rotation of tube 2 (tubes 1, 3 fixed):")
    for deg in range(0, 181, 30):
        qq = q.copy()
        qq[1] = np.radians(deg)
        s = solve(tubes, qq, jacobian=False, compliance=False, backbone=False)
        print(f"    psi_2L = {deg:3d} deg: S = {s.stability:9.4f} {'' if s.stable else '(unstable: would snap)'}")
    return 0


def _triple(text: str, what: str = "value", form: str = "a,b,c") -> tuple[float, float, float]:
    """'a,b,c' → three finite floats, as given (an argparse type; ``what`` and ``form`` word its errors)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {form}, got {text!r}") from None
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise argparse.ArgumentTypeError(f"{what} must be 3 finite numbers {form}, got {text!r}")
    return tuple(vals)


def _parse_point(text: str) -> tuple[float, float, float]:
    """'x,y,z' in mm → metres."""
    return tuple(v * 1e-3 for v in _triple(text, "point", "x,y,z in mm"))


def _scene_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scene mesh (anatomy, obstacles)")
    g.add_argument(
        "--scene", default=None, metavar="FILE", help="a mesh (STL, OBJ, PLY, OFF, glTF) placed in the base frame"
    )
    g.add_argument("--scene-units", choices=("mm", "m"), default="mm", help="the mesh file's units (default mm)")
    g.add_argument("--scene-offset", type=_triple, default=(0.0, 0.0, 0.0), metavar="X,Y,Z", help="translation [mm]")
    g.add_argument(
        "--scene-rotate", type=_triple, default=(0.0, 0.0, 0.0), metavar="RX,RY,RZ", help="XYZ Euler angles [deg]"
    )


def _scene_of(args):
    """The SceneMesh the flags describe, or None (a bad file: SceneError, one line)."""
    if getattr(args, "scene", None) is None:
        return None
    from app.obstacles import SceneMesh

    return SceneMesh.load(args.scene, args.scene_units, args.scene_offset, args.scene_rotate)


def scene_clearance(res, tubes, scene) -> None:
    """Fill a simulate() result's ``clearance`` column (the physical robot at every step) and its summary."""
    from ctr_core import solve

    lens = np.array([t.length for t in tubes])
    dia = np.array([t.outer_diameter for t in tubes])
    col = res.log["clearance"]
    for k, q in enumerate(res.log["q_physical"]):
        st = solve(tubes, q, jacobian=False, compliance=False, stability=False)
        col[k] = scene.clearance(st.backbone, st.backbone_s, np.asarray(st.beta) + lens, dia).clearance_m
    contact = col <= 0.0
    res.summary["scene"] = scene.name
    res.summary["min_clearance_mm"] = float(np.min(col) * 1e3) if len(col) else None
    res.summary["contact_steps"] = int(contact.sum())
    starts = np.flatnonzero(contact & ~np.r_[False, contact[:-1]])
    res.summary["contacts"] = [float(res.log["time"][i]) for i in starts]


def write_log_csv(res, path, trajectory: str) -> None:
    """One row per control step in the session log's schema (ctr_core/logschema.py), with the run's
    configuration as metadata."""
    from ctr_core import __version__, logschema

    logschema.write_csv(
        path,
        res.log,
        {"version": __version__, **res.config},
        text={"trajectory": trajectory, "preset": res.config["tubes"]},
    )


def cmd_simulate(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from ctr_core import presets
    from ctr_core.controller import Gains
    from ctr_core.simulate import simulate
    from ctr_core.trajectories import Regulation, Torus

    tubes = presets.get(args.preset)
    scene = _scene_of(args)  # a bad mesh is refused before the run
    gains = Gains(threshold=args.threshold)  # range-checked there (the API's [-1, 10])
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder (it is created if needed)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {args.out!r}: cannot create the folder ({exc.strerror or exc})") from None
    if args.trajectory == "torus":
        traj = Torus(
            args.major_radius * 1e-3,
            args.minor_radius * 1e-3,
            args.turns,
            args.z_offset * 1e-3,
            args.duration if args.duration is not None else 10.0,
        )
    else:
        if args.point is None:
            raise ValueError("--trajectory regulate needs --point x,y,z (mm)")
        traj = Regulation(args.point, args.duration if args.duration is not None else 10.0)
    res = simulate(
        tubes,
        traj,
        stability_aware=args.controller == "aware",
        compliance=args.compliance,
        gains=gains,
        limits=presets.limits(args.preset),
        resync=args.resync,
        paper_limits=args.paper_limits,
        priority=args.priority,
    )
    if scene is not None:
        scene_clearance(res, tubes, scene)
    write_log_csv(res, out / "log.csv", args.trajectory)
    summary = {**res.summary, "config": res.config, "snap_events": [e.to_dict() for e in res.snaps]}
    from ctr_core.logschema import strict_json

    (out / "summary.json").write_text(json.dumps(strict_json(summary), indent=2, allow_nan=False))
    from app.paper import plotting

    plotting.run_overview(
        res, out / "overview.png", f"{args.preset}, {args.trajectory}, {args.controller}, compliance {args.compliance}"
    )
    s = res.summary
    if math.isfinite(s["mean_model_error_mm"]):
        errors = (
            f"mean model error {s['mean_model_error_mm']:.3f} mm, mean physical error "
            f"{s['mean_physical_error_mm']:.3f} mm after the approach"
        )
    else:  # the approach (the tip within 2 mm of the target) never ended: no tracking phase to average
        errors = (
            f"the tip never came within 2 mm of the target (final model error {s['final_model_error_mm']:.3f} mm, "
            f"physical {s['final_physical_error_mm']:.3f} mm)"
        )
    sigma = (
        f", final sigma_C {s['final_sigma_c_mm_per_n']:.2f} mm/N" if math.isfinite(s["final_sigma_c_mm_per_n"]) else ""
    )
    print(
        f"{s['steps']} steps in {s['wall_time_s']:.2f} s: {s['snaps']} snap(s), min S {s['min_stability']:.4f}, {errors}{sigma}"
    )
    if not s["reachable"]:
        print(f"the target is out of reach: the robot settled {s['out_of_reach_mm']:.3f} mm from it")
    if scene is not None:
        print(
            f"scene {scene.name}: min clearance {s['min_clearance_mm']:.3f} mm, {len(s['contacts'])} contact(s), "
            f"{s['contact_steps']} steps in contact"
        )
    print(f"wrote {out / 'log.csv'}, {out / 'summary.json'}, {out / 'overview.png'}")
    if s["failed"]:
        print(f"ctr-teleop: run stopped early: {s['failed']}", file=sys.stderr)
        return 1
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from app.startcheck import StartError, check_start, server_ports

    try:  # before anything starts: a busy port or an unusable folder is one line at once
        check_start(args.host, server_ports(args.port, args.api_port, args.foxglove_port), args.sessions_dir)
    except StartError as exc:
        raise ValueError(str(exc)) from None
    if not args.loop_thread:  # the control process imports and loads its kernels beside the server's imports
        from app.live.control.prestart import prestart

        prestart()
    from app.live.server import serve
    from ctr_core import presets

    presets.get(args.preset)
    scene = _scene_of(args)
    try:
        return serve(
            args.preset, args.host, args.port, args.api_port, args.sessions_dir, token=args.token, scene=scene,
            dt=args.dt, process=not args.loop_thread, foxglove_port=args.foxglove_port,
        )  # fmt: skip
    except StartError as exc:  # a busy port, an unusable sessions folder: one line, exit code 2
        raise ValueError(str(exc)) from None


def cmd_replay(args: argparse.Namespace) -> int:
    from app.live.replay.serve import serve_replay
    from app.startcheck import StartError

    try:
        return serve_replay(args.file, args.host, args.port, args.api_port, token=args.token)
    except StartError as exc:
        raise ValueError(str(exc)) from None


def cmd_reproduce(args: argparse.Namespace) -> int:
    from app.paper import reproduce

    N = reproduce(args.out, progress_bar=not args.no_progress)
    print(f"reproduced in {N['total_wall_time_s']:.1f} s; see {args.out}/report.md")
    return 0


def _robot_options(p: argparse.ArgumentParser) -> None:
    """--preset NAME or --tubes FILE (a tube file, ctr_core/tubefile.py; main() checks and loads it)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="table3", help="table3 | table3-stiffness | table4")
    g.add_argument("--tubes", default=None, metavar="FILE", help="your own robot: a tube file (.toml or .json)")


def _simulate_options(s: argparse.ArgumentParser) -> None:
    """The options of one closed-loop run (shared by `simulate` and `sweep`)."""
    _robot_options(s)
    s.add_argument("--trajectory", choices=("torus", "regulate"), default="torus")
    s.add_argument("--controller", choices=("unaware", "aware"), default="aware")
    s.add_argument("--threshold", type=float, default=0.0, help=THRESHOLD_HELP)
    s.add_argument("--compliance", choices=("off", "max", "min"), default="off")
    s.add_argument(
        "--priority",
        choices=("weighted", "tracking"),
        default="weighted",
        help="how compliance meets tracking: weighted (eq 6, the paper) or tracking first (σ_C tuned in the "
        "tracking null space; the live app's default)",
    )
    s.add_argument("--major-radius", type=float, default=15.0, help="torus R [mm]")
    s.add_argument("--minor-radius", type=float, default=3.0, help="torus r [mm]")
    s.add_argument("--turns", type=float, default=5.0, help="torus helix turns N_T")
    s.add_argument("--z-offset", type=float, default=55.0, help="torus z_off [mm]")
    s.add_argument("--duration", type=float, default=None, help="seconds (default 10)")
    s.add_argument("--point", type=_parse_point, default=None, help="regulation target x,y,z [mm]")
    s.add_argument(
        "--resync", action="store_true", help="after each snap the model takes the physical robot's state (tip sensing)"
    )
    s.add_argument(
        "--paper-limits",
        action="store_true",
        help="eq 13's joint-limit weight taken literally (as reproduce does) instead of only toward a limit",
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    from app.studies.sweep import base_case, sweep
    from ctr_core import presets

    presets.get(args.preset)
    if args.trajectory == "regulate" and args.point is None:
        raise ValueError("--trajectory regulate needs --point x,y,z (mm)")
    changes = {
        k: getattr(args, k)
        for k in (
            "preset",
            "trajectory",
            "controller",
            "threshold",
            "compliance",
            "major_radius",
            "minor_radius",
            "turns",
            "z_offset",
        )
    }
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.point is not None:
        changes["point"] = [v * 1e3 for v in args.point]
    base = base_case(**changes)
    if not args.vary:
        raise ValueError("give at least one --vary NAME=v1,v2,... (or NAME=lo:hi with --samples)")
    r = sweep(
        base,
        args.vary,
        args.out,
        samples=args.samples,
        seed=args.seed,
        cluster=args.cluster,
        workers=args.workers,
        objective=args.objective,
        progress_bar=not args.no_progress,
    )
    print(
        f"{r['rows']} of {r['runs']} runs in {args.out}/summary.csv ({r['computed']} computed now, "
        f"{r['failed']} failed) in {r['wall_time_s']:.1f} s; report: {args.out}/report.md"
    )
    return 0


def cmd_map(args: argparse.Namespace) -> int:
    from app.studies.bigmap import compute, write
    from ctr_core import presets

    presets.get(args.preset)
    r = tuple(v * 1e-3 for v in args.r) if args.r is not None else (0.02, 0.02, 0.02)
    data = compute(
        args.kind,
        args.preset,
        r=r,
        resolution=args.resolution,
        samples=args.samples,
        seed=args.seed,
        bins=args.bins,
        chunk=args.chunk,
        cluster=args.cluster,
        workers=args.workers,
        serial=args.serial,
        progress_bar=not args.no_progress,
    )
    files = write(args.kind, data, args.out, args.preset)
    print(f"map {args.kind}: {data['chunks']} chunks in {data['wall_time_s']:.1f} s -> {', '.join(files)}")
    return 0


def cmd_workspace(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.studies.workspace import run
    from ctr_core import presets

    tubes, limits = presets.get(args.preset), presets.limits(args.preset)
    name = Path(args.preset).stem if args.tubes else args.preset
    s = run(
        tubes, limits, args.out, name=name, threshold=args.threshold, cell_mm=args.cell, angles=args.angles,
        lengths=args.lengths, traditional=args.traditional, cluster=args.cluster, workers=args.workers,
        serial=args.serial, progress=not args.no_progress,
    )  # fmt: skip
    a = s["area_mm2"]
    print(
        f"workspace of {name} at S* = {args.threshold:g}: reachable {a['reachable']:.0f} mm², stable "
        f"{a['stable']:.0f} mm², connected {a['connected']:.0f} mm² (solved in {s['solve_seconds']:.1f} s)"
    )
    if "traditional" in s:
        t = s["traditional"]
        print(
            f"traditional design (κ × {t['curvature_scale_c']:.3f}): connected {t['area_mm2']['connected']:.0f} mm²;"
            f" connected volume ratio {s['connected_volume_ratio']:.2f}"
        )
    print(f"wrote {args.out}/cells.parquet, summary.json, workspace.png, report.md")
    return 0


def cmd_design(args: argparse.Namespace) -> int:
    from app.studies.design import run
    from ctr_core import presets

    rows = run(
        presets.get(args.preset), presets.limits(args.preset), args.vary, args.out, samples=args.samples,
        seed=args.seed, objective=args.objective, threshold=args.threshold, cluster=args.cluster,
        workers=args.workers, serial=args.serial, progress=not args.no_progress,
    )  # fmt: skip
    failed = sum(1 for r in rows if "error" in r)
    print(f"design: {len(rows)} designs ({failed} could not be made) in {rows[0]['seconds_total']:.0f} s -> "
          f"{args.out}/report.md, designs.csv, best-1.toml …")  # fmt: skip
    return 0


THRESHOLD_HELP = "stability threshold S* (default 0)"


def _grid_study_options(p: argparse.ArgumentParser) -> None:
    """What `map`, `workspace` and `design` share: --serial, --out and the engine's options."""
    p.add_argument("--serial", action="store_true", help="compute in this process, without Dask")
    p.add_argument("--out", required=True)
    _engine_options(p)


def _engine_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cluster",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run on this Dask scheduler (default: an embedded LocalCluster on 127.0.0.1)",
    )
    p.add_argument("--workers", type=int, default=None, help="embedded workers (default: one per core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ctr-teleop", description=__doc__.replace("``", ""))
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="solve one pose headless and print what the model computes")
    _robot_options(d)
    d.add_argument(
        "--q",
        type=_parse_q,
        default=None,
        metavar="DEG,..,MM,..",
        help="joints: N tip angles in degrees then N exposed lengths in mm (default: home)",
    )
    d.add_argument("--smoothing", type=float, default=0.0, help="curvature smoothing width in mm (default 0)")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="closed-loop simulation: controller + snapping physical robot, dt = 5 ms")
    _simulate_options(s)
    s.add_argument("--out", required=True, help="output folder (log.csv, summary.json, overview.png)")
    _scene_options(s)
    s.set_defaults(func=cmd_simulate)

    w = sub.add_parser(
        "sweep",
        help="a grid or random sample of closed-loop simulations on Dask",
        description="Base case: every simulate option.  --vary NAME=v1,v2,... (grid) or NAME=lo:hi "
        "with --samples N (random).  Names: threshold, a0, aD, bT, bR, aJ, aS, aC, kC, "
        "alpha_c (signed), compliance, controller, major_radius, minor_radius, z_offset "
        "(mm), turns, duration (s), curvature1..3 (1/m), straight_length1..3 (mm), "
        "length1..3 (mm).",
    )
    _simulate_options(w)
    w.add_argument("--vary", action="append", default=[], metavar="NAME=VALUES", help="repeatable")
    w.add_argument("--samples", type=int, default=None, help="random designs from the lo:hi ranges")
    w.add_argument("--seed", type=int, default=0)
    w.add_argument(
        "--objective",
        default="snaps,mean_physical_error_mm",
        help="summary keys to rank by, in order (lower is better)",
    )
    w.add_argument("--out", required=True, help="results folder (parts/, summary.csv, report.md, plots)")
    _engine_options(w)
    w.set_defaults(func=cmd_sweep)

    ws = sub.add_parser(
        "workspace",
        help="the (R, z) workspace: reachable, stable, connected to home through S >= S*, the sigma_C range there",
    )
    _robot_options(ws)
    ws.add_argument("--threshold", type=float, default=0.0, help=THRESHOLD_HELP)
    ws.add_argument("--cell", type=float, default=2.0, help="(R, z) cell size [mm] (default 2)")
    ws.add_argument("--angles", type=int, default=None, help="grid points per relative tip angle (default 36)")
    ws.add_argument("--lengths", type=int, default=None, help="grid points per exposed length (default 14)")
    ws.add_argument(
        "--traditional",
        action="store_true",
        help="also the traditional design: every precurvature scaled by the largest c <= 1 that cannot snap",
    )
    _grid_study_options(ws)
    ws.set_defaults(func=cmd_workspace)

    dz = sub.add_parser("design", help="tube designs searched on Dask, scored by their connected workspace")
    _robot_options(dz)
    dz.add_argument("--vary", action="append", required=True, metavar="NAME=LO:HI", help="a tube parameter to vary")
    dz.add_argument("--samples", type=int, default=None, help="random designs within the ranges")
    dz.add_argument("--seed", type=int, default=0)
    dz.add_argument("--objective", choices=("connected_volume", "sigma_range", "both"), default="connected_volume")
    dz.add_argument("--threshold", type=float, default=0.0, help=THRESHOLD_HELP)
    _grid_study_options(dz)
    dz.set_defaults(func=cmd_design)

    m = sub.add_parser("map", help="large S / sigma_C / workspace maps in chunks on Dask")
    m.add_argument("kind", choices=("stability", "compliance", "workspace"))
    _robot_options(m)
    m.add_argument(
        "--r",
        type=lambda t: tuple(float(v) for v in t.split(",")),
        default=None,
        help="exposed lengths r1,r2,r3 [mm] for the angle maps (default 20,20,20)",
    )
    m.add_argument("--resolution", type=int, default=201, help="grid points per angle (stability/compliance)")
    m.add_argument("--samples", type=int, default=100_000, help="random poses (workspace)")
    m.add_argument("--bins", type=int, default=60, help="R bins (z gets twice as many) for the workspace")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--chunk", type=int, default=20_000, help="solves per task")
    _grid_study_options(m)
    m.set_defaults(func=cmd_map)

    v = sub.add_parser("serve", help="the browser teleoperation simulator (viser 3D view + FastAPI)")
    _robot_options(v)
    v.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    v.add_argument("--port", type=int, default=8080, help="viser 3D view port (default 8080)")
    v.add_argument("--api-port", type=int, default=8000, help="FastAPI port (default 8000)")
    v.add_argument("--sessions-dir", default="sessions", help="where session logs go (default ./sessions)")
    v.add_argument(
        "--foxglove-port",
        type=int,
        default=None,
        help="also serve the robot live to the Foxglove app on this port (app/live/foxglove/bridge.py; off unless given; "
        "same host and token rules as the other ports)",
    )
    v.add_argument(
        "--loop-thread",
        action="store_true",
        help="run the control loop as a thread of the server instead of its own process (the baseline that "
        "bench/realtime.py compares with)",
    )
    v.add_argument(
        "--dt",
        type=float,
        default=None,
        help="control period in s, 0.001 to 0.02 (default 0.005: 200 Hz; 0.001: 1 kHz, the haptic rate)",
    )
    v.add_argument(
        "--token",
        default=None,
        help="the token the API and the viewer ask for (default: none on loopback, a new random one otherwise)",
    )
    _scene_options(v)
    v.set_defaults(func=cmd_serve)

    rp = sub.add_parser("replay", help="open a saved session log in the viewer: a timeline, play/pause, speed")
    rp.add_argument("file", help="a session folder, or an exported log.parquet / log.csv / log.json / log.mcap")
    rp.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    rp.add_argument("--port", type=int, default=8080, help="viser 3D view port (default 8080)")
    rp.add_argument("--api-port", type=int, default=8000, help="replay API port (default 8000)")
    rp.add_argument("--token", default=None, help="as for serve")
    rp.set_defaults(func=cmd_replay)

    r = sub.add_parser("reproduce", help="rerun the paper's simulations (Figs 4-9, §4.2) into figures and a report")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_reproduce)
    return p


_NEGATIVE_LIST = re.compile(r"^-[0-9.][0-9.,eE+-]*$")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--point -3,0,60`` → ``--point=-3,0,60``: argparse would read a leading '-' as an option."""
    out: list[str] = []
    for a in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(a):
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    try:
        if getattr(args, "tubes", None):  # a tube file: checked here (one line naming the tube and the field)
            from pathlib import Path

            from ctr_core import presets

            args.preset = str(Path(args.tubes).resolve())
            presets.get(args.preset)
        return args.func(args)
    except ValueError as exc:
        print(f"ctr-teleop: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

"""The ``ctr-teleop`` command line."""

from __future__ import annotations

import argparse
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
    print(f"  backbone: {len(st.backbone)} nodes; first solve took {dt * 1e3:.1f} ms (includes compilation "
          f"on a cold cache)")
    # the two-tube snap in one sweep: S along a relative rotation of tube 2 (paper Fig. 5 direction)
    print("  S along a rotation of tube 2 (tubes 1, 3 fixed):")
    for deg in range(0, 181, 30):
        qq = q.copy()
        qq[1] = np.radians(deg)
        s = solve(tubes, qq, jacobian=False, compliance=False, backbone=False)
        print(f"    psi_2L = {deg:3d} deg: S = {s.stability:9.4f} {'' if s.stable else '(unstable: would snap)'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ctr-teleop", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="solve one pose headless and print what the model computes")
    d.add_argument("--preset", default="table3", help="table3 | table3-stiffness | table4")
    d.add_argument("--q", type=_parse_q, default=None, metavar="DEG,..,MM,..",
                   help="joints: N tip angles in degrees then N exposed lengths in mm (default: home)")
    d.add_argument("--smoothing", type=float, default=0.0, help="curvature smoothing width in mm (default 0)")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"ctr-teleop: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

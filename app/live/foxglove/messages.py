"""Foxglove messages of a Snapshot: what the live bridge (bridge.py) sends and the MCAP file (mcapfile.py) stores.

One function per channel, all from a :class:`~app.live.control.snapshot.Snapshot` (SI units, the base frame):

- ``/robot`` (``foxglove.SceneUpdate``): entity ``robot`` with each tube's backbone as a line strip as wide as the
  tube (its outer diameter, in metres), in the tube's legend colour (app/live/view/drawing.py's ``TUBE_COLOURS``), the tip as a sphere
  coloured by S (drawing.py's ``cue_colour``) and the target (red, amber when out of reach); entity ``model``, the
  model's ghost while it differs from the physical robot; ``compliance``, the compliance ellipsoid {C_f·f : |f| = F}
  when asked for; ``scene``, the scene mesh (sent once per subscriber: :func:`scene_entity`).
- ``/tf`` (``foxglove.FrameTransforms``): ``world`` → ``base`` (identity) and ``base`` → ``tip`` (the physical tip
  and the Bishop frame there).
- ``/joint_states`` (``foxglove.JointStates``): ``psi1..N`` [rad] and ``r1..N`` [m] of the physical robot (the
  project's q convention, docs/model.md), ``model/psi1..N``, ``model/r1..N`` of the model.
- ``/stability`` and ``/compliance``: JSON with units in the names (:data:`STABILITY_SCHEMA`,
  :data:`COMPLIANCE_SCHEMA`).

Every message's own timestamp is the **simulation time** of its step (``time_s``); the MCAP file's ``log_time`` and
the live server's send time are the wall clock.
"""

from __future__ import annotations

import json
import math

import numpy as np
from foxglove import Channel, Schema
from foxglove.channels import FrameTransformsChannel, JointStatesChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    JointState,
    JointStates,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from app.live.view.drawing import TARGET_OK, TARGET_OUT, TUBE_COLOURS, cue_colour

FRAME = "base"  # the robot's base frame (docs/model.md): z along the tubes at home
SPACING = 2.5e-3  # m: the line strips' largest step along the backbone
QUANTUM = 2.0**-20  # m (0.95 µm): the line strips' points are drawn on this grid
DRAWN_TOL = 1e-6  # m: the bridge sends /robot again once anything drawn has moved this far
GHOST_ALPHA = 0.3
TIP_DIAMETER = 2.2e-3  # m, as drawn in the 3D view
TARGET_DIAMETER = 1.4e-3  # m
ELLIPSOID_COLOUR = (150, 80, 200, 0.25)
SCENE_COLOUR = (190, 175, 160, 0.55)


def _json_schema(title: str, props: dict[str, str]) -> dict:
    types = {"number": {"type": "number"}, "boolean": {"type": "boolean"}, "string": {"type": "string"}}
    return {"title": title, "type": "object", "properties": {k: types[t] for k, t in props.items()}}


STABILITY_SCHEMA = _json_schema(
    "ctr_teleop.Stability",
    {
        "time_s": "number",  # simulation time
        "S": "number",  # Gilbert's stability measure of the physical robot (docs/model.md §4; 1: dimensionless)
        "S_model": "number",
        "S_star": "number",  # the threshold S*
        "stability_aware": "boolean",
        "snapping": "boolean",
        "snaps": "number",  # snaps so far in this session
    },
)
COMPLIANCE_SCHEMA = _json_schema(
    "ctr_teleop.Compliance",
    {
        "time_s": "number",
        "sigma_c_m_per_n": "number",  # σ_C of the physical robot (largest singular value of C_f)
        "sigma_c_mm_per_n": "number",
        "mode": "string",  # off | max | min
        "priority": "string",  # tracking | weighted (eq 6)
        "hold": "number",  # ctr_core/controller/priority.py HOLD_*: what stops σ_C tuning (0: tuning or off)
    },
)


EVENTS_SCHEMA = {"title": "ctr_teleop.Event", "type": "object"}  # one line of events.jsonl (app/live/control/log.py)


def json_channel(topic: str, schema: dict, ctx) -> Channel:
    """A JSON channel on the SDK Context ``ctx`` whose schema is named by its title (as Foxglove lists it)."""
    return Channel(
        topic,
        schema=Schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()),
        message_encoding="json",
        context=ctx,
    )


class Channels:
    """The Foxglove channels of the module docstring on an SDK Context of their own (the live bridge's, or one
    MCAP file's): nothing else of the process logs to them."""

    def __init__(self, ctx):
        self.robot = SceneUpdateChannel("/robot", context=ctx)
        self.tf = FrameTransformsChannel("/tf", context=ctx)
        self.joints = JointStatesChannel("/joint_states", context=ctx)
        self.stability = json_channel("/stability", STABILITY_SCHEMA, ctx)
        self.compliance = json_channel("/compliance", COMPLIANCE_SCHEMA, ctx)
        self.events = json_channel("/events", EVENTS_SCHEMA, ctx)

    def log_state(self, snap, wants=lambda topic: True, log_time: int | None = None) -> None:
        """``/tf``, ``/joint_states``, ``/stability`` and ``/compliance`` of one snapshot, those ``wants(topic)``
        asks for (the bridge: the subscribed ones), at ``log_time`` [ns] (None: now)."""
        kw = {} if log_time is None else {"log_time": log_time}
        for topic, channel, make in (
            ("/tf", self.tf, lambda: frame_transforms(snap)),
            ("/joint_states", self.joints, lambda: joint_states(snap.time_s, snap.q_physical, snap.q_model, snap.n)),
            ("/stability", self.stability, lambda: dumps(stability(snap))),
            ("/compliance", self.compliance, lambda: dumps(compliance(snap))),
        ):
            if wants(topic):
                channel.log(make(), **kw)


def stamp(t: float) -> Timestamp:
    """A message timestamp of a non-negative time [s]."""
    t = max(float(t), 0.0)
    sec = int(math.floor(t))
    return Timestamp(sec=sec, nsec=min(int(round((t - sec) * 1e9)), 999_999_999))


def _colour(rgb, a: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)


POSE = Pose(orientation=Quaternion(w=1.0))


def _sphere(centre, diameters, rgb, a: float = 1.0, orientation: Quaternion | None = None) -> SpherePrimitive:
    dx, dy, dz = (float(d) for d in diameters) if np.ndim(diameters) else (float(diameters),) * 3
    x, y, z = (float(c) for c in centre)
    return SpherePrimitive(
        pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=orientation or Quaternion(w=1.0)),
        size=Vector3(x=dx, y=dy, z=dz),
        color=_colour(rgb, a),
    )


def tube_lines(points, s, ends, diameters, alpha: float = 1.0) -> list[LinePrimitive]:
    """One line strip per tube, as wide as its outer diameter ``diameters`` (N,) [m], over the section where it is
    the outermost (from the distal end of the tube around it, or from the plate, to its own distal end ``ends``
    (N,) [m]): inside the tubes around it, it could not be seen.  The backbone ``points`` (k, 3) [m] at arc
    lengths ``s`` (k,) [m] from the plate, sampled every SPACING or closer."""
    points, s = np.asarray(points, np.float64), np.asarray(s, np.float64)
    s0, s1 = float(s[0]), float(s[-1])
    ends = [min(max(float(e), s0), s1) for e in ends]
    si, counts = [], []
    for i, d in enumerate(ends):
        a = min(ends[i + 1] if i + 1 < len(ends) else s0, d)  # tube i+1 holds tube i (docs/model.md)
        k = max(math.ceil((d - a) / SPACING) + 1, 2)
        h = (d - a) / (k - 1)
        si += [a + h * j for j in range(k)]
        counts.append(k)
    si = np.array(si)
    xyz = np.empty((len(si), 3))
    for c in range(3):
        xyz[:, c] = np.interp(si, s, points[:, c])
    xyz = (np.round(xyz / QUANTUM) * QUANTUM).tolist()  # trailing zero bits: the MCAP file's zstd compresses them
    out, at = [], 0
    for i, (k, w) in enumerate(zip(counts, diameters)):
        out.append(
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                pose=POSE,
                thickness=float(w),
                scale_invariant=False,
                points=[Point3(x=x, y=y, z=z) for x, y, z in xyz[at : at + k]],
                color=_colour(TUBE_COLOURS[i % len(TUBE_COLOURS)], alpha),
            )
        )
        at += k
    return out


def _quaternion(R) -> Quaternion:
    """The unit quaternion of a rotation matrix R (3, 3)."""
    R = np.asarray(R, np.float64)
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    return Quaternion(x=x / n, y=y / n, z=z / n, w=w / n)


def ellipsoid(tip, compliance_f, force: float) -> SpherePrimitive:
    """The compliance ellipsoid {tip + C_f·f : |f| = force [N]} (C_f (3, 3) [m/N], symmetric): a sphere scaled along
    C_f's eigenvectors by 2·force·|λ_k|, its diameters."""
    C = np.asarray(compliance_f, np.float64)
    lam, V = np.linalg.eigh((C + C.T) / 2)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return _sphere(tip, 2 * force * np.abs(lam), ELLIPSOID_COLOUR[:3], ELLIPSOID_COLOUR[3], _quaternion(V))


def scene_update(snap, ellipsoid_force: float = 0.0) -> SceneUpdate:
    """``/robot``: the physical robot, its tip (coloured by S), the target, the model's ghost when it differs and,
    with ``ellipsoid_force`` > 0 [N], the compliance ellipsoid."""
    ts = stamp(snap.time_s)
    spheres = [
        _sphere(snap.tip_physical, TIP_DIAMETER, cue_colour(snap.stability_physical, snap.threshold)),
        _sphere(snap.target, TARGET_DIAMETER, TARGET_OK if snap.reachable else TARGET_OUT),
    ]
    robot = SceneEntity(
        timestamp=ts,
        frame_id=FRAME,
        id="robot",
        lines=tube_lines(snap.backbone_physical, snap.backbone_physical_s, snap.tube_ends, snap.outer_diameters),
        spheres=spheres,
    )
    entities, deletions = [robot], []
    if snap.backbone_model is not None:
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="model",
                lines=tube_lines(
                    snap.backbone_model, snap.backbone_model_s, snap.tube_ends, snap.outer_diameters, GHOST_ALPHA
                ),
            )
        )
    else:
        deletions.append(SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id="model"))
    if ellipsoid_force > 0 and snap.compliance_f is not None:
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="compliance",
                spheres=[ellipsoid(snap.tip_physical, snap.compliance_f, ellipsoid_force)],
            )
        )
    else:
        deletions.append(SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id="compliance"))
    return SceneUpdate(deletions=deletions, entities=entities)


def drawn(snap, ellipsoid_force: float = 0.0) -> tuple:
    """What :func:`scene_update` draws of a snapshot: compare two with :func:`same`."""
    return (
        snap.backbone_physical,
        snap.backbone_model,
        snap.tip_physical,
        snap.target,
        None if ellipsoid_force <= 0 or snap.compliance_f is None else snap.compliance_f * ellipsoid_force,
        bool(snap.reachable),
        cue_colour(snap.stability_physical, snap.threshold),
        ellipsoid_force,
    )


def same(a: tuple | None, b: tuple, tol: float = DRAWN_TOL) -> bool:
    """Two :func:`drawn` keys whose pictures differ by less than ``tol`` [m] anywhere (a robot settling on its
    target creeps by nanometres: no new frame for that)."""
    if a is None or a[5:] != b[5:]:
        return False
    for x, y in zip(a[:5], b[:5]):
        if (x is None) != (y is None):
            return False
        if x is not None and (x.shape != y.shape or np.max(np.abs(x - y)) > tol):
            return False
    return True


def scene_entity(mesh, time_s: float) -> SceneUpdate:
    """``/robot``'s ``scene`` entity: the scene mesh (app/obstacles.SceneMesh: vertices (V, 3) [m], faces (F, 3)), or
    its deletion when ``mesh`` is None."""
    ts = stamp(time_s)
    if mesh is None:
        return SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id="scene")]
        )
    v = np.asarray(mesh.vertices, np.float64).tolist()
    tri = TriangleListPrimitive(
        pose=POSE,
        points=[Point3(x=x, y=y, z=z) for x, y, z in v],
        indices=np.asarray(mesh.faces, np.int64).ravel().tolist(),  # shared vertices, each triangle by index
        color=_colour(SCENE_COLOUR[:3], SCENE_COLOUR[3]),
    )
    return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id=FRAME, id="scene", triangles=[tri])])


def frame_transforms(snap) -> FrameTransforms:
    """``/tf``: world → base (identity), base → tip (the physical tip, the Bishop frame there)."""
    ts = stamp(snap.time_s)
    rot = Quaternion(w=1.0)
    if snap.frames_physical is not None and len(snap.frames_physical):
        rot = _quaternion(snap.frames_physical[-1])
    p = snap.tip_physical
    return FrameTransforms(
        transforms=[
            FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=FRAME, rotation=Quaternion(w=1.0)),
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME,
                child_frame_id="tip",
                translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=rot,
            ),
        ]
    )


def joint_states(time_s: float, q_physical, q_model, n: int) -> JointStates:
    """``/joint_states``: tip angles ψ [rad] and exposed lengths r [m] of the physical robot and of the model."""
    joints = []
    for prefix, q in (("", q_physical), ("model/", q_model)):
        joints += [JointState(name=f"{prefix}psi{i + 1}", position=float(q[i])) for i in range(n)]
        joints += [JointState(name=f"{prefix}r{i + 1}", position=float(q[n + i])) for i in range(n)]
    return JointStates(timestamp=stamp(time_s), joints=joints)


def stability(snap) -> dict:
    """``/stability``: S of the physical robot and of the model, S*, the mode (JSON, STABILITY_SCHEMA)."""
    return {
        "time_s": float(snap.time_s),
        "S": _num(snap.stability_physical),
        "S_model": _num(snap.stability),
        "S_star": float(snap.threshold),
        "stability_aware": bool(snap.stability_aware),
        "snapping": bool(snap.snapping),
        "snaps": len(snap.snaps),
    }


def compliance(snap) -> dict:
    """``/compliance``: σ_C of the physical robot [m/N and mm/N], the compliance mode (JSON, COMPLIANCE_SCHEMA)."""
    s = _num(snap.sigma_c)
    return {
        "time_s": float(snap.time_s),
        "sigma_c_m_per_n": s,
        "sigma_c_mm_per_n": None if s is None else s * 1e3,
        "mode": snap.compliance,
        "priority": snap.priority,
        "hold": int(snap.compliance_hold),
    }


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def dumps(msg: dict) -> bytes:
    return json.dumps(msg, allow_nan=False).encode()

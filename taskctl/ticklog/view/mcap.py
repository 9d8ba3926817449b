"""A tick log as an MCAP recording that Foxglove opens: one topic per channel, JSON messages.

Every message is JSON with a JSON schema; log times are the simulated time (ns since the
run started). Topics:

===================  =========================  ==============================================
topic                schema                     from the tick log
===================  =========================  ==============================================
/tree/structure      taskctl.TreeStructure      the start line's tree (names, types, parameters), once
/tree/status         taskctl.NodeStatus         each status line (node, path, status, feedback)
/tf                  foxglove.FrameTransform    ``world`` -> ``tool`` (each ``sample.tcp``), ``tool`` ->
                                                ``camera`` (the start line's mount, once), ``world`` ->
                                                ``gear`` (the tool while ``/grasp/gear_in_hand``, then
                                                where it was let go), ``world`` -> ``platform`` and
                                                ``peg`` (each estimate written to the blackboard)
/wrench              taskctl.Wrench             ``sample.wrench`` (N, N m, world-aligned axes)
/tcp_pose            foxglove.PoseInFrame       ``sample.tcp`` (m; tool pointing down, yaw)
/gripper             taskctl.Scalar             ``sample.gripper`` (m)
/peg_offset          taskctl.Offset             ``sample.peg_offset`` (m, peg estimate - tool)
/policy/action       taskctl.Action             ``action`` lines (m, the policy's dx, dy)
/events              taskctl.Event              ``fault``, ``recovery`` and ``safety`` lines
/blackboard          taskctl.BlackboardWrite    each logged blackboard change
/camera/<node>       foxglove.CompressedImage   ``image`` lines (JPEG, every frame a leaf read), one
                                                topic per node, in the ``camera`` frame
/detection           taskctl.Detection          the detection made on an image (px)
===================  =========================  ==============================================

The ``foxglove.*`` schemas follow Foxglove's published message schemas (their JSON encoding:
``bytes`` as base64), so the 3D, Image and Plot panels read them without a converter. The
part frames are what the robot measured and estimated (the tool's forward kinematics, the
detector's estimate), never the simulator's truth.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeGuard

from mcap.writer import Writer

from taskctl.core import keys
from taskctl.core.io import atomic_write_bytes
from taskctl.ticklog.view.reader import RunLog

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": {"timestamp": _TIME, **props}}


_TREE_NODE = {"type": "object", "properties": {
    "name": {"type": "string"}, "path": {"type": "string"}, "type": {"type": "string"}, "kind": {"type": "string"},
    "node_type": {"type": "string"}, "params": {"type": "object"},
    "children": {"type": "array", "items": {"$ref": "#/$defs/node"}}}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "taskctl.TreeStructure": {**_obj(root={"$ref": "#/$defs/node"}), "$defs": {"node": _TREE_NODE}},
    "foxglove.FrameTransform": _obj(parent_frame_id={"type": "string"}, child_frame_id={"type": "string"},
                                    translation=_VEC, rotation=_QUAT),
    "taskctl.NodeStatus": _obj(node={"type": "string"}, path={"type": "string"}, type={"type": "string"},
                               status={"type": "string"}, feedback={"type": "string"}),
    "taskctl.Wrench": _obj(force=_VEC, torque=_VEC),
    "foxglove.PoseInFrame": _obj(frame_id={"type": "string"},
                                 pose={"type": "object", "properties": {"position": _VEC, "orientation": _QUAT}}),
    "taskctl.Scalar": _obj(value={"type": "number"}),
    "taskctl.Offset": _obj(dx={"type": "number"}, dy={"type": "number"}),
    "taskctl.Action": _obj(node={"type": "string"}, dx={"type": "number"}, dy={"type": "number"}),
    "taskctl.Event": _obj(kind={"type": "string"}, message={"type": "string"}),
    "taskctl.BlackboardWrite": _obj(key={"type": "string"}, value={}),
    "foxglove.CompressedImage": _obj(frame_id={"type": "string"},
                                     data={"type": "string", "contentEncoding": "base64"},
                                     format={"type": "string"}),
    "taskctl.Detection": _obj(node={"type": "string"}, box={"type": "array", "items": {"type": "number"}},
                              confidence={"type": "number"}),
}
TOPICS: dict[str, str] = {
    "/tree/structure": "taskctl.TreeStructure", "/tf": "foxglove.FrameTransform", "/tree/status": "taskctl.NodeStatus", "/wrench": "taskctl.Wrench", "/tcp_pose": "foxglove.PoseInFrame",
    "/gripper": "taskctl.Scalar", "/peg_offset": "taskctl.Offset", "/policy/action": "taskctl.Action",
    "/events": "taskctl.Event", "/blackboard": "taskctl.BlackboardWrite", "/detection": "taskctl.Detection",
}


def _stamp(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _tool_down(x: float, y: float, z: float, yaw: float) -> dict[str, Any]:
    """The tcp pose as position + quaternion of rotz(yaw) @ rotx(pi) (the tool pointing down)."""
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": math.cos(yaw / 2), "y": math.sin(yaw / 2), "z": 0.0, "w": 0.0}}


def _transform(t: float, parent: str, child: str, pose: dict[str, Any]) -> dict[str, Any]:
    return {"timestamp": _stamp(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": pose["position"], "rotation": pose["orientation"]}


def _numbers(v: Any, n: int) -> TypeGuard[list[float]]:
    return (isinstance(v, list) and len(v) == n
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v))


def _point(p: Any) -> dict[str, Any] | None:
    """A blackboard position (m, W) as a pose with no rotation, or None if it is not one."""
    if not _numbers(p, 3):
        return None
    return {"position": dict(zip("xyz", map(float, p), strict=True)),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _transforms(log: RunLog) -> list[tuple[float, str, dict[str, Any]]]:
    """The ``/tf`` messages: the tool, its camera, the held gear, the platform and peg estimates."""
    out: list[tuple[float, str, dict[str, Any]]] = []
    mounts = log.header.get("mounts")
    for child, m in (mounts.items() if isinstance(mounts, dict) else ()):
        move, turn = (m.get("translation"), m.get("rotation")) if isinstance(m, dict) else (None, None)
        if _numbers(move, 3) and _numbers(turn, 4):
            mount = {"position": dict(zip("xyz", move, strict=True)), "orientation": dict(zip("xyzw", turn, strict=True))}
            out.append((0.0, "/tf", _transform(0.0, str(m.get("parent", "tool")), str(child), mount)))
    writes = log.blackboard_writes()
    held = sorted((t, bool(v)) for t, k, v in writes if k == keys.GEAR_IN_HAND)
    for t, key, value in writes:
        frame = {keys.PLATFORM_POSITION: "platform", keys.PEG_POSITION: "peg"}.get(key)
        pose = _point(value) if frame else None
        if frame and pose:
            out.append((t, "/tf", _transform(t, "world", frame, pose)))
    start = log.header.get("blackboard")
    i, in_hand = 0, bool(start.get(keys.GEAR_IN_HAND, False)) if isinstance(start, dict) else False
    for s in log.samples:
        p, t = s.get("tcp"), float(s["t"])
        while i < len(held) and held[i][0] <= t:
            in_hand, i = held[i][1], i + 1
        if isinstance(p, list) and len(p) == 4:
            tool = _tool_down(*p)
            out.append((t, "/tf", _transform(t, "world", "tool", tool)))
            if in_hand:  # the tool frame is the held gear's bottom face; let go, it stays where it was
                out.append((t, "/tf", _transform(t, "world", "gear", tool)))
    return out


def _sample_messages(s: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    ts = _stamp(float(s["t"]))
    w = s.get("wrench")
    if isinstance(w, list) and len(w) == 6:
        yield "/wrench", {"timestamp": ts, "force": dict(zip("xyz", w[:3], strict=True)),
                          "torque": dict(zip("xyz", w[3:], strict=True))}
    p = s.get("tcp")
    if isinstance(p, list) and len(p) == 4:
        yield "/tcp_pose", {"timestamp": ts, "frame_id": "world", "pose": _tool_down(*p)}
    g = s.get("gripper")
    if isinstance(g, list) and g:
        yield "/gripper", {"timestamp": ts, "value": g[0]}
    o = s.get("peg_offset")
    if isinstance(o, list) and len(o) == 2:
        yield "/peg_offset", {"timestamp": ts, "dx": o[0], "dy": o[1]}


def _event_messages(e: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    ts = _stamp(float(e["t"]))
    kind = e["event"]
    if kind in ("fault", "recovery", "safety"):
        yield "/events", {"timestamp": ts, "kind": kind, "message": str(e.get("message", ""))}
    elif kind == "action" and isinstance(e.get("value"), list) and len(e["value"]) >= 2:
        yield "/policy/action", {"timestamp": ts, "node": e.get("path", ""), "dx": e["value"][0], "dy": e["value"][1]}
    elif kind == "image":
        topic = "/camera/" + "".join(c if c.isalnum() else "_" for c in str(e.get("node") or "frame"))
        yield topic, {"timestamp": ts, "frame_id": "camera", "data": e.get("jpeg", ""), "format": "jpeg"}
        det = e.get("detection")
        if isinstance(det, dict):
            yield "/detection", {"timestamp": ts, "node": e.get("path", ""), "box": det.get("box", []),
                                 "confidence": det.get("confidence", 0.0)}


def messages(log: RunLog) -> list[tuple[float, str, dict[str, Any]]]:
    """(t, topic, message) for the whole log, in time order."""
    out: list[tuple[float, str, dict[str, Any]]] = [
        (0.0, "/tree/structure", {"timestamp": _stamp(0.0), "root": log.tree})]
    out += _transforms(log)
    for c in log.changes:
        out.append((float(c["t"]), "/tree/status", {
            "timestamp": _stamp(float(c["t"])), "node": c.get("node", ""), "path": c["path"],
            "type": c.get("type", ""), "status": c["status"], "feedback": str(c.get("feedback") or "")}))
    for t, key, value in log.blackboard_writes():
        out.append((t, "/blackboard", {"timestamp": _stamp(t), "key": key, "value": value}))
    for s in log.samples:
        out += [(float(s["t"]), topic, m) for topic, m in _sample_messages(s)]
    for e in log.events:
        out += [(float(e["t"]), topic, m) for topic, m in _event_messages(e)]
    out.sort(key=lambda item: item[0])
    return out


def write_mcap(log: RunLog, path: str | Path) -> Path:
    """Write ``log`` as an MCAP file at ``path`` (atomically); every topic above is declared."""
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start(profile="", library="taskctl")
    schema_ids = {name: writer.register_schema(name, "jsonschema", json.dumps({"title": name, **s}).encode())
                  for name, s in SCHEMAS.items()}
    msgs = messages(log)
    topics = dict(TOPICS)
    topics.update({topic: "foxglove.CompressedImage" for _, topic, _ in msgs if topic.startswith("/camera/")})
    channel_ids = {topic: writer.register_channel(topic, "json", schema_ids[schema]) for topic, schema in topics.items()}
    seq: dict[str, int] = {}
    for t, topic, m in msgs:
        ns = round(t * 1e9)
        seq[topic] = seq.get(topic, 0) + 1
        writer.add_message(channel_ids[topic], log_time=ns, publish_time=ns, sequence=seq[topic],
                           data=json.dumps(m, allow_nan=False, separators=(",", ":")).encode())
    writer.finish()
    return atomic_write_bytes(path, buf.getvalue())


__all__ = ["SCHEMAS", "TOPICS", "messages", "write_mcap"]

"""A tick log as an MCAP recording that Foxglove opens: one topic per channel, JSON messages.

Every message is JSON with a JSON schema; log times are the simulated time (ns since the
run started). Topics:

===================  =========================  ==============================================
topic                schema                     from the tick log
===================  =========================  ==============================================
/tree/status         taskctl.NodeStatus         each status line (node, path, status, feedback)
/wrench              taskctl.Wrench             ``sample.wrench`` (N, N m, world-aligned axes)
/tcp_pose            foxglove.PoseInFrame       ``sample.tcp`` (m; tool pointing down, yaw)
/gripper             taskctl.Scalar             ``sample.gripper`` (m)
/peg_offset          taskctl.Offset             ``sample.peg_offset`` (m, peg estimate - tool)
/policy/action       taskctl.Action             ``action`` lines (m, the policy's dx, dy)
/events              taskctl.Event              ``fault``, ``recovery`` and ``safety`` lines
/blackboard          taskctl.BlackboardWrite    each logged blackboard change
/camera/<node>       foxglove.CompressedImage   ``image`` lines (JPEG), one topic per node
/detection           taskctl.Detection          the detection made on an image (px)
===================  =========================  ==============================================

The ``foxglove.*`` schemas follow Foxglove's published message schemas (their JSON encoding:
``bytes`` as base64), so the 3D, Image and Plot panels read them without a converter.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from taskctl.core.io import atomic_write_bytes
from taskctl.ticklog.view.reader import RunLog

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": {"timestamp": _TIME, **props}}


SCHEMAS: dict[str, dict[str, Any]] = {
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
    "/tree/status": "taskctl.NodeStatus", "/wrench": "taskctl.Wrench", "/tcp_pose": "foxglove.PoseInFrame",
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
    out: list[tuple[float, str, dict[str, Any]]] = []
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

"""Reading an LLM's waypoint reply: the JSON schema asked for, and a tolerant parser.

The schema (``WAYPOINTS_SCHEMA``) asks for ``{"waypoints": [{"x", "y", "yaw", "note"}],
"order_matters": bool}``. Replies are untrusted: ``parse_waypoints`` first tries the
reply as strict JSON of that shape, then falls back to a tolerant reading (a JSON
object or list inside prose or a code fence; ``[x, y]`` pairs; ``position``/``xy``
keys; numbers written as strings). Each waypoint's numbers are checked later, one by
one (a NaN waypoint is rejected, not the whole reply); the reply as a whole must hold
at least one and at most ``max_waypoints`` waypoints, or it is an error naming the
model. Nothing in a reply is ever executed.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from assetmap.planning.llm import LLMError

MAX_WAYPOINTS = 200

WAYPOINTS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "waypoints": {
            "type": "array",
            "maxItems": MAX_WAYPOINTS,
            "items": {
                "type": "object",
                "properties": {
                    "x": {"type": "number", "description": "world x, metres"},
                    "y": {"type": "number", "description": "world y, metres"},
                    "yaw": {"type": "number", "description": "heading, radians counter-clockwise from +x"},
                    "note": {"type": "string", "description": "why this waypoint"},
                },
                "required": ["x", "y", "yaw", "note"],
                "additionalProperties": False,
            },
        },
        "order_matters": {"type": "boolean", "description": "true when the task fixes the visiting order"},
    },
    "required": ["waypoints", "order_matters"],
    "additionalProperties": False,
}


@dataclass
class RawWaypoint:
    """One waypoint as the model wrote it (values not yet checked).

    Attributes:
        index: position in the reply (0-based).
        x, y, yaw: floats (maybe NaN / inf), or None when missing or not a number.
        note: the model's note (trimmed to 300 characters).
        problem: why the entry cannot be a waypoint at all (None when it can).
    """

    index: int
    x: float | None
    y: float | None
    yaw: float | None
    note: str = ""
    problem: str | None = None


@dataclass
class ParsedReply:
    """The waypoints of a reply and how it was read."""

    waypoints: list[RawWaypoint]
    order_matters: bool | None
    schema_valid: bool
    """The reply was exactly the schema's JSON (no tolerant reading needed)."""


def _number(v: Any) -> tuple[float | None, str | None]:
    if isinstance(v, bool):
        return None, f"{v!r} is not a number"
    if isinstance(v, (int, float)):
        return float(v), None
    if isinstance(v, str):
        try:
            return float(v.strip()), None
        except ValueError:
            return None, f"{v[:40]!r} is not a number"
    if v is None:
        return None, "missing"
    return None, f"{type(v).__name__} is not a number"


def _schema_valid(data: Any) -> bool:
    if not isinstance(data, dict) or set(data) != {"waypoints", "order_matters"}:
        return False
    if not isinstance(data["order_matters"], bool) or not isinstance(data["waypoints"], list):
        return False
    for w in data["waypoints"]:
        if not isinstance(w, dict) or set(w) != {"x", "y", "yaw", "note"} or not isinstance(w["note"], str):
            return False
        if any(isinstance(w[k], bool) or not isinstance(w[k], (int, float)) for k in ("x", "y", "yaw")):
            return False
    return True


def _json_candidates(text: str) -> list[Any]:
    """JSON values found in a reply: the whole text, code fences, then every {...} / [...] that decodes."""
    out: list[Any] = []
    try:
        out.append(json.loads(text))
        return out
    except json.JSONDecodeError:
        pass
    for block in re.findall(r"```(?:json|JSON)?\s*(.*?)```", text, flags=re.S):
        try:
            out.append(json.loads(block))
        except json.JSONDecodeError:
            continue
    if out:
        return out
    dec = json.JSONDecoder()
    pos = 0
    for _ in range(50):  # bounded: a reply is untrusted
        m = re.compile(r"[\[{]").search(text, pos)
        if m is None:
            break
        try:
            value, end = dec.raw_decode(text, m.start())
        except json.JSONDecodeError:
            pos = m.start() + 1
            continue
        out.append(value)
        pos = end
    return out


def _waypoint_list(value: Any) -> tuple[list[Any] | None, bool | None]:
    if isinstance(value, dict):
        order = value.get("order_matters")
        order = order if isinstance(order, bool) else None
        for key in ("waypoints", "points", "poses", "tour", "path", "goals"):
            if isinstance(value.get(key), list):
                return value[key], order
        lists = [v for v in value.values() if isinstance(v, list) and v and all(isinstance(i, (dict, list)) for i in v)]
        return (lists[0], order) if len(lists) == 1 else (None, order)
    if isinstance(value, list) and all(isinstance(i, (dict, list)) for i in value):
        return value, None
    return None, None


def _entry(k: int, item: Any) -> RawWaypoint:
    if isinstance(item, list):
        if len(item) not in (2, 3):
            return RawWaypoint(k, None, None, None, problem=f"a list of {len(item)} values, not [x, y] or [x, y, yaw]")
        item = dict(zip(("x", "y", "yaw"), item, strict=False))
    if not isinstance(item, dict):
        return RawWaypoint(k, None, None, None, problem=f"{type(item).__name__}, not a waypoint object")
    src = dict(item)
    for key in ("position", "xy", "pos", "point", "pose"):
        p = src.get(key)
        if isinstance(p, list) and len(p) >= 2 and "x" not in src:
            src["x"], src["y"] = p[0], p[1]
        elif isinstance(p, dict) and "x" not in src:
            src["x"], src["y"] = p.get("x"), p.get("y")
            src.setdefault("yaw", p.get("yaw"))
    x, ex = _number(src.get("x"))
    y, ey = _number(src.get("y"))
    yaw = None
    if src.get("yaw") is not None:
        yaw, _ = _number(src.get("yaw"))
    note = src.get("note", src.get("reason", src.get("description", "")))
    note = note if isinstance(note, str) else json.dumps(note)[:300]
    problem = None
    if ex or ey:
        problem = "; ".join(f"{n} {e}" for n, e in (("x", ex), ("y", ey)) if e)
    return RawWaypoint(k, x, y, yaw, note=" ".join(note.split())[:300], problem=problem)


def parse_waypoints(text: str, model: str, max_waypoints: int = MAX_WAYPOINTS) -> ParsedReply:
    """The waypoints of a reply; an :class:`LLMError` naming ``model`` when there are none.

    Args:
        text: the reply.
        model: who wrote it ("openai model 'gpt-4o-mini'"), for the error messages.
        max_waypoints: more than this many waypoints is an error.
    """
    if not isinstance(text, str) or not text.strip():
        raise LLMError(f"{model} returned an empty reply")
    text = text.strip()
    if len(text) > 2_000_000:
        raise LLMError(f"{model}: reply of {len(text)} characters is too long to be a waypoint list")
    found = _json_candidates(text)
    if not found:
        raise LLMError(f"{model} did not reply with JSON waypoints: {_preview(text)}")
    for value in found:
        items, order = _waypoint_list(value)
        if items is None:
            continue
        if len(items) > max_waypoints:
            raise LLMError(f"{model} returned {len(items)} waypoints (at most {max_waypoints} are accepted)")
        if not items:
            raise LLMError(f"{model} returned an empty waypoint list")
        return ParsedReply([_entry(k, it) for k, it in enumerate(items)], order, _schema_valid(value))
    raise LLMError(f"{model} replied with JSON that holds no waypoint list: {_preview(text)}")


def _preview(text: str, n: int = 160) -> str:
    s = " ".join(text.split())
    return repr(s[:n] + ("..." if len(s) > n else ""))


def finite(v: float | None) -> bool:
    return v is not None and math.isfinite(v)

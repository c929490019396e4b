"""The JSON-lines protocol of ``nbv-capture serve``, server side (recordings/PROTOCOL.md).

One request per line, one reply per request, both UTF-8 JSON objects. Every problem of a
request is a :class:`ProtocolError` with a code and a message naming the field and the
value; it is answered, never raised into the rig or the recording.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.errors import DaemonError

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 64 * 1024  # requests; replies carrying a cloud may be longer
COMMANDS = ("hello", "status", "open", "move", "capture", "fetch", "park", "bye")
CLOUD_MODES = ("inline", "none")
_INT32 = 2**31 - 1


class ProtocolError(DaemonError):
    """A request the server refuses; ``code`` is one of PROTOCOL.md's error codes."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class Request:
    """A parsed request line: the command, its arguments, the client's ``id``."""

    cmd: str
    args: dict[str, Any]
    id: Any = None


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def parse_request(line: bytes) -> Request:
    """One request line (without the newline) -> :class:`Request`, or ProtocolError."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError("bad_json", f"request is not UTF-8 (byte {exc.start})") from None
    try:
        doc = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise ProtocolError("bad_json", "request is nested too deeply") from None
    except ValueError as exc:
        raise ProtocolError("bad_json", f"request is not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ProtocolError("bad_request",
                            f"a request is a JSON object, not {type(doc).__name__}")
    req_id = doc.get("id")
    if isinstance(req_id, bool) or (req_id is not None and not isinstance(req_id, str | int)):
        raise ProtocolError("bad_request", "'id' must be a string or an integer")
    if isinstance(req_id, str) and len(req_id) > 128:
        raise ProtocolError("bad_request", "'id' is longer than 128 characters")
    if isinstance(req_id, int) and abs(req_id) > 2**53:
        raise ProtocolError("bad_request", "'id' is outside +-2**53")
    version = doc.get("v", PROTOCOL_VERSION)
    if type(version) is not int:
        raise ProtocolError("bad_request", f"'v' must be an integer, got {version!r:.40}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError("version", f"protocol version {version} is not supported; this "
                                       f"server speaks version {PROTOCOL_VERSION}")
    cmd = doc.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolError("bad_request", "'cmd' is missing or not a string")
    if cmd not in COMMANDS:
        raise ProtocolError("unknown_command",
                            f"unknown command {cmd[:40]!r}; known: {', '.join(COMMANDS)}")
    args = {k: v for k, v in doc.items() if k not in ("v", "id", "cmd")}
    return Request(cmd, args, req_id)


def get_int(args: dict[str, Any], key: str, *, required: bool = True) -> int | None:
    """An integer argument (not a bool, not a float), within int32."""
    if key not in args or args[key] is None:
        if required:
            raise ProtocolError("bad_request", f"'{key}' is required")
        return None
    value = args[key]
    if type(value) is not int:
        raise ProtocolError("bad_request",
                            f"'{key}' must be an integer, got {json.dumps(value)[:40]}")
    if not -_INT32 <= value <= _INT32:
        raise ProtocolError("bad_request", f"'{key}' = {str(value)[:40]} is outside int32")
    return value


def get_str(args: dict[str, Any], key: str, *, required: bool = True,
            choices: tuple[str, ...] | None = None, default: str | None = None) -> str | None:
    if key not in args or args[key] is None:
        if required:
            raise ProtocolError("bad_request", f"'{key}' is required")
        return default
    value = args[key]
    if not isinstance(value, str):
        raise ProtocolError("bad_request",
                            f"'{key}' must be a string, got {json.dumps(value)[:40]}")
    if choices is not None and value not in choices:
        raise ProtocolError("bad_request",
                            f"'{key}' must be one of {', '.join(choices)}, got {value[:40]!r}")
    return value


def check_known(args: dict[str, Any], allowed: tuple[str, ...], cmd: str) -> None:
    unknown = sorted(set(args) - set(allowed))
    if unknown:
        raise ProtocolError("bad_request", f"{cmd}: unknown argument(s) "
                                           f"{', '.join(repr(u[:40]) for u in unknown[:5])}")


def reply_ok(req_id: Any, **fields: Any) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "id": req_id, "ok": True, **fields}


def reply_error(req_id: Any, code: str, message: str, **fields: Any) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "id": req_id, "ok": False,
            "error": {"code": code, "message": message}, **fields}


def encode_line(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode() + b"\n"


def cloud_field(points_m: NDArray[np.float32]) -> dict[str, Any]:
    """A cloud in a reply: little-endian float32 (N, 3), base64."""
    pts = np.ascontiguousarray(points_m, dtype="<f4").reshape(-1, 3)
    return {"dtype": "<f4", "shape": [int(pts.shape[0]), 3],
            "data": base64.b64encode(pts.tobytes()).decode("ascii")}


def finite(x: float) -> float | None:
    return x if math.isfinite(x) else None

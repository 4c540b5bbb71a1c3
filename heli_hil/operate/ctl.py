"""``heli-hil ctl LOG_DIR_OR_SOCKET REQUEST...``: one request to a running flight, one line back.

::

    heli-hil ctl runs/adrc status
    heli-hil ctl runs/adrc set reference elevation=5deg pitch=0
    heli-hil ctl runs/adrc set gain omega_c_pitch=4 omega_o_pitch=25
    heli-hil ctl runs/adrc switch lqr-pi
    heli-hil ctl runs/adrc resume [elevation pitch travel]
    heli-hil ctl runs/adrc stop

Angles are ``5deg`` or ``0.087rad`` (a bare number is radians).  A gain's value is a number,
``true``/``false``, a word, or a list ``[1,2,3]`` (JSON).  Exit 0 applied (or answered), 1 refused,
2 bad usage or no such flight.  ``--json`` prints the answer as the channel sent it.
"""
from __future__ import annotations

import json
import math
import os
import socket
import stat
import sys
from pathlib import Path

from .config import SOCKET_NAME
from .unix_socket import short_unix_path

EXIT_APPLIED, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
TIMEOUT_S = 10.0


class Usage(Exception):
    """A request line that cannot be sent; ``str()`` is the one line printed."""


def _angle(key: str, text: str) -> float:
    t = text.strip().lower()
    if "_" in t:   # (float() takes 1_0 as 10)
        raise Usage(f"{key}={text}: not an angle (5deg, 0.087rad, 0.087)")
    scale = 1.0
    for unit, s in (("deg", math.pi / 180.0), ("rad", 1.0)):
        if t.endswith(unit):
            t, scale = t[: -len(unit)].strip(), s
            break
    try:
        v = float(t) * scale
    except ValueError:
        raise Usage(f"{key}={text}: not an angle (5deg, 0.087rad, 0.087)") from None
    if not math.isfinite(v):
        raise Usage(f"{key}={text}: not a finite angle")
    return v


def _value(key: str, text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text   # a word (a choice parameter); the channel checks it


def _pairs(words: list[str], what: str) -> list[tuple[str, str]]:
    if not words:
        raise Usage(f"set {what}: give NAME=VALUE ...")
    out = []
    for w in words:
        key, eq, val = w.partition("=")
        if not eq or not key or not val:
            raise Usage(f"set {what}: {w!r} is not NAME=VALUE")
        if any(k == key for k, _ in out):   # (one would silently win)
            raise Usage(f"set {what}: {key} given twice")
        out.append((key, val))
    return out


def request_of(words: list[str]) -> dict:
    """The JSON request of a command line's words."""
    if not words:
        raise Usage("no request: status, set reference|gain NAME=VALUE..., switch CONFIG, resume [AXIS...], stop")
    op, rest = words[0], words[1:]
    if op in ("status", "stop"):
        if rest:
            raise Usage(f"{op} takes nothing more, got {' '.join(rest)!r}")
        return {"op": op}
    if op == "set":
        if not rest or rest[0] not in ("reference", "gain"):
            raise Usage("set: set reference AXIS=ANGLE ... or set gain NAME=VALUE ...")
        if rest[0] == "reference":
            return {"op": "set_reference", "args": {k: _angle(k, v) for k, v in _pairs(rest[1:], "reference")}}
        return {"op": "set_gain", "args": {k: _value(k, v) for k, v in _pairs(rest[1:], "gain")}}
    if op == "switch":
        if len(rest) != 1:
            raise Usage("switch: switch CONFIG_OR_NAME (one)")
        target = rest[0]
        # a path is the channel's to read: send it absolute (the flight's working directory may differ)
        if os.sep in target or target.endswith(".toml"):
            target = str(Path(target).resolve())
        return {"op": "switch", "args": {"config": target}}
    if op == "resume":
        return {"op": "resume", "args": {"axes": rest} if rest else {}}
    raise Usage(f"{op!r}: not a request (status, set, switch, resume, stop)")


def socket_of(target: str) -> Path:
    p = Path(target)
    if p.is_dir():
        p = p / SOCKET_NAME
    if not p.exists():
        raise Usage(f"{p}: no such control socket (is the flight running with --operate?)")
    if not stat.S_ISSOCK(p.stat().st_mode):
        raise Usage(f"{p}: not a socket (a flight's log directory, or its {SOCKET_NAME})")
    return p


def send(path: Path, request: dict, timeout: float = TIMEOUT_S) -> dict:
    """One request, its answer (OSError when the flight is not there)."""
    return send_line(path, (json.dumps(request) + "\n").encode(), timeout)


def send_line(path: Path, line: bytes, timeout: float = TIMEOUT_S) -> dict:
    """One request line as bytes (whatever they are: the channel judges them), its answer."""
    name, fd = short_unix_path(path)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(name)
        s.sendall(line)
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                raise ConnectionError("the flight closed the channel before answering")
            buf += chunk
        return json.loads(buf)
    finally:
        s.close()
        if fd is not None:
            os.close(fd)


def one_line(answer: dict) -> str:
    if answer.get("outcome") == "status":
        f = answer.get("follows", {})
        ang = answer.get("angles_rad", {})
        axes = "  ".join(f"{ax} {math.degrees(ang[ax]):.2f} deg ({f.get(ax)})" for ax in ang)
        return (f"{answer['phase']}: t {answer['t']:.3f} s tick {answer['tick']}, {answer['controller']} "
                f"({answer['law']}), missed {answer.get('missed', 0)}; {axes}")
    head = f"applied at tick {answer['tick']}" if answer.get("ok") else f"refused at tick {answer.get('tick')}"
    return f"{head} (t {answer.get('t', 0.0):.3f} s): {answer.get('detail', '')}"


def main(target: str, words: list[str], as_json: bool = False) -> int:
    try:
        path = socket_of(target)
        req = request_of(words)
    except Usage as exc:
        print(f"heli-hil ctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        answer = send(path, req)
    except socket.timeout:
        print(f"heli-hil ctl: {path}: no answer within {TIMEOUT_S:g} s: the request may still be applied "
              f"(heli-hil ctl {target} status, and events.csv, say what came of it)", file=sys.stderr)
        return EXIT_USAGE
    except PermissionError:
        print(f"heli-hil ctl: {path}: permission denied: a flight's control socket is its user's alone "
              f"(mode 0600): ask as that user", file=sys.stderr)
        return EXIT_USAGE
    except (OSError, ValueError) as exc:
        print(f"heli-hil ctl: {path}: no flight answering ({exc})", file=sys.stderr)
        return EXIT_USAGE
    print(json.dumps(answer) if as_json else one_line(answer))
    return EXIT_APPLIED if answer.get("ok") else EXIT_REFUSED

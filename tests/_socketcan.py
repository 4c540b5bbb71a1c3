"""Helpers of the SocketCAN suite (tests/test_socketcan.py): candump .log files, markers on the bus, the DBC.

A candump ``-L`` line (and python-can's ``.log`` writer, which follows it) reads
``(1712345678.123456) vcan0 100#0A0BFF00 [R|T]``.  The parser here is the
suite's own on purpose: the observer's capture is read without python-can, so
python-can's reader and writer are not checking themselves.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import struct
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from drivers import protocol as P

CHANNEL = "vcan0"
BUS = f"can:socketcan:{CHANNEL}"
#: IDs no node of the protocol uses: the test's own markers on the bus (start and end of a capture).
MARK_START = 0x7F0
MARK_END = 0x7F1

_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#([0-9A-Fa-f]*)(?: ([RT]))?$")


@dataclass(frozen=True)
class Frame:
    t: float          # the capture's timestamp (s, the kernel's wall clock on socketcan)
    channel: str
    frame_id: int
    data: bytes

    @property
    def key(self) -> tuple[int, bytes]:
        return self.frame_id, self.data


@dataclass
class Capture:
    frames: list[Frame]
    other_lines: list[str]  # anything that is not a frame: candump -d drop reports, say

    def ids(self, ids) -> list[Frame]:
        ids = set(ids)
        return [f for f in self.frames if f.frame_id in ids]

    def between_markers(self) -> list[Frame]:
        """The frames after the start marker and before the end marker (both must be there)."""
        keys = [f.frame_id for f in self.frames]
        assert MARK_START in keys, "the start marker is not in the capture"
        assert MARK_END in keys, "the end marker is not in the capture"
        j = keys.index(MARK_END)
        assert MARK_START in keys[:j], "no start marker before the end marker in the capture"
        i = j - 1 - keys[:j][::-1].index(MARK_START)   # the last start marker (it is re-sent until seen)
        return self.frames[i + 1:j]


def read_log(path: Path) -> Capture:
    """Parse a candump -L / python-can .log file; a line that looks like a frame but does not parse fails."""
    frames, other = [], []
    for raw in Path(path).read_text(errors="replace").splitlines():
        line = raw.strip()
        if not line:
            continue
        m = _LINE.match(line)
        if m is None:
            assert not line.startswith("("), f"{path}: cannot parse the frame line {line!r}"
            other.append(line)
            continue
        frames.append(Frame(float(m.group(1)), m.group(2), int(m.group(3), 16), bytes.fromhex(m.group(4))))
    return Capture(frames, other)


def vcan_present() -> bool:
    return Path(f"/sys/class/net/{CHANNEL}").exists()


def candump_path() -> str:
    path = shutil.which("candump")
    assert path, "candump not found: apt-get install can-utils (scripts/socketcan-guest does)"
    return path


def send_raw(frame_id: int, data: bytes = b"") -> None:
    """One frame on vcan0 from a raw CAN socket of this process (not python-can: the marker is the test's own)."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.bind((CHANNEL,))
        s.send(struct.pack("=IB3x8s", frame_id, len(data), data.ljust(8, b"\0")))  # struct can_frame


def wait_for_frame_in(path: Path, frame_id: int, timeout: float, proc: Optional[subprocess.Popen] = None,
                      resend: bool = True) -> None:
    """Until ``path`` (a growing candump -L file) holds a frame of ``frame_id``; re-sent every 0.5 s until then.

    Re-sending covers a candump that had not bound its socket yet when the first one went out.
    """
    deadline = time.monotonic() + timeout
    tag = f" {frame_id:03X}#"
    next_send = 0.0
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"candump exited (code {proc.returncode}) before frame {frame_id:#x} was seen")
        if resend and time.monotonic() >= next_send:
            send_raw(frame_id)
            next_send = time.monotonic() + 0.5
        try:
            if tag in Path(path).read_text(errors="replace"):
                return
        except FileNotFoundError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"frame {frame_id:#x} not in {path} within {timeout} s")


class Candump:
    """``candump -L -d -r 8 MiB vcan0`` writing to a file, line-buffered (stdbuf) so markers show at once."""

    def __init__(self, out_path: Path) -> None:
        self.path = Path(out_path)
        self._fh = open(self.path, "wb")
        argv = [candump_path(), "-L", "-d", "-r", str(8 << 20), CHANNEL]
        if shutil.which("stdbuf"):
            argv = [shutil.which("stdbuf"), "-oL"] + argv
        env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
        self.proc = subprocess.Popen(argv, stdout=self._fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=True)

    def start(self, timeout: float = 30.0) -> None:
        """Wait until candump is capturing: the start marker is in its file."""
        wait_for_frame_in(self.path, MARK_START, timeout, self.proc)

    def stop(self, timeout: float = 30.0) -> Capture:
        """Send the end marker, wait until candump has written it (so every earlier frame is in), stop it."""
        try:
            wait_for_frame_in(self.path, MARK_END, timeout, self.proc, resend=True)
        finally:
            self.close()
        return read_log(self.path)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._fh.close()


def backlog_drops() -> int:
    """Frames the kernel's receive backlog dropped (all CPUs): a vcan frame dropped there reaches no socket."""
    total = 0
    for line in Path("/proc/net/softnet_stat").read_text().split("\n"):
        if line.strip():
            total += int(line.split()[1], 16)
    return total


def load_dbc():
    import cantools
    return cantools.database.load_file(str(P.DBC_PATH))

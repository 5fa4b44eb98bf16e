"""A minimal MCAP writer and ROS 2 CDR encoder, written from the specifications, not from the
server's code: uploading its files checks the server's reader against the formats themselves.

MCAP: https://mcap.dev/spec (records are an opcode byte, a little-endian u64 length and the
content; this writer emits no chunks and no summary). CDR: each primitive aligned to its size,
counted from the end of the 4-byte encapsulation header; strings are a u32 length including
the NUL terminator, then the bytes and the NUL.
"""

from __future__ import annotations

import math
import struct
from typing import List, Sequence, Tuple

MAGIC = b"\x89MCAP0\r\n"


class Cdr:
    def __init__(self) -> None:
        self.body = bytearray()

    def _align(self, n: int) -> None:
        self.body.extend(b"\0" * (-len(self.body) % n))

    def i32(self, v: int) -> "Cdr":
        self._align(4)
        self.body += struct.pack("<i", v)
        return self

    def u32(self, v: int) -> "Cdr":
        self._align(4)
        self.body += struct.pack("<I", v)
        return self

    def f64(self, *vs: float) -> "Cdr":
        for v in vs:
            self._align(8)
            self.body += struct.pack("<d", v)
        return self

    def string(self, s: str) -> "Cdr":
        data = s.encode() + b"\0"
        self.u32(len(data))
        self.body += data
        return self

    def bytes(self) -> bytes:
        return b"\x00\x01\x00\x00" + bytes(self.body)


def odometry(t: float, x: float, y: float, yaw: float, v: float, w: float) -> bytes:
    c = Cdr().i32(int(t)).u32(int((t - int(t)) * 1e9)).string("odom").string("base_link")
    c.f64(x, y, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    c.f64(*([0.0] * 36))
    c.f64(v, 0.0, 0.0, 0.0, 0.0, w)
    c.f64(*([0.0] * 36))
    return c.bytes()


def twist(v: float, w: float) -> bytes:
    return Cdr().f64(v, 0.0, 0.0, 0.0, 0.0, w).bytes()


def _string(s: str) -> bytes:
    data = s.encode()
    return struct.pack("<I", len(data)) + data


def _record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


def write(path: str, messages: Sequence[Tuple[str, str, int, bytes]]) -> None:
    """An MCAP file of (topic, ROS type, log time in ns, CDR bytes), in the order given."""
    out: List[bytes] = [MAGIC, _record(0x01, _string("ros2") + _string("causalnav-tests"))]
    channels = {}
    for seq, (topic, type_name, time, data) in enumerate(messages):
        key = (topic, type_name)
        if key not in channels:
            cid = len(channels) + 1
            channels[key] = cid
            out.append(_record(0x03, struct.pack("<H", cid) + _string(type_name)
                               + _string("ros2msg") + struct.pack("<I", 0)))
            out.append(_record(0x04, struct.pack("<HH", cid, cid) + _string(topic)
                               + _string("cdr") + struct.pack("<I", 0)))
        out.append(_record(0x05, struct.pack("<HIQQ", channels[key], seq, time, time) + data))
    out.append(_record(0x0F, struct.pack("<I", 0)))
    out.append(_record(0x02, struct.pack("<QQI", 0, 0, 0)))
    out.append(MAGIC)
    with open(path, "wb") as f:
        f.write(b"".join(out))

"""Classic pcap files for the packet-decoder tests: read a capture's UDP payloads, write new ones."""

from __future__ import annotations

import struct
from pathlib import Path


def udp_payloads(path: Path) -> list[tuple[float, bytes]]:
    """(capture stamp in s, UDP payload) of each Ethernet/IPv4/UDP record of a microsecond pcap."""
    b = Path(path).read_bytes()
    assert b[:4] == b"\xd4\xc3\xb2\xa1", "a little-endian microsecond pcap"
    out, pos = [], 24
    while pos + 16 <= len(b):
        sec, usec, incl, _ = struct.unpack("<IIII", b[pos:pos + 16])
        frame = b[pos + 16:pos + 16 + incl]
        ihl = (frame[14] & 0x0F) * 4
        out.append((sec + 1e-6 * usec, frame[14 + ihl + 8:]))
        pos += 16 + incl
    return out


def udp_frame(payload: bytes, port: int) -> bytes:
    """An Ethernet II / IPv4 / UDP frame around `payload` (checksums left 0, as capture tools accept)."""
    udp = struct.pack(">HHHH", port, port, 8 + len(payload), 0) + payload
    ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 64, 17, 0,
                     bytes([192, 168, 1, 201]), bytes([192, 168, 1, 77])) + udp
    return b"\xff" * 6 + b"\x60\x76\x88\x00\x00\x01" + b"\x08\x00" + ip


def write_pcap(path: Path, records: list[tuple[float, bytes]], port: int) -> Path:
    """A microsecond pcap of (stamp s, UDP payload) records sent to `port`."""
    out = bytearray(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
    for stamp, payload in records:
        sec = int(stamp)
        usec = int(round((stamp - sec) * 1e6))
        frame = udp_frame(payload, port)
        out += struct.pack("<IIII", sec, usec, len(frame), len(frame)) + frame
    Path(path).write_bytes(bytes(out))
    return Path(path)

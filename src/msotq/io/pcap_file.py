"""The record structure of a classic pcap capture: how many packets, their UDP payload sizes,
and where a cut-short file ends mid-record (the decoders underneath stop there silently)."""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from msotq.errors import DataError

_MAGIC = {b"\xd4\xc3\xb2\xa1": "<", b"\xa1\xb2\xc3\xd4": ">", b"\x4d\x3c\xb2\xa1": "<", b"\xa1\xb2\x3c\x4d": ">"}
_PCAPNG = b"\x0a\x0d\x0d\x0a"
_LINK_ETHERNET, _LINK_SLL = 1, 113
VELODYNE_PACKET_BYTES = 1206  # 12 firing blocks of 100 bytes, a 4-byte stamp and 2 factory bytes


@dataclass(frozen=True)
class PcapLayout:
    path: Path
    n_records: int
    udp_sizes: Counter  # UDP payload bytes -> count of records (unfragmented IPv4 UDP only)
    truncated: str | None  # where the file ends mid-record, naming the byte; None when whole

    def looks_velodyne(self) -> bool:
        """Most UDP payloads are Velodyne data packets."""
        total = sum(self.udp_sizes.values())
        return total > 0 and self.udp_sizes.get(VELODYNE_PACKET_BYTES, 0) >= 0.5 * total


def _udp_payload(frame: bytes, link: int) -> tuple[int, int] | None:
    """(payload length, payload offset) of an unfragmented IPv4 UDP frame, else None."""
    off = 14 if link == _LINK_ETHERNET else 16 if link == _LINK_SLL else None
    if off is None or len(frame) < off + 28 or frame[off - 2:off] != b"\x08\x00":
        return None
    ihl = (frame[off] & 0x0F) * 4
    flags_frag = struct.unpack(">H", frame[off + 6:off + 8])[0]
    if frame[off + 9] != 17 or flags_frag & 0x3FFF:  # not UDP, or a fragment
        return None
    udp_len = struct.unpack(">H", frame[off + ihl + 4:off + ihl + 6])[0]
    return udp_len - 8, off + ihl + 8


def inspect_pcap(path: str | Path, on_udp: Callable[[int, bytes], None] | None = None) -> PcapLayout:
    """Walk the record headers of a pcap file, reading the first 64 bytes of each record;
    `on_udp(payload size, payload head)` sees every unfragmented UDP record."""
    p = Path(path)
    try:
        f = p.open("rb")
    except OSError as e:
        raise DataError(f"{p}: cannot read pcap file ({e.strerror or e})") from e
    with f:
        head = f.read(24)
        if head[:4] == _PCAPNG:
            raise DataError(f"{p}: a pcapng capture; expected a classic pcap (convert it with "
                            f"`editcap -F pcap {p.name} out.pcap`)")
        if len(head) < 24 or head[:4] not in _MAGIC:
            raise DataError(f"{p}: not a pcap file (expected the pcap magic number in its first 4 bytes)")
        endian = _MAGIC[head[:4]]
        link = struct.unpack(endian + "I", head[20:24])[0]
        n, sizes, pos = 0, Counter(), 24
        size_total = p.stat().st_size
        truncated = None
        while True:
            rec = f.read(16)
            if not rec:
                break
            if len(rec) < 16:
                truncated = (f"{p}: truncated at byte {pos} of {size_total}: record {n + 1} has a partial "
                             f"header ({len(rec)} of 16 bytes)")
                break
            incl = struct.unpack(endian + "IIII", rec)[2]
            if pos + 16 + incl > size_total:
                truncated = (f"{p}: truncated at byte {size_total}: record {n + 1} needs {incl} bytes, "
                             f"{size_total - pos - 16} are left")
                break
            frame = f.read(min(incl, 64))
            got = _udp_payload(frame, link)
            if got is not None:
                sizes[got[0]] += 1
                if on_udp is not None:
                    on_udp(got[0], frame[got[1]:])
            f.seek(pos + 16 + incl)
            pos += 16 + incl
            n += 1
    return PcapLayout(p, n, sizes, truncated)

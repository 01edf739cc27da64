"""A minimal XDF 1.0 writer for tests (pyxdf reads XDF but cannot write it), following the XDF specification:

file = ``b"XDF:"`` + chunks; chunk = NumLengthBytes (1 byte: 1, 4 or 8) + Length (that many bytes, little
endian, counting the tag and the content) + Tag (uint16 LE) + content. Tags: 1 FileHeader (XML), 2 StreamHeader
(StreamId uint32 + XML ``<info>``), 3 Samples (StreamId + NumSamples as a variable-length int + samples), 4
ClockOffset (StreamId + CollectionTime double + OffsetValue double), 5 Boundary (16 fixed bytes), 6 StreamFooter
(StreamId + XML). A sample = TimeStampBytes (0 or 8) + [double time stamp] + values (numeric: the channel format
LE; string: variable-length int length + UTF-8 bytes per channel). Variable-length int = 1 byte NumBytes (1, 4 or
8) + the value in that many bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from xml.sax.saxutils import escape

import numpy as np

BOUNDARY = bytes([0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4])
FORMATS = {"float32": "<f4", "double64": "<f8", "int32": "<i4", "int16": "<i2"}


def _varlen(n: int) -> bytes:
    if n < 256:
        return b"\x01" + struct.pack("<B", n)
    if n < 2**32:
        return b"\x04" + struct.pack("<I", n)
    return b"\x08" + struct.pack("<Q", n)


def _chunk(tag: int, content: bytes) -> bytes:
    length = len(content) + 2
    if length < 256:
        head = b"\x01" + struct.pack("<B", length)
    elif length < 2**32:
        head = b"\x04" + struct.pack("<I", length)
    else:
        head = b"\x08" + struct.pack("<Q", length)
    return head + struct.pack("<H", tag) + content


@dataclass
class XdfStream:
    name: str
    type: str
    channel_format: str  # float32 | double64 | int32 | int16 | string
    nominal_srate: float
    labels: list[str]
    units: list[str] = field(default_factory=list)
    times: np.ndarray | None = None  # (n,) s, the stream's own clock
    data: list | np.ndarray | None = None  # (n, C) numbers or list of lists of str
    clock_offsets: list[tuple[float, float]] = field(default_factory=list)  # (collection time, offset)
    desc_extra: dict[str, str] = field(default_factory=dict)

    def header_xml(self) -> str:
        chans = "".join(
            f"<channel><label>{escape(lab)}</label>"
            + (f"<unit>{escape(self.units[i])}</unit>" if i < len(self.units) else "") + "</channel>"
            for i, lab in enumerate(self.labels))
        extra = "".join(f"<{k}>{escape(v)}</{k}>" for k, v in self.desc_extra.items())
        return (f'<?xml version="1.0"?><info><name>{escape(self.name)}</name><type>{escape(self.type)}</type>'
                f"<channel_count>{len(self.labels)}</channel_count><nominal_srate>{self.nominal_srate}</nominal_srate>"
                f"<channel_format>{self.channel_format}</channel_format><source_id>{escape(self.name)}</source_id>"
                f"<version>1.1</version><created_at>0</created_at><uid>{escape(self.name)}-uid</uid>"
                f"<session_id>default</session_id><hostname>test</hostname>"
                f"<desc><channels>{chans}</channels>{extra}</desc></info>")

    def sample_bytes(self, i: int) -> bytes:
        out = b"\x08" + struct.pack("<d", float(self.times[i]))
        if self.channel_format == "string":
            for value in self.data[i]:
                raw = str(value).encode()
                out += _varlen(len(raw)) + raw
        else:
            out += np.asarray(self.data[i], FORMATS[self.channel_format]).tobytes()
        return out


def write_xdf(path, streams: list[XdfStream], chunk_samples: int = 100) -> None:
    """Write the streams as an XDF file: header, stream headers, interleaved sample chunks, offsets, footers."""
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for sid, s in enumerate(streams, 1):
        out += _chunk(2, struct.pack("<I", sid) + s.header_xml().encode())
    for sid, s in enumerate(streams, 1):
        n = 0 if s.times is None else len(s.times)
        for a in range(0, n, chunk_samples):
            b = min(n, a + chunk_samples)
            body = b"".join(s.sample_bytes(i) for i in range(a, b))
            out += _chunk(3, struct.pack("<I", sid) + _varlen(b - a) + body)
        out += _chunk(5, BOUNDARY)
        for collected, offset in s.clock_offsets:
            out += _chunk(4, struct.pack("<Idd", sid, collected, offset))
    for sid, s in enumerate(streams, 1):
        n = 0 if s.times is None else len(s.times)
        first = float(s.times[0]) if n else 0.0
        last = float(s.times[-1]) if n else 0.0
        out += _chunk(6, struct.pack("<I", sid) + (
            f'<?xml version="1.0"?><info><first_timestamp>{first}</first_timestamp><last_timestamp>{last}'
            f"</last_timestamp><sample_count>{n}</sample_count></info>").encode())
    with open(path, "wb") as f:
        f.write(bytes(out))

"""MCAP files read record by record, so that a damaged file gives back what it holds.

The mcap package's indexed reader starts from the footer and the summary; a recorder
killed with SIGKILL, a disk that filled up or a copy cut short leaves a file without them.
``McapFile`` walks the records from the start instead: a structure pass over the record
headers (chunk bodies are skipped, not decompressed) finds the chunks, the metadata and
where the readable part ends; ``batches()`` then decompresses chunk by chunk and yields
every complete message. A chunk cut by the end of the file is decompressed as far as its
bytes go (zstd decodes block by block), so even its complete messages come back.

A file is untrusted input: a chunk is decompressed only when the size its header declares,
and the content size its compression frame declares, are within ``MAX_CHUNK_BYTES``, and
what comes out must be exactly the declared size (zstd frames carry their own content
size, which the decoder would otherwise allocate whatever the file is).

What was lost is said in a ``FileReport``: messages recovered, messages the file's
statistics announced (only a finished file has them), and the byte where the damage
starts. Two kinds of damage: ``truncated`` (the file ends early, or in zeros, as after a
crash) and ``corrupt`` (bytes that cannot be what they claim: a bad chunk CRC, a record
that does not parse, garbage where a record should start).

Record layout (MCAP spec): ``opcode u8 | length u64 | body``; integers little-endian;
strings ``u32 length + UTF-8``; a Message body is ``channel u16 | sequence u32 |
log_time u64 | publish_time u64 | data``.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Header, Metadata, Schema, Statistics

from rig.errors import InputError

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_REC = struct.Struct("<BQ")            # opcode, length
_MSG = struct.Struct("<HIQQ")          # channel id, sequence, log_time, publish_time
_CHUNK = struct.Struct("<QQQI")        # message_start_time, message_end_time, uncompressed_size, crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")

# The largest chunk (uncompressed) that is decompressed. Writers close chunks at a few MB
# (ours at 1 MiB, the mcap package's default 1 MiB); a chunk declaring more is refused as
# corrupt rather than given the memory it asks for.
MAX_CHUNK_BYTES = 64 << 20


class LogMessage(NamedTuple):
    """One recorded message: the zenoh key, the schema name, the bytes, MCAP's fields."""
    topic: str
    schema: str                 # schema name, "" when the channel has none
    encoding: str               # the channel's message_encoding ("protobuf")
    data: bytes
    log_ns: int
    publish_ns: int
    sequence: int


@dataclass(frozen=True)
class Damage:
    offset: int                 # first byte that could not be read
    kind: str                   # "truncated" | "corrupt"
    reason: str


@dataclass
class ChunkInfo:
    offset: int                 # of the chunk record
    start_ns: int               # message_start_time
    end_ns: int                 # message_end_time
    complete: bool              # False: the file ends inside this chunk


@dataclass
class FileReport:
    """How much of a file was readable: filled by the structure pass and by ``batches()``."""
    path: Path
    size: int
    finished: bool = False           # a footer and the closing magic were found
    messages: int = 0                # complete messages recovered (after batches() ran)
    expected: int | None = None      # message count of the file's statistics, when present
    damage: list[Damage] = field(default_factory=list)
    lost_chunks: int = 0             # chunks skipped whole (corrupt, or cut before any message)
    cut_chunk_end_ns: int | None = None   # message_end_time of the chunk the end of the file cuts
    cut_chunk_messages: int = 0      # complete messages recovered from that chunk
    last_ns: int | None = None       # latest log time recovered

    @property
    def readable_end(self) -> int:
        """Byte offset where the first damage starts (the size when there is none)."""
        return self.damage[0].offset if self.damage else self.size

    @property
    def truncated(self) -> bool:
        return any(d.kind == "truncated" for d in self.damage)

    @property
    def corrupt(self) -> bool:
        return any(d.kind == "corrupt" for d in self.damage)

    read: bool = False               # batches() has run: the message counts are known

    def describe(self) -> str:
        """One line: what was recovered and what was lost (before the messages are read:
        where the damage is)."""
        name = self.path.name
        if not self.damage and self.finished:
            return f"{name}: complete, {self.messages} messages" if self.read else f"{name}: complete"
        if not self.read:
            d = self.damage[0] if self.damage else None
            if d is None or (d.kind == "truncated" and d.offset == self.size):
                return f"{name}: never closed (no footer), no record cut: reading it all"
            return f"{name}: {d.kind} at byte {d.offset} of {self.size} ({d.reason}): reading what comes before"
        got = f"recovered {self.messages} messages"
        if self.expected is not None:
            got += f" of {self.expected}"
        parts = []
        for d in self.damage:
            if d.kind == "truncated" and d.offset == self.size:
                parts.append("the file was never closed (no footer), but no record is cut")
            elif d.kind == "truncated" and self.cut_chunk_end_ns is not None and d.reason.endswith("inside a chunk"):
                parts.append(f"lost the tail: the file ({self.size} bytes) ends inside the chunk at byte "
                             f"{d.offset}, whose messages after the cut are gone")
            elif d.kind == "truncated":
                parts.append(f"lost the tail after byte {d.offset} of {self.size} ({d.reason})")
            else:
                parts.append(f"corrupt at byte {d.offset} ({d.reason})")
        if self.cut_chunk_end_ns is not None:
            if self.cut_chunk_messages:
                got += f" ({self.cut_chunk_messages} from the cut chunk)"
            if self.last_ns is not None and self.cut_chunk_end_ns > self.last_ns:
                parts.append(f"the cut chunk held messages up to "
                             f"{(self.cut_chunk_end_ns - self.last_ns) / 1e9:.3f} s after the last one recovered")
        return f"{name}: {got}; " + "; ".join(parts)


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string runs past its record")
    return bytes(buf[pos + 4:end]).decode("utf-8"), end


class McapFile:
    """One MCAP file, readable however it ended. Raises ``InputError`` when
    the file cannot be opened or is not MCAP at all."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise InputError(f"cannot read '{self.path}': {e.strerror}") from None
        size = self.path.stat().st_size
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            f.close()
            raise InputError(f"'{self.path}' is not an MCAP file (no MCAP magic at its start)")
        self._f = f                  # chunk bodies are read with os.pread: the GIL is released
        self._buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)   # record headers
        self.report = FileReport(self.path, size)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        self.chunks: list[ChunkInfo] = []
        self.at = 0                  # offset of the record ``batches()`` yielded last (for messages)
        self._loose: list[tuple[int, int]] = []     # (offset, end) of messages outside chunks
        self._items: list[tuple[str, int, int, bool]] = []   # (kind, offset, end, complete), file order
        self._walk()

    def close(self) -> None:
        self._buf.close()
        self._f.close()

    def __enter__(self) -> "McapFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ structure
    def _damage(self, offset: int, kind: str, reason: str) -> None:
        self.report.damage.append(Damage(offset, kind, reason))

    def _walk(self) -> None:
        buf, size = self._buf, self.report.size
        pos = len(MAGIC)
        while True:
            if pos == size:
                self._damage(pos, "truncated", "the file ends without a footer")
                return
            if size - pos < _REC.size:
                self._damage(pos, "truncated", "the file ends inside a record header")
                return
            op, length = _REC.unpack_from(buf, pos)
            if op == 0 and _zeros(buf, pos, size):
                self._damage(pos, "truncated", "the rest of the file is zeros")
                return
            if op == 0 or 0x0F < op < 0x80:
                self._damage(pos, "corrupt", f"no record starts here (opcode 0x{op:02x})")
                return
            body, end = pos + _REC.size, pos + _REC.size + length
            if end > size:
                if op == OP_CHUNK:
                    self._cut_chunk(pos, body)
                else:
                    self._damage(pos, "truncated", f"the file ends inside a record (opcode 0x{op:02x})")
                return
            try:
                done = self._record(op, pos, body, end)
            except (ValueError, struct.error, UnicodeDecodeError, McapError, EOFError) as e:
                self._damage(pos, "corrupt", f"record (opcode 0x{op:02x}) does not parse: {e}")
                return
            if done:
                if end + len(MAGIC) > size and MAGIC.startswith(bytes(buf[end:size])):
                    self._damage(end, "truncated", "the file ends inside the closing magic")
                elif buf[end:end + len(MAGIC)] != MAGIC:
                    self._damage(end, "corrupt", "no MCAP magic after the footer")
                elif end + len(MAGIC) != size:
                    self._damage(end + len(MAGIC), "corrupt", "bytes after the closing magic")
                else:
                    self.report.finished = True
                return
            pos = end

    def _record(self, op: int, pos: int, body: int, end: int) -> bool:
        """Note one complete record; True at the footer."""
        buf = self._buf
        if op == OP_CHUNK:
            start_ns, end_ns, _usize, _crc = _CHUNK.unpack_from(buf, body)
            self.chunks.append(ChunkInfo(pos, start_ns, end_ns, True))
            self._items.append(("chunk", pos, end, True))
        elif op == OP_MESSAGE:
            self._loose.append((pos, end))
            self._items.append(("message", pos, end, True))
        elif op in (OP_SCHEMA, OP_CHANNEL):
            self._define(op, bytes(buf[body:end]))
            self._items.append(("define", pos, end, True))
        elif op == OP_HEADER:
            self.header = Header.read(ReadDataStream(BytesIO(bytes(buf[body:end]))))
        elif op == OP_METADATA:
            self.metadata.append(Metadata.read(ReadDataStream(BytesIO(bytes(buf[body:end])))))
        elif op == OP_STATISTICS:
            st = Statistics.read(ReadDataStream(BytesIO(bytes(buf[body:end]))))
            self.report.expected = st.message_count
        elif op == OP_FOOTER:
            return True
        return False   # indexes, attachments, data end, unknown opcodes: nothing to keep

    def _define(self, op: int, body: bytes) -> None:
        s = ReadDataStream(BytesIO(body))
        if op == OP_SCHEMA:
            rec = Schema.read(s)
            self.schemas[rec.id] = rec
        else:
            rec = Channel.read(s)
            self.channels[rec.id] = rec

    def _cut_chunk(self, pos: int, body: int) -> None:
        """A chunk record that the end of the file cuts: keep it if its header is whole."""
        size = self.report.size
        if size - body >= _CHUNK.size:
            start_ns, end_ns, _, _ = _CHUNK.unpack_from(self._buf, body)
            self.chunks.append(ChunkInfo(pos, start_ns, end_ns, False))
            self._items.append(("chunk", pos, size, False))
            self.report.cut_chunk_end_ns = end_ns
        self._damage(pos, "truncated", "the file ends inside a chunk")

    def topics(self) -> dict[str, tuple[str, str]]:
        """topic → (schema name, message encoding) of the channels the file defines: from
        its summary when finished, else from its first chunk (a writer defines a channel
        in the chunk where the channel's first message is; later ones are not seen)."""
        if not self.channels:
            first = next((it for it in self._items if it[0] == "chunk"), None)
            if first is not None:
                self._chunk(first[1], first[2], first[3])
        return {c.topic: (self.schemas[c.schema_id].name if c.schema_id in self.schemas else "",
                          c.message_encoding) for c in self.channels.values()}

    # ------------------------------------------------------------------ time span
    @property
    def start_ns(self) -> int | None:
        """Earliest log time the file announces (chunk headers, loose messages)."""
        times = [c.start_ns for c in self.chunks] + [self._loose_time(p) for p, _ in self._loose[:1]]
        return min(times) if times else None

    @property
    def end_ns(self) -> int | None:
        """Latest log time the chunk headers announce (a cut chunk's too) and loose messages."""
        times = [c.end_ns for c in self.chunks] + [self._loose_time(p) for p, _ in self._loose[-1:]]
        return max(times) if times else None

    def _loose_time(self, pos: int) -> int:
        return _MSG.unpack_from(self._buf, pos + _REC.size)[2]

    # ------------------------------------------------------------------ messages
    def batches(self) -> Iterator[tuple[int, list[LogMessage]]]:
        """(first log time announced, messages) per chunk (or per loose message) in file
        order. Counts what it yields into ``report.messages``; a chunk whose bytes are not
        what its header says is skipped and noted as corrupt."""
        self.report.messages = self.report.lost_chunks = self.report.cut_chunk_messages = 0
        self.report.last_ns = None
        self.report.damage = [d for d in self.report.damage if not d.reason.startswith("chunk ")]
        buf = self._buf
        for kind, pos, end, complete in self._items:
            if kind == "define":
                op, length = _REC.unpack_from(buf, pos)
                self._define(op, bytes(buf[pos + _REC.size:end]))
            elif kind == "message":
                out: list[LogMessage] = []
                self._parse_records(buf, pos, end, out)
                self.report.messages += len(out)
                if out:
                    t = out[0].log_ns
                    self.report.last_ns = t if self.report.last_ns is None else max(t, self.report.last_ns)
                    self.at = pos
                    yield t, out
            else:
                out = self._chunk(pos, end, complete)
                self.report.messages += len(out)
                if not complete:
                    self.report.cut_chunk_messages = len(out)
                if out:
                    last = max(m.log_ns for m in out)
                    if self.report.last_ns is None or last > self.report.last_ns:
                        self.report.last_ns = last
                    self.at = pos
                    yield _CHUNK.unpack_from(buf, pos + _REC.size)[0], out
        # the cut chunk's messages are counted; close the report
        self._sort_damage()
        self.report.read = True

    def _sort_damage(self) -> None:
        self.report.damage.sort(key=lambda d: d.offset)

    def _chunk(self, pos: int, end: int, complete: bool) -> list[LogMessage]:
        buf = self._buf
        body = pos + _REC.size
        out: list[LogMessage] = []
        try:
            _start, _end, usize, crc = _CHUNK.unpack_from(buf, body)
            if usize > MAX_CHUNK_BYTES:
                raise ValueError(f"declares {usize} bytes uncompressed (more than the {MAX_CHUNK_BYTES} "
                                 f"a chunk may hold here)")
            comp, p = _string(buf, body + _CHUNK.size)
            if p + 8 > end:
                raise ValueError("chunk header cut")
            (clen,) = _U64.unpack_from(buf, p)
            if complete and p + 8 + clen > end:
                raise ValueError("compressed size runs past the record")
            # pread, not a slice of the mmap: copying from the mapping faults its pages in
            # while holding the GIL, which stalls a replay's due messages for milliseconds
            data = os.pread(self._f.fileno(), min(p + 8 + clen, end) - (p + 8), p + 8)
            if not complete:
                raw = _partial(comp, data, MAX_CHUNK_BYTES)
            else:
                raw = _decompress(comp, data, usize)
                if crc and zlib.crc32(raw) != crc:
                    raise ValueError("CRC mismatch")
        except (ValueError, struct.error, UnicodeDecodeError, zstandard.ZstdError, RuntimeError) as e:
            self.report.lost_chunks += 1
            if complete:
                self._damage(pos, "corrupt", f"chunk {e}")
            return out
        self._parse_records(raw, 0, len(raw), out)
        if not out and not complete:
            self.report.lost_chunks += 1
        return out

    def _parse_records(self, buf, pos: int, end: int, out: list[LogMessage]) -> None:
        """Messages (and schema/channel definitions) of a record run; stops at a record
        that does not fit (the cut end of a partly decompressed chunk)."""
        channels, schemas = self.channels, self.schemas
        rec, msg = _REC.unpack_from, _MSG.unpack_from
        cache: dict[int, tuple[str, str, str]] = {}
        while pos + _REC.size <= end:
            op, length = rec(buf, pos)
            body = pos + _REC.size
            nxt = body + length
            if nxt > end:
                break
            if op == OP_MESSAGE:
                cid, seq, log_ns, pub_ns = msg(buf, body)
                info = cache.get(cid)
                if info is None:
                    ch = channels.get(cid)
                    if ch is None:
                        pos = nxt            # a message of an unknown channel cannot be placed
                        continue
                    sc = schemas.get(ch.schema_id)
                    info = cache[cid] = (ch.topic, sc.name if sc else "", ch.message_encoding)
                out.append(LogMessage(info[0], info[1], info[2], bytes(buf[body + _MSG.size:nxt]),
                                      log_ns, pub_ns, seq))
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._define(op, bytes(buf[body:nxt]))
                cache.clear()
            pos = nxt


def _zeros(buf, pos: int, end: int, step: int = 1 << 20) -> bool:
    """True when ``buf[pos:end]`` is all zero bytes (what a crash can leave at a file's end)."""
    for a in range(pos, end, step):
        b = min(end, a + step)
        if buf[a:b] != bytes(b - a):
            return False
    return True


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A whole chunk's records: exactly ``size`` bytes (its header's uncompressed size, at
    most ``MAX_CHUNK_BYTES``), or ValueError. The frame's own content size is checked
    before anything is allocated for it."""
    if compression == "":
        raw = data
    elif compression == "zstd":
        declared = zstandard.frame_content_size(data)
        if declared > size:
            raise ValueError(f"zstd frame declares {declared} bytes, the chunk header {size}")
        raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        lz4 = _lz4()
        declared = lz4.get_frame_info(data)["content_size"]
        if declared > size:
            raise ValueError(f"lz4 frame declares {declared} bytes, the chunk header {size}")
        d = lz4.LZ4FrameDecompressor()
        raw = d.decompress(data, max_length=size + 1)
    else:
        raise ValueError(f"unknown compression '{compression}'")
    if len(raw) != size:
        raise ValueError(f"decompresses to {len(raw)} bytes{'+' if len(raw) > size else ''}, "
                         f"its header says {size}")
    return raw


def _lz4():
    try:
        import lz4.frame
    except ImportError:
        raise ValueError("lz4 compression (the lz4 package is not installed)") from None
    return lz4.frame


def _partial(compression: str, data, limit: int) -> bytes:
    """As much of a cut chunk as decompresses (whole zstd blocks), at most ``limit`` bytes:
    the input goes in pieces of 256 bytes, which hold at most 64 zstd blocks of at most
    128 KiB each, so the output never runs more than 8 MiB past the limit."""
    data = bytes(data)
    if compression == "":
        return data[:limit]
    if compression != "zstd":
        return b""   # lz4 frames are not decoded in part
    d = zstandard.ZstdDecompressor().decompressobj()
    out = bytearray()
    step = 256
    try:
        for a in range(0, len(data), step):
            out += d.decompress(data[a:a + step])
            if len(out) > limit:
                return bytes(out[:limit])
    except zstandard.ZstdError:
        pass
    return bytes(out)

"""MCAP written record by record: the message path in two struct packs.

``McapWriter`` writes the file layout of the spec's records (what ``mcap``'s ``Writer``
with its defaults writes, less its empty summary groups), because the recorder writes every
message of the bus and ``mcap``'s ``Writer`` spends too much Python per message for it
(the figures: docs/performance.md, "Recorder and replay"). A message is one header pack and
its bytes appended to the chunk in progress; a closed chunk is compressed (a reused
``ZstdCompressor`` at ``zstd_level``, default 1), checksummed and written by a worker
thread, so the recorder's thread goes on taking messages meanwhile. The rare records
(header, schema, channel, metadata, indexes, statistics, footer) go through ``mcap.records``.

Schema and channel records go into the chunk in progress, as ``mcap``'s writer does, so
a file cut short still defines what its complete chunks hold (``replay.mcapfile``).
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib
from typing import BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (Channel, ChunkIndex, DataEnd, Header, McapRecord, Metadata, MetadataIndex, Schema,
                          Statistics, SummaryOffset)

from replay.mcapfile import MAGIC, OP_CHANNEL, OP_CHUNK, OP_CHUNK_INDEX, OP_FOOTER, OP_MESSAGE, OP_MESSAGE_INDEX
from replay.mcapfile import OP_METADATA_INDEX, OP_SCHEMA, OP_STATISTICS

_MSG_HEAD = struct.Struct("<BQHIQQ")        # opcode, length | channel, sequence, log_time, publish_time
_MSG_FIXED = _MSG_HEAD.size - 9             # message body bytes before the data
_CHUNK_HEAD = struct.Struct("<BQQQQI")      # opcode, length | start, end, uncompressed size, crc
_INDEX_HEAD = struct.Struct("<BQHI")        # opcode, length | channel, records byte length
_FOOTER = struct.Struct("<BQQQ")            # opcode, length | summary_start, summary_offset_start
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")


def _record(rec: McapRecord) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class McapWriter:
    """Writes an MCAP file to ``stream`` (opened binary, at its start): chunked, zstd,
    message and chunk indexes, statistics, summary offsets, CRCs of chunks and summary.

    Same calls as ``mcap.writer.Writer``: ``start``, ``register_schema``,
    ``register_channel``, ``add_message``, ``add_metadata``, ``flush`` (close the chunk
    in progress and flush the stream), ``finish`` (summary and footer; the stream stays
    open).

    ``background=True`` (default): a closed chunk is compressed, checksummed and written
    by a worker thread (zstd, crc32 and the file write release the GIL), in order with
    everything else written, at most ``depth`` chunks behind; the caller goes on filling
    the next chunk. ``flush`` and ``finish`` wait for the worker; ``close_chunk`` does
    not. An error of the worker (a full disk) is raised by the caller's next call."""

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 1 << 20, zstd_level: int = 1,
                 background: bool = True, depth: int = 2):
        self._s = stream
        self.chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._chunk = bytearray()                 # records of the chunk in progress
        self._index: dict[int, list[int]] = {}    # channel → [log_time, offset, log_time, offset, ...]
        self._cstart = self._cend = 0             # log time span of the chunk in progress
        self._cmessages = 0
        self._counts: dict[int, int] = {}         # messages per channel, closed chunks
        self.message_count = 0                    # closed chunks
        self._start = self._end = 0
        self._finished = False
        self._sent = 0                            # bytes handed to the file side (raw chunks) ...
        # the file side (the worker's, in background mode)
        self._pos = stream.tell()
        self._done = 0                            # ... and written by it
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._error: BaseException | None = None
        self._jobs: queue.Queue | None = None
        if background:
            self._jobs = queue.Queue(maxsize=depth)
            self._worker = threading.Thread(target=self._work, name="mcap-writer", daemon=True)
            self._worker.start()

    # ------------------------------------------------------------------ the file side
    def _work(self) -> None:
        while True:
            job, args, done = self._jobs.get()
            if job is None:
                return
            if self._error is None:
                try:
                    job(*args)
                except BaseException as e:      # raised in the caller's thread, next call
                    self._error = e
            if done is not None:
                done.set()

    def _do(self, job, *args, wait: bool = False) -> None:
        """Run ``job(*args)`` on the file side, in order with what came before."""
        self._raise()
        if self._jobs is None:
            job(*args)
            return
        done = threading.Event() if wait else None
        self._jobs.put((job, args, done))
        if done is not None:
            done.wait()
            self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def _write(self, data: bytes) -> None:
        self._s.write(data)
        self._pos += len(data)

    def _write_metadata(self, name: str, raw: bytes) -> None:
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(raw), name=name))
        self._write(raw)

    def _write_chunk(self, raw: bytearray, index: dict[int, list[int]], cstart: int, cend: int) -> None:
        comp = self._zstd.compress(raw)
        chunk_offset = self._pos
        body_len = 8 + 8 + 8 + 4 + (4 + 4) + 8 + len(comp)
        out = [_CHUNK_HEAD.pack(OP_CHUNK, body_len, cstart, cend, len(raw), zlib.crc32(raw)),
               b"\x04\x00\x00\x00zstd", _U64.pack(len(comp)), comp]
        index_start = chunk_offset + 9 + body_len
        offsets: dict[int, int] = {}
        pos = index_start
        for cid, flat in index.items():
            n = len(flat)
            offsets[cid] = pos
            out.append(_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 2 + 4 + 8 * n, cid, 8 * n))
            out.append(struct.pack(f"<{n}Q", *flat))
            pos += 9 + 2 + 4 + 8 * n
        for b in out:
            self._s.write(b)
        self._pos = pos
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=cstart, message_end_time=cend, chunk_start_offset=chunk_offset,
            chunk_length=9 + body_len, message_index_offsets=offsets, message_index_length=pos - index_start,
            compression="zstd", compressed_size=len(comp), uncompressed_size=len(raw)))
        self._done += len(raw)

    def tell(self) -> int:
        """Bytes of the file so far, counting chunks still on their way at their raw size
        (an upper bound: what the file will be at least as soon as they are written)."""
        return self._pos + (self._sent - self._done)

    # ------------------------------------------------------------------ definitions
    def start(self, profile: str = "", library: str = "") -> None:
        self._do(self._write, MAGIC + _record(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self.schemas) + 1
        self.schemas[sid] = rec = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._chunk += _record(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        cid = len(self.channels) + 1
        self.channels[cid] = rec = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                           schema_id=schema_id, metadata=dict(metadata or {}))
        self._chunk += _record(rec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record now (between chunks; the chunk in progress goes on)."""
        self._do(self._write_metadata, name, _record(Metadata(name=name, metadata=data)))

    # ------------------------------------------------------------------ messages
    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        buf = self._chunk
        idx = self._index.get(channel_id)
        if idx is None:
            if channel_id not in self.channels:
                raise ValueError(f"channel {channel_id} is not registered")
            idx = self._index[channel_id] = []
        idx.append(log_time)
        idx.append(len(buf))
        buf += _MSG_HEAD.pack(OP_MESSAGE, _MSG_FIXED + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        if self._cmessages == 0:
            self._cstart = self._cend = log_time
        elif log_time < self._cstart:
            self._cstart = log_time
        elif log_time > self._cend:
            self._cend = log_time
        self._cmessages += 1
        if len(buf) > self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Hand the chunk in progress to the file side (when it holds a message) and flush
        the stream after it, without waiting."""
        if self._cmessages == 0:
            return                                 # definitions only: they wait for a message
        raw, index = self._chunk, self._index
        for cid, flat in index.items():
            self._counts[cid] = self._counts.get(cid, 0) + len(flat) // 2
        if self.message_count == 0:
            self._start, self._end = self._cstart, self._cend
        else:
            self._start, self._end = min(self._start, self._cstart), max(self._end, self._cend)
        self.message_count += self._cmessages
        self._chunk = bytearray()
        self._index = {}
        self._cmessages = 0
        self._sent += len(raw)
        self._do(self._write_chunk, raw, index, self._cstart, self._cend)
        self._do(self._s.flush)

    def flush(self) -> None:
        """Close the chunk in progress (if it holds a message); return once it and all
        before it are written and the stream is flushed."""
        self.close_chunk()
        self._do(self._s.flush, wait=True)

    # ------------------------------------------------------------------ the end
    def finish(self) -> None:
        """The chunk in progress, the data end, the summary and the footer; the worker ends."""
        if self._finished:
            return
        self._finished = True
        try:
            self.close_chunk()
            self._do(self._write_summary, wait=True)
        finally:
            if self._jobs is not None:
                self._jobs.put((None, (), None))
                self._worker.join()

    def _write_summary(self) -> None:
        s = self._s
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        groups: list[tuple[int, list[McapRecord]]] = [
            (OP_SCHEMA, list(self.schemas.values())),
            (OP_CHANNEL, list(self.channels.values())),
            (OP_STATISTICS, [Statistics(
                message_count=self.message_count, schema_count=len(self.schemas),
                channel_count=len(self.channels), attachment_count=0,
                metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                message_start_time=self._start, message_end_time=self._end,
                channel_message_counts=dict(sorted(self._counts.items())))]),
            (OP_CHUNK_INDEX, self._chunk_indexes),
            (OP_METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for op, records in groups:
            if not records:
                continue
            start = len(summary)
            for r in records:
                summary += _record(r)
            offsets.append(SummaryOffset(group_opcode=op, group_start=summary_start + start,
                                         group_length=len(summary) - start))
        summary_offset_start = summary_start + len(summary)
        for o in offsets:
            summary += _record(o)
        head = _FOOTER.pack(OP_FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(head, zlib.crc32(summary))
        self._write(bytes(summary))
        self._write(head + _U32.pack(crc) + MAGIC)
        s.flush()

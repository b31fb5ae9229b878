"""MCAP log writer: chunked, zstd-compressed, protobuf schemas as FileDescriptorSets.

MCAP fields as they are meant: ``log_time`` = when the message was received (or made,
offline), ``publish_time`` = time of its first sample, ``sequence`` = the channel's
sequence number. A chunk is closed at ``chunk_bytes`` or after ``flush_s`` seconds, so a
killed recorder loses at most the chunk in progress; it is compressed at ``zstd_level``
(1: the recorder keeps up with ``rig replay --max``; 3, zstd's default, is ~3× slower for
files ~8 % smaller). The records are written by ``replay.mcapwriter``. ``split_bytes`` / ``split_s`` start a
new file (``run.mcap``, ``run_001.mcap``, ...), each with the schemas and metadata it needs.
"""

from __future__ import annotations

import time
from pathlib import Path

from rig.bus import wire

from replay.mcapwriter import McapWriter

PROFILE = "rig.v1"
_U64_MAX = (1 << 64) - 1   # MCAP header profile: "protobuf messages of rig/wire.proto"


def split_name(path: Path, index: int) -> Path:
    """``run.mcap`` for the first file, ``run_001.mcap`` for the second, ..."""
    return path if index == 0 else path.with_name(f"{path.stem}_{index:03d}{path.suffix}")


class LogWriter:
    """Writes messages of known schemas to one MCAP file or a split series."""

    def __init__(self, path: str | Path, *, metadata: dict[str, dict[str, str]] | None = None,
                 chunk_bytes: int = 1 << 20, flush_s: float = 1.0,
                 split_bytes: int | None = None, split_s: float | None = None,
                 overwrite: bool = True, zstd_level: int = 1):
        """``overwrite=False`` never replaces a file: the series starts at the first free
        name (a recorder restarted after a crash continues beside the old, recoverable file)."""
        self.path = Path(path)
        self.overwrite = overwrite
        self._index = 0
        self.metadata = dict(metadata or {})
        self.chunk_bytes, self.flush_s, self.zstd_level = chunk_bytes, flush_s, zstd_level
        self.split_bytes, self.split_s = split_bytes, split_s
        self.files: list[Path] = []
        self.messages = 0
        self._open(0)

    # ------------------------------------------------------------------ files
    def _open(self, index: int) -> None:
        index = max(index, self._index)
        while True:
            p = split_name(self.path, index)
            try:
                self._f = open(p, "wb" if self.overwrite else "xb")
                break
            except FileExistsError:
                index += 1
        self._index = index + 1
        self._w = McapWriter(self._f, chunk_size=self.chunk_bytes, zstd_level=self.zstd_level)
        self._w.start(profile=PROFILE, library="virtual-rotor-rig")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._t_open = time.monotonic()
        self._t_flush = self._t_open
        self._first_log_ns: int | None = None
        self._pending = 0                  # messages not yet flushed to the file
        self.files.append(p)
        for name, data in self.metadata.items():
            self._w.add_metadata(name, data)

    def _close_file(self) -> None:
        try:
            self._w.finish()
        finally:
            self._f.close()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record now, and in every later split file too."""
        self.metadata[name] = data
        self._w.add_metadata(name, data)

    # ------------------------------------------------------------------ messages
    def _channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema)
            if sid is None:
                cls = wire.BY_SCHEMA.get(schema)
                if cls is None:
                    raise ValueError(f"schema: unknown message type '{schema}' on '{topic}'")
                sid = self._w.register_schema(schema, "protobuf", wire.file_descriptor_set(cls))
                self._schemas[schema] = sid
            ch = self._w.register_channel(topic, "protobuf", sid)
            self._channels[topic] = ch
        return ch

    def write(self, topic: str, schema: str, data: bytes, *, log_ns: int, publish_ns: int,
              sequence: int = 0) -> None:
        """Append one message (a ValueError for a schema we do not know)."""
        if self._due_split(len(data), log_ns):
            self._close_file()
            self._open(self._index)
        ch = self._channel(topic, schema)
        if self._first_log_ns is None:
            self._first_log_ns = log_ns
        # publish_time is the message's own claim (its first sample's time): a negative one
        # from a hostile publisher is written as 0, not allowed to stop the writer
        self._w.add_message(ch, log_time=log_ns, data=data, publish_time=min(max(publish_ns, 0), _U64_MAX),
                            sequence=sequence & 0xFFFFFFFF)
        self.messages += 1
        self._pending += 1
        self.tick()

    def tick(self) -> None:
        """Close the chunk in progress when it is older than ``flush_s`` (a recorder calls
        this when idle too, so a quiet bus does not leave messages only in memory)."""
        now = time.monotonic()
        if self._pending and now - self._t_flush >= self.flush_s:
            self._w.close_chunk()
            self._pending = 0
            self._t_flush = now

    def _due_split(self, nbytes: int, log_ns: int) -> bool:
        if self._first_log_ns is None:
            return False
        if self.split_bytes is not None and self._w.tell() + nbytes > self.split_bytes:
            return True
        return self.split_s is not None and (log_ns - self._first_log_ns) >= self.split_s * 1e9

    def write_outgoing(self, m: wire.Outgoing, log_ns: int | None = None) -> None:
        self.write(m.topic, m.schema, m.data, log_ns=m.publish_ns if log_ns is None else log_ns,
                   publish_ns=m.publish_ns, sequence=m.sequence)

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._close_file()

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

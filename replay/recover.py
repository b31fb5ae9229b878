"""``rig recover IN OUT``: every readable message of a damaged MCAP into a new, finished,
indexed file (rosbag2's reindexer, for MCAP).

Reading is ``replay.mcapfile`` (record by record, up to the damage, a cut chunk as far as
it decompresses); writing is the mcap package's Writer with the layout of
``replay.writer`` (chunked zstd, chunk indexes, statistics, summary). Schemas, channels
(with their metadata), metadata records, the header's profile and every message's
fields (log/publish time, sequence, bytes) are copied as they were; messages keep their
file order. Attachments are not copied (our logs have none).
"""

from __future__ import annotations

from pathlib import Path

from mcap.writer import CompressionType, Writer

from replay.mcapfile import FileReport, McapFile
from replay.writer import PROFILE
from rig.errors import InputError


def recover(src: str | Path, dst: str | Path, *, chunk_bytes: int = 1 << 20) -> FileReport:
    """Write what ``src`` holds to ``dst``; return the report of what was read and lost.
    InputError when ``src`` is not MCAP at all or ``dst`` is ``src``."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and dst.resolve() == src.resolve():
        raise InputError(f"OUT is IN ('{src}'): write the recovered log to a new file")
    with McapFile(src) as f:
        header = f.header
        with open(dst, "wb") as out:
            w = Writer(out, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
            w.start(profile=header.profile if header else PROFILE,
                    library=header.library if header and header.library else "virtual-rotor-rig")
            schema_ids: dict[int, int] = {}      # source schema id → new id
            channel_ids: dict[tuple[str, str, str], int] = {}
            for m in f.metadata:
                w.add_metadata(m.name, dict(m.metadata))
            for _start, batch in f.batches():
                for msg in batch:
                    key = (msg.topic, msg.schema, msg.encoding)
                    cid = channel_ids.get(key)
                    if cid is None:
                        cid = channel_ids[key] = _register(w, f, key, schema_ids)
                    w.add_message(cid, log_time=msg.log_ns, data=msg.data,
                                  publish_time=msg.publish_ns, sequence=msg.sequence)
            w.finish()
        return f.report


def _register(w: Writer, f: McapFile, key: tuple[str, str, str], schema_ids: dict[int, int]) -> int:
    """The source channel of (topic, schema name, encoding), registered in the new file."""
    topic, schema_name, encoding = key
    for ch in f.channels.values():
        sc = f.schemas.get(ch.schema_id)
        if ch.topic == topic and ch.message_encoding == encoding and (sc.name if sc else "") == schema_name:
            sid = 0
            if sc is not None:
                sid = schema_ids.get(sc.id)
                if sid is None:
                    sid = schema_ids[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
            return w.register_channel(topic, encoding, sid, dict(ch.metadata))
    raise AssertionError(f"no channel for {key}")   # a message is only yielded with its channel

"""The wire format: protobuf messages of ``wire.proto``, topics (= zenoh keys) and schemas.

No sockets here: this module turns numbers into bytes and back. A topic's last path
segments say which message it carries (``topic_kind``), and each message's full name
(``rig.v1.SampleBlock``) is its MCAP schema name and the schema suffix of its zenoh
encoding, so a recorder or a reader never guesses.
"""

from __future__ import annotations

import json
import operator
import struct
from dataclasses import dataclass

import numpy as np
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import DecodeError, Message

from rig import wire_pb2 as pb

DEFAULT_RIG_ID = "virtual"
CHANNELS = ("disk1_v", "disk1_h", "disk2_v", "disk2_h",
            "support3_v", "support3_h", "frame3_v", "frame3_h")

# topic kind → message class; the kind is the first segment after rig/<id>/
MESSAGES: dict[str, type[Message]] = {
    "sensor": pb.SampleBlock,
    "speed": pb.Speed,
    "keyphasor": pb.Keyphasor,
    "status": pb.RigStatus,
    "truth": pb.GroundTruth,
    "diag": pb.DiagReport,
}
BY_SCHEMA: dict[str, type[Message]] = {cls.DESCRIPTOR.full_name: cls for cls in MESSAGES.values()}


def topic(rig_id: str, kind: str, channel: str | None = None) -> str:
    """``rig/<id>/<kind>[/<channel>]``, the zenoh key and MCAP topic."""
    if kind not in MESSAGES and kind not in ("meta", "control"):
        raise ValueError(f"topic kind: unknown '{kind}'")
    return f"rig/{rig_id}/{kind}" + (f"/{channel}" if channel else "")


def topic_kind(key: str) -> str | None:
    """The kind segment of ``rig/<id>/<kind>/...``, or None for a key outside that layout."""
    parts = key.split("/")
    return parts[2] if len(parts) >= 3 and parts[0] == "rig" else None


def message_class(key: str) -> type[Message] | None:
    """The message class a topic carries, or None when the topic is not ours."""
    kind = topic_kind(key)
    return MESSAGES.get(kind) if kind else None


def schema_name(cls: type[Message]) -> str:
    return cls.DESCRIPTOR.full_name


def file_descriptor_set(cls: type[Message]) -> bytes:
    """The serialized FileDescriptorSet of ``cls`` and its imports: the MCAP schema data
    that lets any reader decode the message without our code."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


# A replayed message's place, in the zenoh attachment (the payload stays the log's bytes):
# its number in the replay's order of its rig's messages and on its topic (1, 2, ...; a
# message sent again keeps both). Layout: b"rig.replay/", the two numbers as unsigned
# 64-bit little-endian, then the replay's id (bytes): fixed, so that reading one costs
# a fraction of a microsecond at rig replay --max (~30 k messages a second). A recorder
# puts a replay's messages back in that order (replay.recorder.ReplayOrder).
REPLAY_MARK = b"rig.replay/"
_REPLAY_NUMBERS = struct.Struct("<QQ")
_REPLAY_ID_AT = len(REPLAY_MARK) + _REPLAY_NUMBERS.size


def replay_mark(replay_id: bytes, order: int, number: int) -> bytes:
    """The attachment of a replay's ``order``-th message of a rig, ``number``-th on its topic."""
    return REPLAY_MARK + _REPLAY_NUMBERS.pack(order, number) + replay_id


def replay_number(attachment: bytes | None) -> tuple[bytes, int, int] | None:
    """(replay id, order, number) of a ``replay_mark``; None for none or anything else."""
    if not attachment or len(attachment) <= _REPLAY_ID_AT or not attachment.startswith(REPLAY_MARK):
        return None
    order, number = _REPLAY_NUMBERS.unpack_from(attachment, len(REPLAY_MARK))
    return attachment[_REPLAY_ID_AT:], order, number


# A live publisher's identity, in the zenoh attachment of each of its samples: b"rig.source/"
# and its session id. A recorder keeps one source per topic (replay.recorder.SourceGuard);
# a replay's messages name their replay by their replay_mark instead.
SOURCE_MARK = b"rig.source/"


def source_mark(source_id: str) -> bytes:
    """The attachment of a live publisher's samples."""
    return SOURCE_MARK + source_id.encode()


def source_of(attachment: bytes | None) -> bytes:
    """Who sent a sample: a live publisher's id, a replay's id (b"replay/..."), or b""
    when the sample says nothing (any other attachment, or none)."""
    if not attachment:
        return b""
    if attachment.startswith(SOURCE_MARK):
        return attachment[len(SOURCE_MARK):]
    mark = replay_number(attachment)
    return b"replay/" + mark[0] if mark is not None else b""


DECODE_ERRORS = (DecodeError, RuntimeWarning, ValueError)   # what ``FromString`` raises on bad bytes


def decode(cls: type[Message], data: bytes) -> Message:
    """Parse ``data`` as ``cls``; a ValueError (one line) when the bytes are not one."""
    try:
        return cls.FromString(data)
    except DECODE_ERRORS as e:
        raise ValueError(f"payload: not a {schema_name(cls)} ({e})") from None


# ---------------------------------------------------------------- building messages

def calibration_message(cal: dict) -> pb.Calibration:
    """A ``Calibration`` from the sensors' calibration dict (extra keys ignored)."""
    fields = {f.name for f in pb.Calibration.DESCRIPTOR.fields}
    return pb.Calibration(**{k: v for k, v in cal.items() if k in fields})


def sample_block(channel: str, cal: pb.Calibration, t0_ns: int, fs_hz: float, sequence: int,
                 counts: np.ndarray) -> bytes:
    m = pb.SampleBlock(channel=channel, quantity=cal.quantity, unit=cal.unit, t0_ns=int(t0_ns),
                       sample_rate_hz=fs_hz, sequence=sequence)
    m.counts.extend(np.asarray(counts, np.int32).tolist())
    m.calibration.CopyFrom(cal)
    return m.SerializeToString()


# What a SampleBlock from a file or the bus may claim before it sizes anything: a DAQ
# samples at 1 Hz .. 10 MHz.
MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1e7


def block_problem(m: pb.SampleBlock) -> str | None:
    """Why a decoded SampleBlock cannot be placed on a time axis (one phrase), or None."""
    fs = m.sample_rate_hz
    if not MIN_RATE_HZ <= fs <= MAX_RATE_HZ:         # NaN fails too
        return f"sample_rate_hz {fs:g} is outside {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz"
    if not m.channel:
        return "no channel name"
    return None


def counts_to_units(x: np.ndarray, c: pb.Calibration, channel: str) -> np.ndarray:
    """In place: counts (float64) → engineering units, ``(x · volts_per_count − offset_v) /
    sensitivity_v_per_unit``; NaN (a gap) stays NaN. Refuses, naming ``channel``, a zero
    sensitivity and a calibration that turns a finite count into inf or NaN."""
    if c.sensitivity_v_per_unit == 0:
        raise ValueError(f"calibration: sensitivity_v_per_unit is 0 on channel '{channel}'")
    received = np.isfinite(x)
    with np.errstate(over="ignore", invalid="ignore"):
        x *= c.volts_per_count
        x -= c.offset_v
        x /= c.sensitivity_v_per_unit
    if not np.all(np.isfinite(x[received])):
        raise ValueError(f"calibration: channel '{channel}' converts to non-finite values "
                         f"(volts_per_count {c.volts_per_count:g}, offset_v {c.offset_v:g}, "
                         f"sensitivity_v_per_unit {c.sensitivity_v_per_unit:g})")
    return x


def block_values(m: pb.SampleBlock, *, engineering: bool = True) -> np.ndarray:
    """A SampleBlock's samples as float64: engineering units (default) or raw counts."""
    counts = np.array(m.counts, np.float64)
    return counts_to_units(counts, m.calibration, m.channel) if engineering else counts


@dataclass(frozen=True)
class Outgoing:
    """One message ready for the bus or a file: MCAP publish_time = time of its first sample."""
    topic: str
    schema: str
    data: bytes
    publish_ns: int
    sequence: int


# message class → its (publish time, sequence) fields: the time of the first sample for
# data, the wall time of making it for a status
STAMP_FIELDS: dict[type[Message], tuple[str, str]] = {
    pb.SampleBlock: ("t0_ns", "sequence"),
    pb.Keyphasor: ("t0_ns", "sequence"),
    pb.GroundTruth: ("t0_ns", "sequence"),
    pb.Speed: ("t_ns", "sequence"),
    pb.RigStatus: ("wall_ns", "sequence"),
    pb.DiagReport: ("t_start_ns", "sequence"),
}
STAMPERS = {cls: operator.attrgetter(*f) for cls, f in STAMP_FIELDS.items()}


def stamp(msg: Message) -> tuple[int, int]:
    """(publish time ns, sequence) of a decoded message: MCAP's publish_time and sequence.
    The time of the first sample for data, the wall time of making it for a status."""
    get = STAMPERS.get(type(msg))
    if get is None:
        raise ValueError(f"message: no stamp for {type(msg).__name__}")
    return get(msg)


MAX_JSON_BYTES = 1 << 20     # a meta answer or a report in JSON: a rig's meta is ~20 kB


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def json_value(raw: bytes | str) -> object:
    """JSON text from a file or the bus, parsed; ValueError (one line) for anything that is
    not strict JSON within ``MAX_JSON_BYTES``: NaN and Infinity are refused, and so is
    nesting too deep for the parser (a RecursionError otherwise)."""
    if len(raw) > MAX_JSON_BYTES:
        raise ValueError(f"{len(raw)} bytes of JSON (more than {MAX_JSON_BYTES})")
    try:
        return json.loads(raw, parse_constant=_no_constant)
    except RecursionError:
        raise ValueError("JSON nested too deep") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"not JSON ({' '.join(str(e).split())})") from None


def meta_record(meta: dict) -> tuple[str, dict[str, str]]:
    """The MCAP metadata record of a rig's ``meta`` answer: named like the queryable
    (``rig/<id>/meta``), one JSON text per top-level key (MCAP metadata is str → str)."""
    return (f"rig/{meta['rig_id']}/meta",
            {k: json.dumps(v, sort_keys=True, allow_nan=False) for k, v in meta.items()})

"""Input that parses but lies: logs, bus messages, specs and scenarios that are well-formed
and malicious. Every reader gives exit code 2 with one line, or counts and skips what it
cannot use; none asks for the memory a file declares, none runs code a file names
without being told to.

The command-line checks run in one child process under a memory cap (``RLIMIT_AS``,
``tests/capped_cli.py``): an allocation of what a hostile file declares fails there as a
MemoryError (exit 1, "internal error"), which the tests refuse. The hypothesis tests
generate their cases first, then run them all in that one child (a fresh interpreter per
case would cost a second each)."""

from __future__ import annotations

import json
import math
import os
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Chunk, Footer, Header, Message, Schema

from loopback import free_port, listening_session, until, wait_node
from replay.mcapfile import MAGIC, MAX_CHUNK_BYTES
from replay.mcapwriter import _record
from rig.bus import wire
from rig import wire_pb2 as pb

ROOT = Path(__file__).resolve().parents[1]
CAP_BYTES = 2 << 30            # the child's address space: the readers need ~0.6 GB
VIEW_CAP_BYTES = 6 << 30       # rerun's threads reserve ~3.7 GB of address space up front
START = 1_700_000_000_000_000_000
FS = 25600.0
CAL = wire.calibration_message({"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 20.0,
                                "volts_per_count": 1e-6, "location": "frame3", "direction": "v"})
FEW = settings(max_examples=25, deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


# ---------------------------------------------------------------- running rig under a cap

def run_capped(argvs: list[list[str]], cap: int = CAP_BYTES, timeout: float = 300.0) -> list[dict]:
    """Each command line through ``rig.cli.main`` in one child under ``RLIMIT_AS = cap``."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               RERUN_ANALYTICS="0")
    env.pop("RIG_DEBUG", None)
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "capped_cli.py")], input=json.dumps(argvs),
                       capture_output=True, text=True, timeout=timeout, preexec_fn=limit, env=env, cwd=ROOT)
    lines = [json.loads(ln) for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert len(lines) == len(argvs), f"the child stopped after {len(lines)} of {len(argvs)}: {r.stderr[-2000:]}"
    return lines


def refused_cleanly(res: dict) -> bool:
    """Exit 2 with one line naming the problem (never 1, an internal error, or a crash)."""
    lines = [ln for ln in res["stderr"].splitlines() if ln.startswith("rig: error:")]
    return res["code"] == 2 and len(lines) == 1 and "internal error" not in res["stderr"]


def _why(results: list[dict]) -> str:
    return "\n".join(f"{r['argv']} -> {r['code']}: {r['stderr'][-300:]}" for r in results)


# ---------------------------------------------------------------- MCAP files, record by record

def rec(r) -> bytes:
    return _record(r)


SCHEMA = rec(Schema(id=1, name="rig.v1.SampleBlock", encoding="protobuf",
                    data=wire.file_descriptor_set(pb.SampleBlock)))


def channel(cid: int = 1, topic: str = "rig/v/sensor/frame3_v", schema_id: int = 1) -> bytes:
    return rec(Channel(id=cid, topic=topic, message_encoding="protobuf", metadata={}, schema_id=schema_id))


def block(t0_ns: int = START, *, fs: float = FS, n: int = 256, seq: int = 0, ch: str = "frame3_v") -> bytes:
    return wire.sample_block(ch, CAL, t0_ns, fs, seq, np.arange(n, dtype=np.int32) % 97)


def message(data: bytes, log_ns: int = START, cid: int = 1, seq: int = 0) -> bytes:
    return rec(Message(channel_id=cid, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq))


def chunk(records: bytes, *, compression: str = "zstd", usize: int | None = None,
          frame: bytes | None = None, crc: bool = True) -> bytes:
    """A chunk record holding ``records``; ``usize`` and ``frame`` lie when given."""
    data = frame if frame is not None else (zstandard.ZstdCompressor().compress(records)
                                            if compression == "zstd" else records)
    return rec(Chunk(message_start_time=START, message_end_time=START + 10**9,
                     uncompressed_size=len(records) if usize is None else usize,
                     uncompressed_crc=zlib.crc32(records) if crc else 0, compression=compression, data=data))


def mcap(path: Path, *records: bytes, footer: bool = True) -> Path:
    body = MAGIC + rec(Header(profile="rig.v1", library="test")) + b"".join(records)
    if footer:
        body += rec(Footer(summary_start=0, summary_offset_start=0, summary_crc=0)) + MAGIC
    path.write_bytes(body)
    return path


def zstd_bomb_frame(declared: int, rle_blocks: int = 64) -> bytes:
    """A zstd frame whose header declares ``declared`` bytes of content (single segment,
    8-byte content size), then RLE blocks of 128 KiB each: a few hundred bytes on disk."""
    out = struct.pack("<IB", 0xFD2FB528, 0xE0) + struct.pack("<Q", declared)
    for i in range(rle_blocks):
        last = i == rle_blocks - 1
        out += (int(last) | (1 << 1) | ((128 << 10) << 3)).to_bytes(3, "little") + b"\x00"
    return out


def good_records(n_blocks: int = 8) -> bytes:
    return SCHEMA + channel() + b"".join(
        message(block(START + int(i * 256 / FS * 1e9), seq=i), START + i * 10**7, seq=i) for i in range(n_blocks))


READERS = [("diagnose", "{f}"), ("export", "{f} --to npz --out {d}/out.npz"),
           ("recover", "{f} {d}/recovered.mcap")]


def reader_argvs(f: Path, d: Path, readers=READERS) -> list[list[str]]:
    return [[cmd, *args.format(f=f, d=d).split()] for cmd, args in readers]


# ---------------------------------------------------------------- 1. logs are untrusted

def test_a_zstd_chunk_declaring_gigabytes_is_refused_as_corrupt_by_every_reader(tmp_path):
    """Two lies: the chunk header's uncompressed size, and (header small) the zstd frame's
    own content size, which python-zstandard allocates whatever ``max_output_size`` says."""
    files = {
        "header": mcap(tmp_path / "header.mcap", chunk(good_records(), usize=1 << 36)),
        "frame": mcap(tmp_path / "frame.mcap", chunk(good_records(), frame=zstd_bomb_frame(1 << 36))),
        "frame, header agrees": mcap(tmp_path / "both.mcap", chunk(good_records(), usize=MAX_CHUNK_BYTES,
                                                                   frame=zstd_bomb_frame(1 << 36))),
        "actual content past the header": mcap(tmp_path / "actual.mcap", chunk(
            good_records(), usize=1000, crc=False,
            frame=zstandard.ZstdCompressor(write_content_size=False).compress(bytes(1 << 24)))),
    }
    argvs = [a for f in files.values() for a in reader_argvs(f, tmp_path, READERS[:2])]
    results = run_capped(argvs)
    assert all(refused_cleanly(r) for r in results), _why(results)
    assert all("corrupt" in r["stderr"] and "byte" in r["stderr"] for r in results), _why(results)
    # recover says what it lost: the chunk, named by its offset; with no message left to keep
    # it writes no file (exit 2)
    results = run_capped([a for f in files.values() for a in reader_argvs(f, tmp_path, READERS[2:])])
    assert all(r["code"] == 2 and "corrupt at byte" in r["stderr"] for r in results), _why(results)
    assert not (tmp_path / "recovered.mcap").exists()


def test_an_lz4_chunk_declaring_more_than_its_header_is_refused(tmp_path):
    lz4 = pytest.importorskip("lz4.frame")
    recs = good_records()
    real, lie = lz4.LZ4FrameCompressor(), lz4.LZ4FrameCompressor()
    head, lie_head = real.begin(source_size=len(recs)), lie.begin(source_size=1 << 36)
    assert len(head) == len(lie_head)                 # same flags: the lie's header fits the real blocks
    frame = lie_head + real.compress(recs) + real.flush()
    assert lz4.get_frame_info(frame)["content_size"] == 1 << 36
    f = mcap(tmp_path / "lz4.mcap", chunk(recs, compression="lz4", frame=frame))
    results = run_capped(reader_argvs(f, tmp_path, READERS[:2]))
    assert all(refused_cleanly(r) for r in results), _why(results)


@pytest.mark.parametrize("fs", [1e15, float("nan"), float("inf"), 0.0, -25600.0, 1e-300])
def test_a_block_with_an_absurd_sample_rate_is_refused_naming_file_and_offset(tmp_path, fs):
    recs = good_records(4) + message(block(START + 10**8, fs=fs, seq=4), START + 10**8, seq=4)
    f = mcap(tmp_path / "rate.mcap", chunk(recs))
    results = run_capped(reader_argvs(f, tmp_path, READERS[:2]))
    assert all(refused_cleanly(r) for r in results), _why(results)
    assert all("rate.mcap" in r["stderr"] and "at byte" in r["stderr"] and "sample_rate_hz" in r["stderr"]
               for r in results), _why(results)


@pytest.mark.parametrize("offset_ns", [10**18, -10**18, 2**62])
def test_a_block_far_from_the_rest_does_not_size_the_grid(tmp_path, offset_ns):
    recs = good_records(4) + message(block(START + offset_ns, seq=4), START + 10**8, seq=4)
    f = mcap(tmp_path / "far.mcap", chunk(recs))
    results = run_capped(reader_argvs(f, tmp_path, READERS[:2]))
    assert all(refused_cleanly(r) for r in results), _why(results)
    assert all("frame3_v" in r["stderr"] and "far.mcap" in r["stderr"] for r in results), _why(results)


def test_channels_far_apart_are_not_exported_on_one_grid(tmp_path):
    recs = (good_records(4) + channel(2, "rig/v/sensor/frame3_h")
            + message(block(START + 10**17, ch="frame3_h"), START, cid=2))
    f = mcap(tmp_path / "apart.mcap", chunk(recs))
    (r,) = run_capped(reader_argvs(f, tmp_path, READERS[1:2]))
    assert refused_cleanly(r) and "do not overlap" in r["stderr"], _why([r])


def test_a_gap_the_grid_may_hold_is_still_read(tmp_path):
    """The control: a 5-minute outage between blocks is NaN in the grid, not an error."""
    recs = good_records(4) + message(block(START + 300 * 10**9, seq=9), START + 10**8, seq=9)
    f = mcap(tmp_path / "gap.mcap", chunk(recs))
    (r,) = run_capped(reader_argvs(f, tmp_path, READERS[1:2]))
    assert r["code"] == 0, _why([r])
    z = np.load(tmp_path / "out.npz", allow_pickle=False)
    assert len(z["frame3_v"]) == pytest.approx(300 * FS, rel=0.01) and np.isnan(z["frame3_v"]).mean() > 0.99


# structure-aware mutations of a valid file: headers, chunk sizes, compression frames

_MUTATIONS = st.one_of(
    st.tuples(st.just("usize"), st.integers(0, 2**64 - 1)),
    st.tuples(st.just("frame_size"), st.integers(0, 2**64 - 1)),
    st.tuples(st.just("record_length"), st.integers(0, 2**64 - 1)),
    st.tuples(st.just("compressed_length"), st.integers(0, 2**64 - 1)),
    st.tuples(st.just("compression"), st.sampled_from(["", "lz4", "zstd", "brotli", "\x00" * 3])),
    st.tuples(st.just("rate"), st.floats(allow_nan=True, allow_infinity=True)),
    st.tuples(st.just("t0"), st.integers(-2**63, 2**63 - 1)),
    st.tuples(st.just("counts"), st.integers(0, 200_000)),
    st.tuples(st.just("calibration"), st.floats(allow_nan=True, allow_infinity=True)),
    st.tuples(st.just("string_length"), st.integers(0, 2**32 - 1)),
)


def _mutated(kind: str, v) -> bytes:
    """The bytes of a small valid log with one field set to ``v``."""
    recs = good_records(4)
    if kind == "rate":
        recs += message(block(START + 10**8, fs=v, seq=4), seq=4)
    elif kind == "t0":
        recs += message(block(v, seq=4), seq=4)
    elif kind == "counts":
        recs += message(block(START + 10**8, n=v, seq=4), seq=4)
    elif kind == "calibration":
        m = pb.SampleBlock.FromString(block(START + 10**8, seq=4))
        m.calibration.volts_per_count = v
        recs += message(m.SerializeToString(), seq=4)
    c = bytearray(chunk(recs))
    # chunk record: opcode u8, length u64 | start u64, end u64, usize u64, crc u32, compression str, len u64
    at_usize, at_comp = 9 + 16, 9 + 28
    comp_len = struct.unpack_from("<I", c, at_comp)[0]
    at_clen = at_comp + 4 + comp_len
    if kind == "usize":
        struct.pack_into("<Q", c, at_usize, v)
    elif kind == "frame_size":
        frame = bytearray(c[at_clen + 8:])
        frame[4] |= 0xC0 | 0x20                        # 8-byte content size, single segment
        c = c[:at_clen + 8] + frame[:5] + struct.pack("<Q", v) + frame[5:]
        struct.pack_into("<Q", c, at_clen, len(c) - at_clen - 8)
        struct.pack_into("<Q", c, 1, len(c) - 9)
    elif kind == "record_length":
        struct.pack_into("<Q", c, 1, v)
    elif kind == "compressed_length":
        struct.pack_into("<Q", c, at_clen, v)
    elif kind == "compression":
        c = c[:at_comp] + struct.pack("<I", len(v.encode())) + v.encode() + c[at_clen:]
        struct.pack_into("<Q", c, 1, len(c) - 9)
    elif kind == "string_length":
        struct.pack_into("<I", c, at_comp, v)
    return bytes(c)


def test_mutated_logs_give_exit_2_or_what_they_hold_never_an_internal_error(tmp_path):
    cases: list[tuple[str, object]] = []

    @settings(FEW, max_examples=60)
    @given(_MUTATIONS)
    def collect(m):
        cases.append(m)

    collect()
    argvs = []
    for i, (kind, v) in enumerate(cases):
        f = mcap(tmp_path / f"m{i}.mcap", _mutated(kind, v))
        argvs += reader_argvs(f, tmp_path)
    results = run_capped(argvs)
    bad = [r for r in results if r["code"] not in (0, 2) or "internal error" in r["stderr"]
           or (r["code"] == 2 and not refused_cleanly(r))]
    assert bad == [], _why(bad)
    assert sum(r["code"] == 2 for r in results) >= len(cases) // 3, "the mutations did not bite"


def test_view_from_a_hostile_log_refuses_or_counts_never_an_internal_error(tmp_path):
    files = [mcap(tmp_path / "bomb.mcap", chunk(good_records(), frame=zstd_bomb_frame(1 << 36))),
             mcap(tmp_path / "rate.mcap", chunk(good_records(4) + message(block(START + 10**8, fs=1e15, seq=4)))),
             mcap(tmp_path / "far.mcap", chunk(good_records(4) + message(block(START + 10**18, seq=4))))]
    results = run_capped([["view", "--from", str(f), "--save", str(tmp_path / f"{f.stem}.rrd"), "--set", "rig.id=v"]
                          for f in files],
                         cap=VIEW_CAP_BYTES)
    bomb, rate, far = results
    assert refused_cleanly(bomb) and "corrupt" in bomb["stderr"], _why([bomb])
    for r in (rate, far):     # read to the end; the block it cannot place is counted, not drawn
        assert r["code"] == 0 and "(4 blocks" in r["stderr"] and (
            "1 refused" in r["stderr"] or "1 undecodable" in r["stderr"]), _why([r])


# ---------------------------------------------------------------- 2. the bus is untrusted

def _field_values(f, depth: int):
    """A strategy for one protobuf field: any value its type allows (NaN, ±inf, extremes)."""
    from google.protobuf.descriptor import FieldDescriptor as F

    ints = {F.TYPE_INT64: (-2**63, 2**63 - 1), F.TYPE_SINT64: (-2**63, 2**63 - 1), F.TYPE_SFIXED64: (-2**63, 2**63 - 1),
            F.TYPE_UINT64: (0, 2**64 - 1), F.TYPE_FIXED64: (0, 2**64 - 1), F.TYPE_INT32: (-2**31, 2**31 - 1),
            F.TYPE_SINT32: (-2**31, 2**31 - 1), F.TYPE_SFIXED32: (-2**31, 2**31 - 1), F.TYPE_UINT32: (0, 2**32 - 1),
            F.TYPE_FIXED32: (0, 2**32 - 1)}
    if f.type in ints:
        lo, hi = ints[f.type]
        one = st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, -1 if lo else 1]))
    elif f.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
        one = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64 if f.type == F.TYPE_DOUBLE else 32),
                        st.sampled_from([0.0, 1e308, -1e308, 5e-324, float("nan"), float("inf")]))
    elif f.type == F.TYPE_BOOL:
        one = st.booleans()
    elif f.type == F.TYPE_STRING:
        one = st.one_of(st.text(max_size=30), st.sampled_from(["", "frame3_v", "/", "../../x", "a" * 5000]))
    elif f.type == F.TYPE_MESSAGE:
        one = pb_message(f.message_type._concrete_class, depth + 1) if depth < 2 else st.nothing()
    else:
        one = st.nothing()
    if f.is_repeated:
        return st.lists(one, max_size=2048 if f.type != F.TYPE_MESSAGE else 8)
    return one


def pb_message(cls, depth: int = 0):
    """Valid protobuf messages of ``cls`` with random field values (fields may be unset)."""
    fields = {f.name: _field_values(f, depth) for f in cls.DESCRIPTOR.fields}

    @st.composite
    def build(draw):
        m = cls()
        for name, strat in fields.items():
            if not draw(st.booleans()):
                continue
            v = draw(strat)
            target = getattr(m, name)
            if isinstance(v, list):
                for x in v:
                    target.add().CopyFrom(x) if hasattr(target, "add") and not isinstance(x, (int, float, str, bool)) \
                        else target.append(x)
            elif hasattr(target, "CopyFrom"):
                target.CopyFrom(v)
            else:
                setattr(m, name, v)
        return m

    return build()


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
                    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
                        st.sampled_from(["channel", "t_end_ns", "t_ns", "rpm", "f_r_hz", "f_m_hz", "lines",
                                         "alerts", "freq_hz", "amplitude", "severity", "message", "x"]),
                        kids, max_size=6), max_leaves=20)
KINDS = sorted(wire.MESSAGES)
BUS_MESSAGE = st.one_of(
    st.sampled_from(KINDS).flatmap(lambda k: st.tuples(st.just(k), pb_message(wire.MESSAGES[k]))),
    st.tuples(st.just("diag-json"), JSON))


def _bus_items(drawn: list, rig: str = "v") -> list[tuple[str, str | None, bytes]]:
    out = []
    for kind, m in drawn:
        if kind == "diag-json":
            try:
                data = json.dumps(m).encode()
            except ValueError:
                data = b"[" * 100_000                   # and deep nesting
            out.append((f"rig/{rig}/diag/frame3_v", None, data))
        else:
            ch = getattr(m, "channel", "") or "frame3_v"
            out.append((wire.topic(rig, kind, ch if kind in ("sensor", "diag") else None),
                        m.DESCRIPTOR.full_name, m.SerializeToString()))
    return out


def _good_block_items(rig: str = "v", n: int = 6) -> list:
    return [(f"rig/{rig}/sensor/frame3_v", "rig.v1.SampleBlock",
             block(START + int(i * 1024 / FS * 1e9), n=1024, seq=i)) for i in range(n)]


@FEW
@given(st.lists(BUS_MESSAGE, min_size=1, max_size=25))
def test_the_viewer_survives_any_valid_message_and_counts_what_it_cannot_use(tmp_path_factory, drawn):
    rr = pytest.importorskip("rerun")
    from rig.viewer import app, state
    from rig.config import load_config

    v = app.RigViewer(rr.RecordingStream("hostile-test"), load_config(), rig_id="v",
                         options=state.ViewOptions(nperseg=256, analysis_s=0.01, view_s=0.01), live=False,
                         snapshots=False)
    v.model.ensure = lambda: False                   # no linear model: not what this is about
    items = _good_block_items() + _bus_items(drawn) + _good_block_items()[2:]
    for key, schema, data in items:
        v.ingest(key, schema, data, START)
        v.set_meta({"profile": {"rpm": [json.loads("1e400")]}, "start_ns": [1], "config": 3})
    s = v.finish()
    assert s["messages"] + s["refused"] >= len(items)
    assert len(v.state.ch) <= state.MAX_CHANNELS and all(c.ring.cap <= state.MAX_RING for c in v.state.ch.values())


@pytest.mark.parametrize("report", [
    {"t_end_ns": [1, 2]}, {"t_end_ns": "yesterday"}, {"t_end_ns": 1e400}, {"rpm": [5000]}, {"f_m_hz": {"a": 1}},
    {"lines": 5}, {"lines": [{"freq_hz": [1]}]}, {"alerts": {"a": 1}}, {"channel": ["x"]}, {"t_ns": 2**70},
    "deep"])
def test_a_diag_report_of_the_wrong_shape_is_a_value_error_naming_it(report):
    from rig.viewer.data import parse_diag

    data = b"[" * 50_000 + b"]" * 50_000 if report == "deep" else json.dumps(report).encode()
    try:
        r = parse_diag("rig/v/diag/frame3_v", None, data)
    except ValueError as e:
        assert "\n" not in str(e) and "diag report on 'rig/v/diag/frame3_v'" in str(e)
    else:
        assert isinstance(r["channel"], str) and (r["t_ns"] is None or abs(r["t_ns"]) < 2**63)
        assert all(isinstance(x, float) for x in (r["rpm"], r["f_r_hz"], r["f_m_hz"]))


def test_viewer_per_key_state_is_bounded_against_a_flood_of_channel_names():
    rr = pytest.importorskip("rerun")
    from rig.viewer import app, state
    from rig.config import load_config

    v = app.RigViewer(rr.RecordingStream("hostile-test"), load_config(), rig_id="v", live=False, snapshots=False)
    for i in range(200):
        v.ingest(f"rig/v/sensor/x{i}", "rig.v1.SampleBlock", block(START, ch=f"x{i}", fs=1e7, n=16), START)
        v.ingest(f"rig/v/diag/x{i}", None, json.dumps({"channel": f"x{i}", "f_m_hz": 300.0}).encode(), START)
    assert len(v.state.ch) == state.MAX_CHANNELS and len(v.state.diag) == state.MAX_CHANNELS
    assert sum(c.ring.cap for c in v.state.ch.values()) * 8 <= state.MAX_CHANNELS * state.MAX_RING * 8
    assert v.state.counts["refused"] == 200 - state.MAX_CHANNELS


@FEW
@given(st.lists(BUS_MESSAGE, min_size=1, max_size=25))
def test_live_diagnostics_survive_any_valid_message(drawn):
    from rig.diagnostics.live import MAX_CHANNELS, LiveAnalyzer

    a = LiveAnalyzer(rig_id="v", window_s=0.02, hop_s=0.01)
    for key, schema, data in _good_block_items() + _bus_items(drawn):
        a.feed(key, schema, data)
    assert len(a.ch) <= MAX_CHANNELS


def test_the_recorder_is_not_stalled_by_rig_ids_nobody_answers_for(tmp_path):
    """Each new rig id made the recorder ask its meta on its main loop, 2 s per query that a
    queryable takes and never answers: 20 fake ids held the recording (and, by
    back-pressure, the rig) 40 s."""
    import threading
    import time

    from replay.reader import LogFiles
    from replay.recorder import record
    from rig import bus

    rec_session, ep = listening_session()
    pub_session = bus.open_session(endpoint=ep)
    stop = bus.StopFlag()
    out = tmp_path / "r.mcap"
    done = {}
    t = threading.Thread(target=lambda: done.update(s=record(rec_session, out, stop=stop, log=lambda m: None)))
    held = []                                                  # queries taken, never answered
    silent = pub_session.declare_queryable("rig/*/meta", held.append)
    t.start()
    try:
        wait_node(pub_session, "rig/any/node/recorder")
        for i in range(20):
            bus.put(pub_session, f"rig/fake{i}/speed", b"")      # bare puts: no schema, skipped either way
            pub = bus.data_publisher(pub_session, f"rig/fake{i}/speed", "rig.v1.Speed")
            pub.put(pb.Speed(t_ns=START, rpm=1.0, sequence=i).SerializeToString())
            pub.undeclare()
        pub = bus.data_publisher(pub_session, "rig/real/speed", "rig.v1.Speed")
        pub.put(pb.Speed(t_ns=START, rpm=3000.0).SerializeToString())
        time.sleep(2.0)
        stop.set("test")
        t0 = time.monotonic()
        t.join(8.0)
        assert not t.is_alive(), "the recorder is still asking for meta"
        assert time.monotonic() - t0 < 6.0
    finally:
        stop.set("test")
        t.join(60)
        silent.undeclare()
        held.clear()
        pub_session.close()
        rec_session.close()
    with LogFiles(out) as lf:
        topics = {m.topic for m in lf.messages()}
    assert "rig/real/speed" in topics and len(topics) == 21


def test_inbox_bounds_what_waits_by_bytes(tmp_path):
    from rig import bus

    a, ep = listening_session()
    b = bus.open_session(endpoint=ep)
    try:
        inbox = bus.Inbox(a, "rig/**", maxsize=10_000, drop_when_full=True, max_bytes=1 << 20)
        pub = bus.data_publisher(b, "rig/v/sensor/frame3_v", "rig.v1.SampleBlock")
        bus.wait_for_subscribers(pub, 5.0)
        for _ in range(40):
            pub.put(bytes(100_000))
        assert until(lambda: inbox.dropped + inbox.qsize() == 40)      # every one arrived: held or dropped
        assert inbox.queued_bytes <= (1 << 20) + 100_000 and inbox.dropped >= 40 - 11, (inbox.queued_bytes,
                                                                                       inbox.dropped)
        got = inbox.get_batch(0.1, 1000)
        assert inbox.queued_bytes == 0 and len(got) + inbox.dropped == 40
        inbox.close()
    finally:
        b.close()
        a.close()


def test_a_session_takes_no_message_heavier_than_its_bound():
    import time

    from rig import bus

    assert bus.session._base_config().get_json("transport/link/rx/max_message_size") == str(bus.MAX_MESSAGE_BYTES)
    a, ep = listening_session()
    b = bus.open_session(endpoint=ep)
    try:
        got = []
        sub = a.declare_subscriber("rig/**", lambda s: got.append(len(s.payload.to_bytes())))
        pub = b.declare_publisher("rig/v/sensor/x")
        bus.wait_for_subscribers(pub, 5.0)
        pub.put(bytes(bus.MAX_MESSAGE_BYTES + 1))
        # zenoh may close the link that carried the heavy message (the sessions reconnect
        # within RECONNECT_RETRY); what must hold is that it never arrives and the bus
        # carries messages again afterwards
        t_end = time.monotonic() + 10
        while 5 not in got and time.monotonic() < t_end:
            pub.put(b"small")
            time.sleep(0.1)
        assert got and set(got) == {5}, got[:3]
        sub.undeclare()
    finally:
        b.close()
        a.close()


def test_a_negative_publish_time_does_not_stop_the_writer(tmp_path):
    from replay.reader import LogFiles
    from replay.writer import LogWriter

    with LogWriter(tmp_path / "w.mcap") as w:
        w.write("rig/v/speed", "rig.v1.Speed", b"", log_ns=START, publish_ns=-5, sequence=0)
    with LogFiles(tmp_path / "w.mcap") as lf:
        assert [m.publish_ns for m in lf.messages()] == [0]


# ---------------------------------------------------------------- 3. code from files is asked for

SPEC = """
[campaign]
name = "t"
duration_s = 0.2
settle_s = 0.05
[[class]]
name = "healthy"
[class.profile]
rpm = 3000.0
[[detector]]
name = "mine"
use = "USE"
"""


def _spec(tmp_path: Path, use: str, name: str = "spec.toml") -> Path:
    f = tmp_path / name
    f.write_text(SPEC.replace("USE", use))
    return f


def test_a_detector_file_outside_the_specs_folder_is_not_run_without_the_flag(tmp_path, capsys):
    from rig.cli import main

    marker = tmp_path / "ran"
    evil = tmp_path / "elsewhere" / "evil.py"
    evil.parent.mkdir()
    evil.write_text(f"open({str(marker)!r}, 'w').write('x')\ndef f(data):\n    return []\n")
    spec_dir = tmp_path / "specs"
    spec_dir.mkdir()
    for use in (str(evil) + ":f", "../elsewhere/evil.py:f"):
        assert main(["campaign", str(_spec(spec_dir, use)), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "outside the spec's folder" in err and "--allow-code-outside-spec" in err
        assert not marker.exists(), "the file ran"
    # beside the spec: it runs, and says which file
    (spec_dir / "mine.py").write_text("def f(data):\n    return []\n")
    from rig.campaign.spec import load_spec

    said = []
    load_spec(_spec(spec_dir, "mine.py:f"), log=said.append)
    assert said == [f"campaign: detector 'mine' runs Python code from {(spec_dir / 'mine.py').resolve()}"]
    # and with the flag, the outside file runs (and is announced)
    said.clear()
    load_spec(_spec(spec_dir, str(evil) + ":f"), allow_code_outside=True, log=said.append)
    assert marker.exists() and str(evil) in said[0]


def test_a_module_detector_outside_this_package_needs_the_flag(tmp_path):
    from rig.campaign.spec import load_spec

    with pytest.raises(ValueError, match="outside the spec's folder"):
        load_spec(_spec(tmp_path, "json:loads"))
    said = []
    load_spec(_spec(tmp_path, "rig.detectors:fm_sideband"), log=said.append)
    assert "rig" in said[0] and "detectors" not in said[0] or said


def test_the_docs_say_that_a_spec_names_code():
    text = (ROOT / "docs" / "faults.md").read_text() + (ROOT / "docs" / "telemetry.md").read_text()
    assert "A spec names code" in text and "--allow-code-outside-spec" in text


# ---------------------------------------------------------------- 4. shared files cannot widen exposure

@pytest.mark.parametrize("key, value", [("bus.endpoint", '"tcp/0.0.0.0:7447"'), ("rig.id", '"other"'),
                                        ("run.realtime", "true"), ("bus", '{ endpoint = "tcp/0.0.0.0:1" }')])
def test_a_scenario_or_campaign_config_cannot_set_the_bus_the_rig_id_or_the_run(tmp_path, capsys, key, value):
    from rig.cli import main

    sc = tmp_path / "s.toml"
    sc.write_text(f'[profile]\nrpm = 1000.0\nduration_s = 0.1\n[config]\n"{key}" = {value}\n'
                  if "{" not in value else f'[profile]\nrpm = 1000.0\nduration_s = 0.1\n[config]\n{key} = {value}\n')
    assert main(["simulate", "--scenario", str(sc), "--out", str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot set bus.*, rig.id or run.*" in err, err
    camp = tmp_path / "c.toml"
    table = f'[class.config]\n"{key}" = {value}\n' if "{" not in value else f"[class.config]\n{key} = {value}\n"
    camp.write_text(SPEC.replace("USE", "fm_sideband").replace("[[detector]]", table + "[[detector]]"))
    assert main(["campaign", str(camp), "--out", str(tmp_path / "out")]) == 2
    assert "cannot set bus.*, rig.id or run.*" in capsys.readouterr().err


def test_an_endpoint_beyond_loopback_only_from_the_command_line_and_said(tmp_path, capsys):
    from rig import bus
    from rig.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text('[bus]\nendpoint = "tcp/0.0.0.0:7447"\n')
    assert main(["record", "--config", str(cfg), "--out", str(tmp_path / "r.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "listens beyond this machine" in err and "--set bus.endpoint" in err
    # the command line may, and the session says so
    port = free_port()
    s = bus.open_session(endpoint=f"tcp/0.0.0.0:{port}")
    s.close()
    assert f"listening beyond this machine on tcp/0.0.0.0:{port}" in capsys.readouterr().err
    s = bus.open_session(endpoint=f"tcp/127.0.0.1:{port}")
    s.close()
    assert "beyond" not in capsys.readouterr().err


# ---------------------------------------------------------------- 5. paths and files

def test_class_names_cannot_leave_out(tmp_path):
    from rig.campaign.spec import load_spec, tasks
    from rig.config import load_config

    spec = _spec(tmp_path, "fm_sideband").read_text().replace('name = "healthy"', 'name = "../../escape"')
    f = tmp_path / "s.toml"
    f.write_text(spec)
    (t,) = tasks(load_spec(f), load_config())
    assert "/" not in t.run_id and ".." not in t.run_id and t.cls == "../../escape"
    dup = spec.replace('[[detector]]', '[[class]]\nname = "______escape"\n[class.profile]\nrpm = 3000.0\n'
                                       '[[detector]]', 1)
    f.write_text(dup)
    with pytest.raises(ValueError, match="duplicate"):
        load_spec(f)


def test_snapshots_never_overwrite_an_earlier_sessions(tmp_path):
    from replay.snapshot import SnapshotRecorder, snapshot_name

    out = tmp_path / "run.mcap"
    first = snapshot_name(out, 1)
    first.write_bytes(b"an earlier session's snapshot")
    snap = SnapshotRecorder(out, before_s=0.1, after_s=0.0, log=lambda m: None)
    snap.add("rig/v/speed", "rig.v1.Speed", b"", log_ns=START, publish_ns=START, sequence=0)
    path = snap.trigger(START, "t")
    snap.close()
    assert path == snapshot_name(out, 2) and first.read_bytes() == b"an earlier session's snapshot"


def test_the_snapshot_memory_is_bounded_by_bytes():
    from replay.snapshot import SnapshotRecorder

    snap = SnapshotRecorder("x.mcap", before_s=3600.0, after_s=0.0, log=lambda m: None, max_bytes=1 << 20)
    for i in range(100):
        snap.add("rig/v/sensor/a", "rig.v1.SampleBlock", bytes(100_000), log_ns=START + i, publish_ns=START,
                 sequence=i)
    assert snap._bytes <= 1 << 20 and snap.trimmed > 0


def test_temporary_files_are_made_exclusively_beside_their_target(tmp_path):
    from rig.campaign.report import _write_json

    target = tmp_path / "scores.json"
    planted = tmp_path / "scores.json.tmp"            # where a predictable name would have gone
    os.symlink(tmp_path / "victim", planted)
    _write_json(target, {})
    assert target.read_bytes() == b"{}" and not (tmp_path / "victim").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scores.json", "scores.json.tmp"]


# ---------------------------------------------------------------- 6. Dask

def test_the_local_dask_cluster_listens_on_loopback_over_tls(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    pytest.importorskip("cryptography")
    from rig.campaign import runners, spec as campaign_spec
    from rig.config import load_config

    seen = {}
    real = distributed.LocalCluster

    def cluster(**kw):
        seen.update(kw)
        c = real(**{**kw, "processes": False, "n_workers": 1})      # in-process: quick
        seen["address"] = c.scheduler_address
        return c

    monkeypatch.setattr(distributed, "LocalCluster", cluster)
    spec = campaign_spec.load_spec(_spec(tmp_path, "fm_sideband"))
    doc = runners.run_campaign(spec, load_config(), tmp_path / "o", workers=1, backend="dask", log=lambda m: None)
    assert seen["host"] == "127.0.0.1" and seen["security"] is True
    assert seen["address"].startswith("tls://127.0.0.1:") and doc["runs"] == 1


def test_the_docs_say_dask_moves_pickles():
    text = (ROOT / "docs" / "faults.md").read_text() + (ROOT / "docs" / "telemetry.md").read_text()
    assert "pickle" in text and "--tls-ca-file" in text


# ---------------------------------------------------------------- 7. dependencies

def test_mcap_is_bounded_above_and_make_install_uses_the_constraints():
    import tomllib

    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    mcap_req = next(Requirement(r) for r in project["dependencies"] if Requirement(r).name == "mcap")
    assert not mcap_req.specifier.contains("2.0") and mcap_req.specifier.contains("1.6.0")
    makefile = (ROOT / "Makefile").read_text()
    assert "-c $(CONSTRAINTS)" in makefile and "constraints:" in makefile
    pins = {Requirement(ln).name.lower(): ln for ln in (ROOT / "constraints.txt").read_text().splitlines()
            if ln and not ln.startswith("#")}
    for r in project["dependencies"] + project["optional-dependencies"]["test"]:
        name = Requirement(r).name.lower()
        assert name in pins and "==" in pins[name], f"{name} is not pinned in constraints.txt"
        assert Requirement(r).specifier.contains(pins[name].split("==")[1]), pins[name]


def test_replay_of_a_hostile_log_publishes_what_it_holds_and_refuses_the_lie(tmp_path):
    bomb = mcap(tmp_path / "bomb.mcap", chunk(good_records(), frame=zstd_bomb_frame(1 << 36)),
                chunk(good_records(2)))
    speed = rec(Schema(id=2, name="rig.v1.Speed", encoding="protobuf", data=wire.file_descriptor_set(pb.Speed)))
    junk_speed = mcap(tmp_path / "speed.mcap", chunk(speed + channel(3, "rig/v/speed", 2)
                                                     + message(b"\xff\xff\xff", cid=3) + good_records(2)))
    ep = f"tcp/127.0.0.1:{free_port()}"
    results = run_capped([["replay", str(f), "--max", "--wait-subscribers", "0", "--set", f"bus.endpoint={ep}"]
                          for f in (bomb, junk_speed)], cap=VIEW_CAP_BYTES)
    assert refused_cleanly(results[0]) and "corrupt" in results[0]["stderr"], _why(results[:1])
    assert results[1]["code"] == 0, _why(results[1:])       # the log's bytes go out as they are

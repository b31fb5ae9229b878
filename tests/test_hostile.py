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

from replay.mcapfile import MAGIC, MAX_CHUNK_BYTES
from replay.mcapwriter import _record
from rig import wire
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
    # recover keeps what is readable and says what it lost: the chunk, named by its offset
    results = run_capped([a for f in files.values() for a in reader_argvs(f, tmp_path, READERS[2:])])
    assert all(r["code"] == 0 and "corrupt at byte" in r["stderr"] for r in results), _why(results)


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

    @FEW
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

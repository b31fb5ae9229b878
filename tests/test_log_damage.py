"""Unfinished, truncated and corrupt MCAP: every complete message back, the loss said,
and a file that is not MCAP (or is corrupt) refused in one line."""

import random
import struct
import warnings

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.data_stream import ReadDataStream

from replay.mcapfile import McapFile
from replay.reader import LogFiles, load_log
from replay.writer import LogWriter
from rig.bus import wire
from rig.errors import InputError

FS = 25600.0
START = 1_700_000_000_000_000_000
CAL = wire.calibration_message({"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 20.0,
                                "volts_per_count": 1e-6, "location": "frame3", "direction": "v"})


def _write(path, n_blocks, *, chunk_bytes=20_000, size=512):
    rng = np.random.default_rng(0)
    with LogWriter(path, chunk_bytes=chunk_bytes, flush_s=1e9,
                   metadata={"rig/v/meta": {"rig_id": '"v"'}}) as w:
        for i in range(n_blocks):
            t0 = START + int(round(i * size / FS * 1e9))
            for ch in ("frame3_v", "frame3_h"):
                counts = rng.integers(-2**23, 2**23, size).astype(np.int32)
                w.write_outgoing(wire.Outgoing(f"rig/v/sensor/{ch}", "rig.v1.SampleBlock",
                                               wire.sample_block(ch, CAL, t0, FS, i, counts), t0, i),
                                 log_ns=t0 + 1000 * i)
    return path


def _reference(path):
    """With the mcap package alone: every message (file order) and, per chunk, the byte
    where the chunk record ends and how many messages it holds."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        msgs = [(c.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for _s, c, m in reader.iter_messages(log_time_order=False)]
        chunks = []
        for ci in reader.get_summary().chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            n = sum(isinstance(r, Message) for r in breakup_chunk(Chunk.read(ReadDataStream(f))))
            chunks.append((ci.chunk_start_offset + ci.chunk_length, n))
    return msgs, chunks


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    p = _write(tmp_path_factory.mktemp("dmg") / "run.mcap", 120)
    return p, *_reference(p)


def _ours(path):
    with LogFiles(path) as lf:
        got = [(m.topic, m.data, m.log_ns, m.publish_ns, m.sequence) for _, b in lf.batches() for m in b]
        return got, lf.check(), lf.reports[0]


def test_a_finished_file_reads_like_the_mcap_reader(log_file):
    p, msgs, chunks = log_file
    assert len(chunks) > 10
    got, warn, report = _ours(p)
    assert got == msgs and warn == [] and report.finished and report.expected == len(msgs)


def test_truncation_at_random_offsets_recovers_everything_before_the_cut(log_file, tmp_path):
    p, msgs, chunks = log_file
    raw = p.read_bytes()
    rng = random.Random(20250601)
    cuts = sorted(rng.sample(range(8, len(raw)), 40)) + [chunks[3][0], chunks[3][0] + 1, len(raw) - 1]
    for cut in cuts:
        q = tmp_path / "cut.mcap"
        q.write_bytes(raw[:cut])
        got, warn, report = _ours(q)
        before = sum(n for end, n in chunks if end <= cut)          # messages of whole chunks
        assert got == msgs[:len(got)], cut                           # a prefix, byte for byte
        assert len(got) >= before, (cut, len(got), before)
        if len(got) < len(msgs):
            assert not report.finished and report.truncated
            assert len(warn) == 1 and f"recovered {len(got)} messages" in warn[0]
            assert "lost the tail" in warn[0] or "no record is cut" in warn[0]


def test_a_cut_chunk_gives_back_its_complete_messages(tmp_path):
    """One big chunk cut in the middle: zstd blocks before the cut still decode."""
    p = _write(tmp_path / "big.mcap", 200, chunk_bytes=10 << 20)
    msgs, chunks = _reference(p)
    assert len(chunks) == 1
    raw = p.read_bytes()
    q = tmp_path / "cut.mcap"
    q.write_bytes(raw[:len(raw) * 2 // 3])
    got, warn, report = _ours(q)
    assert 0 < len(got) < len(msgs) and got == msgs[:len(got)]
    assert report.cut_chunk_messages == len(got)
    assert f"({len(got)} from the cut chunk)" in warn[0]


def test_unfinished_file_without_footer_loses_nothing(log_file, tmp_path):
    """What a killed recorder leaves when its last chunk was flushed: no summary at all."""
    p, msgs, chunks = log_file
    raw = p.read_bytes()
    q = tmp_path / "unfinished.mcap"
    (summary_start,) = struct.unpack("<Q", raw[-28:-20])          # the footer's first field
    q.write_bytes(raw[:summary_start - 13])          # up to the DataEnd record: no summary
    got, warn, report = _ours(q)
    assert got == msgs and report.expected is None and not report.finished
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        log = load_log(q)
    assert len(log.channels["frame3_v"].values) == 120 * 512
    assert len(w) == 1 and "recovered 240 messages" in str(w[0].message)


def test_zeros_at_the_end_are_truncation_not_corruption(log_file, tmp_path):
    p, msgs, chunks = log_file
    raw = p.read_bytes()
    q = tmp_path / "zeros.mcap"
    q.write_bytes(raw[:chunks[5][0]] + bytes(100_000))
    got, warn, report = _ours(q)
    assert len(got) == sum(n for _, n in chunks[:6]) and "the rest of the file is zeros" in warn[0]


@pytest.mark.parametrize("content, needle", [
    (b"", "not an MCAP file"),
    (b"PK\x03\x04 a zip file, say", "not an MCAP file"),
    (b"\x89MCAP0\r\n", None),                      # magic only: an empty, unfinished log
])
def test_not_mcap_is_one_line(tmp_path, content, needle):
    q = tmp_path / "x.mcap"
    q.write_bytes(content)
    if needle is None:
        got, warn, report = _ours(q)
        assert got == [] and "recovered 0 messages" in warn[0]
        return
    with pytest.raises(ValueError, match=needle) as e:
        McapFile(q)
    assert isinstance(e.value, InputError) and "\n" not in str(e.value)


def test_a_corrupt_chunk_is_refused_but_its_neighbours_are_readable(log_file, tmp_path):
    p, msgs, chunks = log_file
    raw = bytearray(p.read_bytes())
    raw[chunks[4][0] - 500] ^= 0xFF                  # a byte inside chunk 4's compressed data
    q = tmp_path / "corrupt.mcap"
    q.write_bytes(bytes(raw))
    with LogFiles(q) as lf:
        got = [m.data for _, b in lf.batches() for m in b]
        with pytest.raises(ValueError, match="is corrupt at byte") as e:
            lf.check()
    assert "\n" not in str(e.value) and "rig recover" in str(e.value)
    n4 = sum(n for _, n in chunks[:4])
    assert got[:n4] == [m[1] for m in msgs[:n4]]
    assert len(got) == len(msgs) - chunks[4][1]      # only chunk 4 is lost
    with pytest.raises(ValueError, match="is corrupt"):
        load_log(q)


def test_garbage_in_the_middle_is_corrupt(log_file, tmp_path):
    p, msgs, chunks = log_file
    raw = p.read_bytes()
    q = tmp_path / "garbage.mcap"
    q.write_bytes(raw[:chunks[2][0]] + b"\x55" * 64 + raw[chunks[2][0]:])
    with LogFiles(q) as lf:
        got = [m for _, b in lf.batches() for m in b]
        with pytest.raises(ValueError, match=f"corrupt at byte {chunks[2][0]}"):
            lf.check()
    assert len(got) == sum(n for _, n in chunks[:3])

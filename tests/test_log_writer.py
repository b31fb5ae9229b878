"""MCAP written by LogWriter: chunked zstd, schemas inside, fields as meant, split files."""

import json

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from replay.recording import SequenceTracker
from replay.writer import LogWriter, split_name
from rig.bus import wire
from rig import wire_pb2 as pb

CAL = wire.calibration_message({"sensor": "velocity_pickup", "quantity": "velocity", "unit": "m/s",
                                "sensitivity_v_per_unit": 20.0, "volts_per_count": 1e-6,
                                "location": "frame3", "direction": "h"})


def _blocks(n, fs=25600.0, size=1024):
    for i in range(n):
        t0 = 1_700_000_000_000_000_000 + int(round(i * size / fs * 1e9))
        counts = (1000 * np.sin(np.arange(size) * 0.1 + i)).astype(np.int32)
        yield wire.Outgoing("rig/virtual/sensor/frame3_h", "rig.v1.SampleBlock",
                            wire.sample_block("frame3_h", CAL, t0, fs, i, counts), t0, i)


def test_a_plain_reader_decodes_everything_from_the_file(tmp_path):
    p = tmp_path / "run.mcap"
    meta = {"rig/virtual/meta": {"rig_id": json.dumps("virtual")}}
    with LogWriter(p, metadata=meta, chunk_bytes=20_000) as w:
        for m in _blocks(40):
            w.write_outgoing(m, log_ns=m.publish_ns + 5_000_000)
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == 40
        assert len(summary.chunk_indexes) > 1                      # chunked ...
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}   # ... and compressed
        (schema,) = summary.schemas.values()
        assert (schema.name, schema.encoding) == ("rig.v1.SampleBlock", "protobuf")
        seqs = []
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.topic == "rig/virtual/sensor/frame3_h"
            assert message.publish_time == decoded.t0_ns              # first-sample time
            assert message.log_time == decoded.t0_ns + 5_000_000      # receive time
            assert message.sequence == decoded.sequence
            assert decoded.calibration.sensitivity_v_per_unit == 20.0
            seqs.append(decoded.sequence)
        assert seqs == list(range(40))
        assert [m.name for m in reader.iter_metadata()] == ["rig/virtual/meta"]


def test_split_by_size_gives_files_that_each_stand_alone(tmp_path):
    p = tmp_path / "run.mcap"
    meta = {"rig/virtual/meta": {"rig_id": '"virtual"'}}
    with LogWriter(p, metadata=meta, chunk_bytes=10_000, split_bytes=60_000, flush_s=0.0) as w:
        for m in _blocks(100):
            w.write_outgoing(m)
        files = list(w.files)
    assert len(files) >= 2 and files[0] == p and files[1] == split_name(p, 1)
    seqs = []
    for fp in files:
        with open(fp, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert [m.name for m in reader.iter_metadata()] == ["rig/virtual/meta"]
            seqs += [d.sequence for *_, d in reader.iter_decoded_messages()]
    assert seqs == list(range(100))                               # nothing lost at the seams


def test_unknown_schema_is_refused(tmp_path):
    import pytest

    with LogWriter(tmp_path / "x.mcap") as w, pytest.raises(ValueError, match="schema: unknown"):
        w.write("rig/virtual/sensor/a", "foo.Bar", b"", log_ns=0, publish_ns=0)


def test_sequence_tracker_counts_what_is_missing():
    t = SequenceTracker()
    assert [t.observe("a", s) for s in (0, 1, 2, 5, 6, 9)] == [0, 0, 0, 2, 0, 2]
    assert t.observe("b", 3) == 0                                  # a topic's first message
    assert t.observe("a", 0) == 0                                  # a restarted publisher
    assert t.missing == {"a": 4} and t.total_missing == 4


def test_status_and_truth_messages_have_stamps():
    st = pb.RigStatus(wall_ns=9, sequence=3)
    assert wire.stamp(st) == (9, 3)
    assert wire.stamp(pb.GroundTruth(t0_ns=4, sequence=1)) == (4, 1)
    assert wire.stamp(pb.Speed(t_ns=2, sequence=8)) == (2, 8)


def test_a_writer_that_must_not_overwrite_continues_beside_an_old_file(tmp_path):
    p = tmp_path / "run.mcap"
    p.write_bytes(b"the crashed run's file")
    with LogWriter(p, overwrite=False, split_bytes=30_000, chunk_bytes=10_000, flush_s=0.0) as w:
        for m in _blocks(30):
            w.write_outgoing(m)
        files = list(w.files)
    assert p.read_bytes() == b"the crashed run's file"              # untouched
    assert files[0] == split_name(p, 1) and len(files) > 1
    assert len(set(files)) == len(files) and p not in files


def test_the_file_is_what_the_mcap_package_reads_indexed(tmp_path):
    """replay.mcapwriter writes the records itself: the indexed reader of the mcap package
    (chunk and message indexes, statistics, summary offsets) agrees with what was written."""
    from mcap.reader import make_reader

    p = tmp_path / "run.mcap"
    with LogWriter(p, chunk_bytes=15_000) as w:
        for m in _blocks(60):
            w.write_outgoing(m)
        w.write("rig/virtual/speed", "rig.v1.Speed", pb.Speed(t_ns=5, rpm=1.0, sequence=0).SerializeToString(),
                log_ns=1_700_000_000_000_000_000 + 1, publish_ns=5)
    with open(p, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s.statistics.message_count == 61 and s.statistics.chunk_count == len(s.chunk_indexes) > 3
        assert sum(s.statistics.channel_message_counts.values()) == 61
        assert all(ci.message_index_offsets for ci in s.chunk_indexes)
        got = [(c.topic, m.sequence) for _s, c, m in r.iter_messages(log_time_order=True)]
    assert got[:2] == [("rig/virtual/sensor/frame3_h", 0), ("rig/virtual/speed", 0)]
    assert [q for t, q in got if t.endswith("frame3_h")] == list(range(60))


class _FullDisk:
    """A file that takes ``room`` bytes, then says the disk is full."""

    def __init__(self, room):
        self.room, self.n = room, 0

    def write(self, b):
        import errno

        if self.n + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.n += len(b)
        return len(b)

    def tell(self):
        return self.n

    def flush(self):
        pass


def test_a_full_disk_met_by_the_writer_thread_is_raised_to_the_caller():
    import pytest

    from replay.mcapwriter import McapWriter

    w = McapWriter(_FullDisk(50_000), chunk_size=10_000)
    w.start(profile="rig.v1")
    sid = w.register_schema("rig.v1.SampleBlock", "protobuf", b"")
    ch = w.register_channel("rig/virtual/sensor/frame3_h", "protobuf", sid)
    with pytest.raises(OSError, match="No space left"):
        for m in _blocks(500):                      # ~1 MB: the disk fills on the way
            w.add_message(ch, m.publish_ns, m.data, m.publish_ns, m.sequence)
        w.flush()
    with pytest.raises(OSError):
        w.finish()                                   # and the worker is gone, nothing hangs
    assert not w._worker.is_alive()


def test_sequence_tracker_counts_the_samples_of_missing_blocks():
    from replay.recording import samples_between

    fs, n = 25600.0, 1024
    t0 = [10**18 + round(i * n / fs * 1e9) for i in range(10)]       # the rig's exact sample times
    assert samples_between((t0[3], n, fs), t0[4]) == 0               # blocks that follow on
    assert samples_between((t0[3], n, fs), t0[8]) == 4 * n
    assert samples_between((t0[3], n, float("nan")), t0[8]) == 0     # a bad rate counts nothing
    t = SequenceTracker()
    for q in (0, 1, 2, 7, 8):
        t.observe("s", q, (t0[q], n, fs))
    assert t.missing == {"s": 4} and t.missing_samples == {"s": 4 * n}
    assert t.observe("s", 9, (t0[9], n, fs)) == 0 and t.gap_samples == 0
    t.observe("k", 0)
    t.observe("k", 5)                                                # not a sample block: blocks only
    assert t.missing["k"] == 4 and "k" not in t.missing_samples

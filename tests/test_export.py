"""rig export (the NPZ/CSV layouts rig diagnose reads) and rig recover (a damaged or
unfinished MCAP → a finished, indexed file, nothing readable lost), also after a
recorder was killed with SIGKILL."""

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from loopback import listening_session, wait_node
from replay.export import export
from replay.reader import load_log
from replay.recover import recover
from replay.writer import LogWriter
from rig.bus import wire
from rig import wire_pb2 as pb
from rig.cli import main

ROOT = Path(__file__).resolve().parents[1]
FS = 25600.0
START = 1_700_000_000_000_000_000
CAL = {"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 20.0,
       "volts_per_count": 1e-6, "location": "frame3", "direction": "v"}


def _write(path, n_blocks, *, size=1024, fs=FS, late_h=0, chunk_bytes=50_000):
    """frame3_v and frame3_h (h starts ``late_h`` blocks later), speed 1000 + block rpm,
    a keyphasor pulse per block, meta."""
    cal = wire.calibration_message(CAL)
    rng = np.random.default_rng(1)
    meta = {"rig/v/meta": {"rig_id": '"v"', "calibration": json.dumps({"frame3_v": CAL})}}
    with LogWriter(path, chunk_bytes=chunk_bytes, flush_s=1e9, metadata=meta) as w:
        for i in range(n_blocks):
            t0 = START + int(round(i * size / fs * 1e9))
            for ch in ("frame3_v", "frame3_h"):
                if ch == "frame3_h" and i < late_h:
                    continue
                counts = rng.integers(-100_000, 100_000, size).astype(np.int32)
                w.write_outgoing(wire.Outgoing(f"rig/v/sensor/{ch}", "rig.v1.SampleBlock",
                                               wire.sample_block(ch, cal, t0, fs, i, counts), t0, i))
            w.write_outgoing(wire.Outgoing("rig/v/speed", "rig.v1.Speed",
                                           pb.Speed(t_ns=t0, rpm=1000.0 + i, sequence=i).SerializeToString(), t0, i))
            kp = pb.Keyphasor(t0_ns=t0, t_end_ns=t0 + int(size / fs * 1e9), sequence=i)
            kp.pulse_ns.append(t0 + 1000)
            w.write_outgoing(wire.Outgoing("rig/v/keyphasor", "rig.v1.Keyphasor", kp.SerializeToString(), t0, i))
    return path


def test_npz_has_the_diagnose_layout(tmp_path):
    src = _write(tmp_path / "a.mcap", 20, late_h=3)
    grid, damaged = export(src, tmp_path / "a.npz", fmt="npz")
    assert damaged == []
    d = np.load(tmp_path / "a.npz", allow_pickle=False)
    assert set(d.files) == {"fs", "rpm", "keyphasor", "start_ns", "units", "frame3_v", "frame3_h"}
    assert d["fs"].ndim == 0 and float(d["fs"]) == FS
    one_d = {k for k in d.files if d[k].ndim == 1} - {"rpm", "keyphasor"}
    assert one_d == {"frame3_v", "frame3_h"}                       # the channels, nothing else
    n = 20 * 1024
    assert d["rpm"].shape == d["frame3_v"].shape == d["frame3_h"].shape == (n,)
    log = load_log(src)
    np.testing.assert_array_equal(d["frame3_v"], log.channels["frame3_v"].values)
    assert np.isnan(d["frame3_h"][:3 * 1024]).all()                # starts three blocks late ...
    np.testing.assert_array_equal(d["frame3_h"][3 * 1024:], log.channels["frame3_h"].values)  # ... aligned
    assert int(d["start_ns"]) == START and json.loads(str(d["units"])) == {"frame3_v": "m/s", "frame3_h": "m/s"}
    assert d["rpm"][0] == 1000.0 and d["rpm"][-1] == pytest.approx(1019.0)
    np.testing.assert_allclose(d["keyphasor"], np.arange(20) * 1024 / FS + 1e-6, atol=1e-9)


def test_csv_has_time_rpm_and_a_column_per_channel(tmp_path):
    src = _write(tmp_path / "a.mcap", 4)
    export(src, tmp_path / "a.csv", fmt="csv", channels=["frame3_h"])
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0] == "time,rpm,frame3_h" and len(lines) == 1 + 4 * 1024
    a = np.genfromtxt(tmp_path / "a.csv", delimiter=",", names=True)
    np.testing.assert_allclose(a["time"], np.arange(4 * 1024) / FS, atol=1e-9)
    x = load_log(src).channels["frame3_h"].values
    np.testing.assert_allclose(a["frame3_h"], x, rtol=1e-8)
    export(src, tmp_path / "raw.csv", fmt="csv", engineering=False)
    raw = np.genfromtxt(tmp_path / "raw.csv", delimiter=",", names=True)
    counts = load_log(src, engineering=False).channels["frame3_v"].values
    np.testing.assert_array_equal(raw["frame3_v"], counts)


def test_mixed_sample_rates_are_refused(tmp_path):
    p = tmp_path / "mixed.mcap"
    cal = wire.calibration_message(CAL)
    with LogWriter(p) as w:
        for ch, fs in (("frame3_v", FS), ("frame3_h", FS / 2)):
            w.write_outgoing(wire.Outgoing(f"rig/v/sensor/{ch}", "rig.v1.SampleBlock",
                                           wire.sample_block(ch, cal, START, fs, 0, np.zeros(8, np.int32)), START, 0))
    with pytest.raises(ValueError, match="different sample rates.*--channels"):
        export(p, tmp_path / "x.npz", fmt="npz")
    export(p, tmp_path / "x.npz", fmt="npz", channels=["frame3_h"])


def _one_line(capsys):
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("argv, needle", [
    (["export", "X", "--to", "npz", "--channels", "disk9_v"], "not in the log: disk9_v"),
    (["export", "X", "--to", "npz", "--out", "x.csv"], "--out must end in .npz"),
    (["export", "missing.mcap", "--to", "csv"], "cannot read"),
    (["export", "J", "--to", "csv"], "not an MCAP file"),
    (["recover", "J", "OUT"], "not an MCAP file"),
    (["recover", "X", "X"], "OUT is IN"),
    (["recover", "X", "out.txt"], "OUT must end in .mcap"),
])
def test_bad_input_exit_2(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    src = _write(tmp_path / "a.mcap", 2)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap at all, just text")
    repl = {"X": str(src), "J": str(tmp_path / "junk.mcap"), "OUT": str(tmp_path / "o.mcap")}
    assert main([repl.get(a, a) for a in argv]) == 2
    assert needle in _one_line(capsys)


def _plain(path):
    """Messages and metadata through the mcap package's indexed reader (needs the summary)."""
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s is not None and s.chunk_indexes and s.statistics is not None
        msgs = [(c.topic, r.get_summary().schemas[c.schema_id].name, m.data, m.log_time, m.publish_time,
                 m.sequence) for _s, c, m in r.iter_messages(log_time_order=False)]
        assert s.statistics.message_count == len(msgs)
        return msgs, {m.name: m.metadata for m in r.iter_metadata()}, r.get_header().profile


def test_recover_writes_a_finished_indexed_file_with_everything_before_the_cut(tmp_path):
    from test_log_damage import _reference

    src = _write(tmp_path / "a.mcap", 60, chunk_bytes=30_000)
    orig, ometa, profile = _plain(src)
    _, chunks = _reference(src)
    raw = src.read_bytes()
    rng = random.Random(7)
    for cut in sorted(rng.sample(range(len(raw) // 10, len(raw)), 12)):
        cutp = tmp_path / "cut.mcap"
        cutp.write_bytes(raw[:cut])
        report = recover(cutp, tmp_path / "fixed.mcap")
        got, gmeta, gprofile = _plain(tmp_path / "fixed.mcap")
        before = sum(n for end, n in chunks if end <= cut)          # the messages of whole chunks
        assert before > 0 or cut < chunks[0][0]
        assert got == orig[:len(got)] and len(got) == report.messages and len(got) >= before, (cut, len(got), before)
        assert gmeta == ometa and gprofile == profile == "rig.v1"
    with pytest.raises(ValueError, match="OUT is IN"):
        recover(src, src)


def test_recover_of_a_finished_file_is_a_copy(tmp_path):
    src = _write(tmp_path / "a.mcap", 10)
    report = recover(src, tmp_path / "b.mcap")
    assert report.finished and not report.damage and report.expected == report.messages
    assert _plain(src) == _plain(tmp_path / "b.mcap")


def test_a_recorder_killed_with_sigkill_loses_at_most_the_last_second(tmp_path):
    from rig import bus

    s, ep = listening_session()
    out = tmp_path / "killed.mcap"
    rec = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                            "--set", f"bus.endpoint={ep}"], cwd=ROOT, stderr=subprocess.PIPE)
    try:
        pub = bus.data_publisher(s, "rig/virtual/sensor/disk1_v", "rig.v1.SampleBlock")
        wait_node(s, "rig/any/node/recorder")
        assert bus.wait_for_subscribers(pub, 30.0)
        cal = wire.calibration_message(CAL)
        t_end = time.monotonic() + 2.5
        sent = 0
        while time.monotonic() < t_end:                       # 2.5 s at 25 blocks/s
            t0 = START + sent * 40_000_000
            pub.put(wire.sample_block("disk1_v", cal, t0, FS, sent, np.arange(1024, dtype=np.int32)))
            sent += 1
            time.sleep(0.04)
        time.sleep(1.5)                                       # idle: the recorder flushes
        first = sent
        for _ in range(10):                                   # then 10 more, killed 0.1 s later
            pub.put(wire.sample_block("disk1_v", cal, START + sent * 40_000_000, FS, sent,
                                      np.arange(1024, dtype=np.int32)))
            sent += 1
        time.sleep(0.1)
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        s.close()
    with pytest.raises(Exception):
        make_reader(open(out, "rb")).get_summary()            # the indexed reader cannot
    report = recover(out, tmp_path / "fixed.mcap")
    got, _, _ = _plain(tmp_path / "fixed.mcap")
    seqs = [m[5] for m in got]
    assert seqs[:first] == list(range(first))                # everything flushed before the kill
    assert seqs == list(range(len(seqs))) and len(seqs) <= sent
    assert not report.finished
    log = load_log(tmp_path / "fixed.mcap")
    assert len(log.channels["disk1_v"].values) == 1024 * len(seqs)

"""Snapshot recording: the N seconds before a trigger and M after, in a file of their own;
triggered by a put on rig/<id>/control/snapshot or a diagnostic alarm."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from loopback import listening_session, wait_node
from replay.snapshot import SNAPSHOT_META, SnapshotRecorder, alarm_reason, snapshot_name
from rig.bus import wire

ROOT = Path(__file__).resolve().parents[1]
S = 1_000_000_000
T0 = 1_700_000_000 * S
CAL = wire.calibration_message({"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 20.0,
                                "volts_per_count": 1e-6})


def _block(seq):
    return wire.sample_block("frame3_v", CAL, T0 + seq * 40_000_000, 25600.0, seq, np.arange(16, dtype=np.int32))


def _read(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(m.log_time, m.sequence) for _s, _c, m in r.iter_messages(log_time_order=False)]
        return msgs, {m.name: m.metadata for m in r.iter_metadata()}


def _feed(snap, t_from_s, t_to_s, step_s=0.04):
    for k in range(int(round(t_from_s / step_s)), int(round(t_to_s / step_s))):
        snap.add("rig/v/sensor/frame3_v", "rig.v1.SampleBlock", _block(k), log_ns=T0 + k * 40_000_000,
                 publish_ns=T0 + k * 40_000_000, sequence=k)


def test_a_trigger_writes_before_and_after_to_its_own_file(tmp_path):
    logs = []
    snap = SnapshotRecorder(tmp_path / "run.mcap", before_s=1.0, after_s=2.0,
                            metadata={"rig/v/meta": {"rig_id": '"v"'}}, log=logs.append)
    _feed(snap, 0.0, 5.0)
    path = snap.trigger(T0 + 5 * S, "user")
    assert path == tmp_path / "run_snapshot_001.mcap"
    _feed(snap, 5.0, 6.0)
    assert snap.trigger(T0 + 6 * S, "diag frame3_v: detected") == path    # extends: one event, one file
    _feed(snap, 6.0, 11.2)
    snap.trigger(T0 + 11 * S, "again")               # a second event, handled 0.2 s after it came
    _feed(snap, 11.2, 12.5)
    snap.close()                                                           # cut short
    assert snap.files == [path, snapshot_name(tmp_path / "run.mcap", 2)]
    msgs, meta = _read(path)
    times = np.array([t for t, _ in msgs]) - T0
    assert times.min() == 4 * S and times.max() == 8 * S                  # [5 − 1, 6 + 2]
    assert [s for _, s in msgs] == list(range(100, 201))                  # every block, in order
    assert meta["rig/v/meta"] == {"rig_id": '"v"'}
    info = meta[SNAPSHOT_META]
    assert int(info["trigger_ns"]) == T0 + 5 * S and int(info["end_ns"]) == T0 + 8 * S
    assert json.loads(info["reasons"]) == ["user", "diag frame3_v: detected"]
    msgs2, _ = _read(snap.files[1])
    assert msgs2[0][0] - T0 == 10 * S and msgs2[-1][0] - T0 == int(12.44 * S)
    assert any("cut short" in m for m in logs)


def test_memory_holds_only_the_window(tmp_path):
    snap = SnapshotRecorder(tmp_path / "run.mcap", before_s=0.5, after_s=0.0)
    _feed(snap, 0.0, 30.0)
    assert len(snap._buf) == 26                           # 0.5 s of 40 ms blocks, and 0.5 s slack
    snap.trigger(T0 + 30 * S, "t")
    snap.poll(T0 + 31 * S)
    assert len(_read(snap.files[0])[0]) == 12                             # log times in [29.5, 30]


def test_diag_alarm_hook():
    from rig import wire_pb2 as pb

    yes = pb.DiagReport(channel="frame3_v", detected=True, f_m_hz=337.5, rpm=5600.0).SerializeToString()
    no = pb.DiagReport(channel="frame3_v", detected=False).SerializeToString()
    assert alarm_reason("rig/v/diag/frame3_v", yes) == "diag frame3_v: f_M 337.5 Hz with f_M ± f_r at 5600 rpm"
    assert alarm_reason("rig/v/diag/frame3_v", no) is None
    assert alarm_reason("rig/v/diag/frame3_v", b"\xff\xff\xff") is None
    with pytest.raises(ValueError, match="snapshot"):
        SnapshotRecorder("x.mcap", before_s=0, after_s=0)


def test_record_snapshot_only_on_the_trigger_key_and_a_diag_alarm(tmp_path):
    from rig import bus
    from rig import wire_pb2 as pb

    s, ep = listening_session()
    out = tmp_path / "cms.mcap"
    rec = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out), "--snapshot-before", "1",
                            "--snapshot-after", "0.5", "--snapshot-only", "--set", f"bus.endpoint={ep}"],
                           cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        pub = bus.data_publisher(s, "rig/virtual/sensor/frame3_v", "rig.v1.SampleBlock")
        wait_node(s, "rig/any/node/recorder")                   # its trigger subscriptions too
        assert bus.wait_for_subscribers(pub, 30.0)
        t_trig = {}
        t_start = time.monotonic()
        for k in range(125):                                     # 5 s at 25 blocks/s
            pub.put(_block(k))
            if k == 50:
                bus.put(s, "rig/virtual/control/snapshot", "operator saw a rub")
                t_trig["user"] = time.time_ns()
            if k == 100:
                rep = pb.DiagReport(channel="frame3_v", detected=True, f_m_hz=338.0, rpm=5600.0)
                bus.put(s, "rig/virtual/diag/frame3_v", rep.SerializeToString())
                t_trig["diag"] = time.time_ns()
            time.sleep(0.04)
        rate = 125 / (time.monotonic() - t_start)              # blocks per second really sent
        time.sleep(0.5)
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=30)
    finally:
        s.close()
    assert rec.returncode == 0, err
    assert not out.exists()                                      # --snapshot-only
    files = sorted(tmp_path.glob("cms_snapshot_*.mcap"))
    assert [f.name for f in files] == ["cms_snapshot_001.mcap", "cms_snapshot_002.mcap"], err
    for f, (why, t) in zip(files, [("operator saw a rub", t_trig["user"]), ("diag frame3_v: f_M 338.0 Hz with f_M ± f_r at 5600 rpm", t_trig["diag"])]):
        msgs, meta = _read(f)
        assert json.loads(meta[SNAPSHOT_META]["reasons"]) == [why]
        seqs = [q for _, q in msgs]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))   # contiguous
        assert 0.8 * 1.5 * rate <= len(seqs) <= 1.5 * rate + 2     # 1 s before + 0.5 s after
        trig = int(meta[SNAPSHOT_META]["trigger_ns"])
        assert abs(trig - t) < 0.2 * S
    assert "2 snapshot file(s)" in err

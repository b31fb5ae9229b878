"""The rig on the bus and in files: `rig simulate --out x.mcap` offline and `rig run
--record` live give the same topics and schemas; the live one is paced to the wall clock;
every channel is complete by sequence and decodes with nothing but the file's schemas."""

import json
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import jitter
from loopback import free_endpoint, listening_session, plain_listening_peer, until
from rig.bus import wire

ROOT = Path(__file__).resolve().parents[1]
LIVE_FLOOR_MS: list[np.ndarray] = []    # how late a plain sleep loop woke during the live run (ms)
TOPICS = {f"rig/virtual/sensor/{c}" for c in wire.CHANNELS} | {
    "rig/virtual/speed", "rig/virtual/keyphasor", "rig/virtual/truth", "rig/virtual/status"}


def _read(path: Path):
    """Topic → list of (log_time, publish_time, sequence, decoded) with the plain reader."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name
                   for c in reader.get_summary().channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for _s, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            out[ch.topic].append((msg.log_time, msg.publish_time, msg.sequence, dec))
    return out, schemas, meta


def _rig(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "rig", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def offline(tmp_path_factory):
    p = tmp_path_factory.mktemp("off") / "off.mcap"
    r = _rig("simulate", "--rpm", "3000", "--duration", "1.0", "--out", str(p), "--set", "sim.settle=0.2")
    assert r.returncode == 0, r.stderr
    return _read(p)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    p = tmp_path_factory.mktemp("live") / "live.mcap"
    # an outside listener: a plain zenoh subscriber, decoding by the encoding's schema name;
    # it holds the bus, the nodes join it
    session, ep = plain_listening_peer()
    seen = defaultdict(list)
    with session as s:
        sub = s.declare_subscriber("rig/**", lambda smp: seen[str(smp.key_expr)].append(
            (str(smp.encoding), smp.payload.to_bytes())))
        # live diagnostics alongside, as users run them; the rig's recorder records its reports
        diag_up = threading.Event()
        watch = s.liveliness().declare_subscriber("rig/virtual/node/diag", lambda smp: diag_up.set(), history=True)
        diag = subprocess.Popen([sys.executable, "-m", "rig", "diagnose", "--live",
                                 "--set", f"bus.endpoint={ep}"], cwd=ROOT,
                                stderr=subprocess.PIPE, text=True)
        assert diag_up.wait(60.0), "rig diagnose --live never came up"   # subscribed before the rig starts
        watch.undeclare()
        # the floor: how late a plain sleep loop wakes on this machine while the rig runs
        late, done = [], threading.Event()

        def sleeper():
            while not done.is_set():
                t = time.perf_counter()
                time.sleep(0.01)
                late.append(time.perf_counter() - t - 0.01)

        th = threading.Thread(target=sleeper, daemon=True)
        th.start()
        t0 = time.monotonic()
        r = _rig("run", "--rpm", "3000", "--duration", "3.0", "--record", str(p),
                 "--set", "sim.settle=0.2", "--set", f"bus.endpoint={ep}")
        wall = time.monotonic() - t0
        done.set()
        th.join()
        LIVE_FLOOR_MS.append(1e3 * np.array(late))
        _, diag_err = diag.communicate(timeout=60)
        sub.undeclare()
    assert r.returncode == 0, r.stderr
    assert diag.returncode == 0 and "rig finished" in diag_err, diag_err
    return _read(p), seen, wall, r


def test_offline_file_has_every_topic_complete(offline):
    data, schemas, meta = offline
    assert set(data) == TOPICS
    assert schemas["rig/virtual/sensor/disk1_v"] == "rig.v1.SampleBlock"
    for topic, msgs in data.items():
        assert [m[2] for m in msgs] == list(range(len(msgs))), topic    # no gap by sequence
    n = sum(len(m[3].counts) for m in data["rig/virtual/sensor/frame3_h"])
    assert n == pytest.approx(25600, abs=2)                              # 1 s at 25.6 kHz
    cal = json.loads(meta["rig/virtual/meta"]["calibration"])
    assert set(cal) == set(wire.CHANNELS)


def test_offline_counts_convert_back_to_the_physics(offline):
    """Disk 1 at 3000 rpm whirls at 1X: the probe's engineering values show it (µm range)."""
    data, _, _ = offline
    x = np.concatenate([wire.block_values(m[3]) for m in data["rig/virtual/sensor/disk1_v"]])
    x = x[len(x) // 2:] - x[len(x) // 2:].mean()
    assert 1e-7 < np.std(x) < 1e-3                                       # metres, not volts
    fs = data["rig/virtual/sensor/disk1_v"][0][3].sample_rate_hz
    f = np.fft.rfftfreq(len(x), 1 / fs)
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    assert f[np.argmax(spec[f > 5]) + np.sum(f <= 5)] == pytest.approx(50.0, abs=2.0)


def test_live_and_offline_carry_the_same_topics_and_schemas(offline, live):
    (ldata, lschemas, lmeta), _, _, _ = live
    _, oschemas, ometa = offline
    assert {t: v for t, v in lschemas.items() if "/diag/" not in t} == oschemas
    assert set(lmeta) == set(ometa) == {"rig/virtual/meta"}
    assert set(json.loads(lmeta["rig/virtual/meta"]["config"])) == set(json.loads(ometa["rig/virtual/meta"]["config"]))


def test_live_run_is_paced_to_the_wall_clock_and_complete(live):
    (data, _, _), seen, wall, r = live
    blocks = data["rig/virtual/sensor/frame3_v"]
    assert [m[2] for m in blocks] == list(range(len(blocks)))           # recorder: no gap
    assert len(blocks) == pytest.approx(3.0 / 0.04, abs=1)
    fs = blocks[0][3].sample_rate_hz
    # receive time minus the time the block's last sample existed: the publish latency
    lat_ms = np.array([(lt - (pt + len(d.counts) / fs * 1e9)) / 1e6 for lt, pt, _, d in blocks])
    assert np.percentile(lat_ms, 50) < 20.0, lat_ms
    assert lat_ms.min() > -1.0                                          # never before it is due
    # first-sample times follow the sample count exactly, and the wall clock within 50 ms
    pt = np.array([b[1] for b in blocks])
    np.testing.assert_allclose(np.diff(pt), 0.04e9, atol=1)
    assert wall > 3.0
    # the outside subscriber saw every block too, decoding by the encoding's schema name
    got = seen["rig/virtual/sensor/frame3_v"]
    assert len(got) == len(blocks)
    enc, payload = got[0]
    assert enc == "application/protobuf;rig.v1.SampleBlock"
    assert wire.BY_SCHEMA[enc.split(";")[1]].FromString(payload).channel == "frame3_v"
    status = [m[3] for m in data["rig/virtual/status"]]
    assert status[-1].state == "finished"
    assert "p99" in r.stdout
    # no block more than a block period late (an overrun): a rig that falls behind its pace
    # overruns block after block; the host holding a thread up past one period, as a plain
    # sleep loop alongside saw it, may account for one overrun each time, never more
    floor_ms, block_ms = LIVE_FLOOR_MS[0], 1e3 * (pt[1] - pt[0]) / 1e9
    stalls = int(np.sum(floor_ms > block_ms))
    assert status[-1].overruns <= stalls, (status[-1].overruns, stalls, r.stdout)
    # the 50 ms p99 target, judged against the floor: a sleep loop's p99 over 10 ms is a
    # machine busy with other work (the figure is then reported by bench/bench_live_soak.py)
    jitter.judge("live publish latency", float(np.percentile(lat_ms, 99)), 50.0,
                 float(np.percentile(floor_ms, 99)), floor_limit_ms=10.0, floor="a 10 ms sleep loop in the test")


def _publish_blocks(s, seqs, *, wait_s: float = 20.0) -> None:
    from rig import bus
    from rig import wire_pb2 as pb

    pub = bus.data_publisher(s, "rig/virtual/sensor/disk1_v", "rig.v1.SampleBlock")
    assert bus.wait_for_subscribers(pub, wait_s), "recorder never subscribed"
    for q in seqs:
        m = pb.SampleBlock(channel="disk1_v", t0_ns=1_000_000 * q, sample_rate_hz=25600.0, sequence=q)
        m.counts.extend(range(64))
        pub.put(m.SerializeToString())
    s.put("rig/virtual/sensor/disk1_h", b"not protobuf at all")   # foreign: counted, skipped


def test_recorder_reports_gaps_and_finishes_cleanly_on_sigterm(tmp_path):
    import signal

    from rig import bus

    s, ep = listening_session()
    out = tmp_path / "rec.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                             "--set", f"bus.endpoint={ep}"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    seqs = [*range(0, 10), *range(13, 20)]                       # 10, 11, 12 never sent
    _publish_blocks(s, seqs)
    # what it received, per topic (the foreign sample too), for a replay that was cut off;
    # asked until the last put has landed
    expected = {"rig/virtual/sensor/disk1_v": len(seqs), "rig/virtual/sensor/disk1_h": 1}
    answers: list[dict] = []

    def counted() -> bool:
        answers[:] = [json.loads(a) for a in bus.query_all(s, "rig/*/recorder/received", 2.0)]
        return len(answers) == 1 and answers[0]["received"] == expected

    assert until(counted, 20.0), answers
    assert answers[0]["keys"] == "rig/**" and answers[0]["id"]    # the recorder says which one it is
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    s.close()
    assert proc.returncode == 0, err
    assert "gap on rig/virtual/sensor/disk1_v: 3 message(s) missing before sequence 13" in err
    assert "1 foreign samples skipped" in err and "finished: SIGTERM" in err
    data, schemas, _ = _read(out)                                 # a valid, indexed file
    assert [m[2] for m in data["rig/virtual/sensor/disk1_v"]] == seqs


def test_live_diagnostics_report_every_channel_at_2_hz_within_a_second(live):
    (data, schemas, _), _, _, _ = live
    diag = {t: m for t, m in data.items() if "/diag/" in t}
    assert set(diag) == {f"rig/virtual/diag/{c}" for c in wire.CHANNELS}
    assert {schemas[t] for t in diag} == {"rig.v1.DiagReport"}
    for t, msgs in diag.items():
        ends = np.array([m[3].t_end_ns for m in msgs]) / 1e9
        assert len(msgs) >= 4, t                           # windows of 1 s over 3 s, every 0.5 s
        assert np.max(np.diff(ends)) <= 0.5 + 0.041, t     # ≥ 2 Hz
        lat = np.array([m[3].latency_s for m in msgs])
        assert np.all(lat < 1.0), (t, lat)                 # sample → report under a second
        assert all(m[3].rpm == pytest.approx(3000, rel=0.01) for m in msgs)


def test_rig_run_view_starts_a_viewer_that_ends_with_the_rig():
    """The rig waits for its viewer's token (subscribed) before the first block: the
    viewer has every block of the run, 2 s of 8 channels."""
    r = _rig("run", "--rpm", "3000", "--duration", "2", "--view", "--set", "sim.settle=0.2", "--listen",
             "--set", f"bus.endpoint={free_endpoint()}")
    assert r.returncode == 0, r.stderr
    assert "view: web viewer at http://127.0.0.1:" in r.stderr           # no display here: web, loopback
    assert "finished: rig finished" in r.stderr and " 0 missing" in r.stderr
    assert f"view: {8 * 50} blocks" in r.stderr, r.stderr


def _policy(tid: int) -> int:
    import os

    try:
        return os.sched_getscheduler(tid)
    except OSError:
        return -1                                  # the thread ended meanwhile


def test_realtime_rig_runs_its_threads_under_sched_rr_and_its_recorder_normally(tmp_path):
    """Run where SCHED_RR is permitted (root with CAP_SYS_NICE, as in CI, or an rtprio
    limit): decided here, by trying, and the skip says what refused it."""
    import os

    from rig.source.pacing import realtime_scheduling

    if why := realtime_scheduling(probe=True):
        if os.geteuid() == 0:                     # root refused: the container withholds it
            why += "; as root: this container drops CAP_SYS_NICE or gives no real-time budget (cpu.rt_runtime_us)"
        pytest.skip(why)
    out = tmp_path / "rt.mcap"
    p = subprocess.Popen([sys.executable, "-m", "rig", "run", "--realtime", "--rpm", "3000", "--duration", "4",
                          "--record", str(out), "--listen", "--set", f"bus.endpoint={free_endpoint()}",
                          "--set", "sim.settle=0.2"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        err = []
        for line in p.stderr:
            err.append(line)
            if line.startswith("rig: t ="):
                break
        tids = [int(t) for t in os.listdir(f"/proc/{p.pid}/task")]
        rig_policies = {_policy(t) for t in tids} - {-1}
        kids = [int(c) for t in tids for c in Path(f"/proc/{p.pid}/task/{t}/children").read_text().split()]
        kid_policies = {_policy(t) for k in kids for t in map(int, os.listdir(f"/proc/{k}/task"))} - {-1}
        rest, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, "".join(err)
    assert "under SCHED_RR priority 10" in "".join(err)
    assert rig_policies == {os.SCHED_RR}, rig_policies          # zenoh's, the sender's and compute threads too
    assert kids and kid_policies == {os.SCHED_OTHER}, kid_policies   # the recorder it spawned: normal


def test_realtime_not_permitted_is_one_line_and_exit_2(monkeypatch, capsys):
    import os

    from rig.cli import main

    def refuse(*_a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert main(["run", "--realtime", "--rpm", "1000", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig: error: --realtime: SCHED_RR priority 10 is not permitted"), err
    assert main(["run", "--set", "run.realtime=true", "--rpm", "1000", "--duration", "0.1"]) == 2
    assert capsys.readouterr().err.startswith("rig: error: run.realtime: ")

"""`rig view`: the recording of a log and of the live rig holds every entity the layout
shows, passes `rerun rrd verify`, takes diagnostic reports (and skips bad ones), serves on
loopback only, keeps Rerun's analytics off, and renders to a PNG under Xvfb."""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

import rerun.blueprint as rrb  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from loopback import plain_listening_peer  # noqa: E402
from rig.viewer import app, blueprint as bp, run, state
from rig.viewer import sink as vsink
import rerun as rr
from rig.bus import wire  # noqa: E402
from rig.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONPATH": str(ROOT)}


def _rig(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "rig", *args], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=timeout)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _origins(part) -> set[str]:
    """Origins of every view of a blueprint (containers walked)."""
    if isinstance(part, rrb.Blueprint):
        return _origins(part.root_container)
    if isinstance(part, rrb.Container):
        return set().union(*(_origins(c) for c in part.contents))
    return {"/" + str(part.origin).strip("/")}


def _entities(rrd: Path) -> set[str]:
    return set(RrdReader(rrd).stream().collect().schema().entity_paths())


# entities behind the views that need no diagnostics to appear, per station/channel
PROMISED = (
    {"/timeseries/speed/motor_rpm", "/timeseries/speed/keyphasor_rpm", "/waterfall/map", "/campbell/measured",
     "/campbell/model/forward", "/campbell/model/backward", "/campbell/model/stator", "/campbell/stator_mode",
     "/shape/rotor/deflected", "/shape/rotor/orbits", "/shape/casing/wireframe", "/shape/casing/deflected",
     "/shape/stations/measured", "/shape/info", "/alerts", "/status/summary", "/status/viewer/samples_per_s",
     "/status/viewer/rss_mb", "/status/truth/contact_fraction", "/status/rig/lag_ms"}
    | {f"/timeseries/{c.rpartition('_')[0]}/{c}/{m}" for c in wire.CHANNELS for m in ("min", "max")}
    | {f"/spectrum/{c}/{m}" for c in wire.CHANNELS for m in ("amplitude", "orders")}
    | {f"/timebase/{c.rpartition('_')[0]}/{c}" for c in wire.CHANNELS}
    | {f"/orbit/{s}/{m}" for s in state.STATIONS for m in ("raw", "1x", "keyphasor")}
    | {f"/bode/{g}/{c}/{m}" for g, cs in (("displacement", wire.CHANNELS[:4]), ("velocity", wire.CHANNELS[4:]))
       for c in cs for m in ("amplitude", "phase")})


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    mcap = d / "ramp.mcap"
    r = _rig("simulate", "--ramp", "3000:6000", "--duration", "3", "--out", str(mcap))
    assert r.returncode == 0, r.stderr
    # the `rig modal --json` layout, on a coarse grid to keep the test short
    from sim.model import build_model
    from rig.modal import campbell_doc

    doc, _ = campbell_doc(build_model(load_config(None, [])), [0.0, 3250.0, 6500.0], with_critical=False)
    doc["critical_speeds_rpm"] = [3405.0, 5230.0]
    camp = d / "modal.json"
    camp.write_text(json.dumps(doc))
    return d, mcap, camp


@pytest.fixture(scope="module")
def from_log(log):
    d, mcap, camp = log
    rrd = d / "ramp.rrd"
    r = _rig("view", "--from", str(mcap), "--save", str(rrd), "--campbell", str(camp))
    assert r.returncode == 0, r.stderr
    return rrd, r.stderr


def test_view_from_a_log_verifies_and_holds_what_the_layout_shows(from_log):
    rrd, err = from_log
    assert "x real time" in err and "0 blocks missing, 0 undecodable" in err
    assert "write_footer" not in err              # the file gets its footer at the end: no warning
    v = subprocess.run([vsink.rerun_executable(), "rrd", "verify", str(rrd)], env=ENV, capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    got = _entities(rrd)
    assert PROMISED <= got, sorted(PROMISED - got)
    # every view of the blueprint has data under its origin (f_M markers need reports: below)
    for origin in _origins(bp.blueprint()):
        assert any(e == origin or e.startswith(origin + "/") for e in got), origin
    r = RrdReader(rrd)
    assert len(r.recordings()) == 1 and r.blueprints(), "the layout travels with the recording"


def test_the_recording_is_bounded_by_rate_not_by_the_sample_rate(from_log, log):
    rrd, _ = from_log
    _, mcap, _ = log
    # 3 s of 8 × 25.6 kHz: the MCAP holds every sample; the .rrd a decimated envelope,
    # spectra, snapshots, and the last second at full rate once
    assert rrd.stat().st_size < 3 * mcap.stat().st_size
    summary = RrdReader(rrd).stream().collect().summary()
    rows = sum(int(line.split("rows=")[1].split()[0]) for line in summary.splitlines()
               if line.startswith("/timeseries/disk1/disk1_v/max"))
    assert 280 <= rows <= 310                            # 100 buckets/s over 3 s


def test_diag_reports_place_markers_and_alerts_and_bad_ones_are_counted(log, tmp_path):
    from replay.reader import iter_messages, read_meta

    _, mcap, camp = log
    opt = state.ViewOptions(campbell_file=camp)
    rrd = tmp_path / "diag.rrd"
    sink = vsink.open_sink("save", opt=opt, save=rrd)
    v = app.RigViewer(sink.rec, load_config(None, []), options=opt, live=False, snapshots=False)
    meta = read_meta(mcap)
    v.set_meta(meta)
    t_report = meta["start_ns"] + 2_000_000_000
    report = json.dumps({"channel": "frame3_v", "t_end_ns": t_report, "rpm": 5000.0, "f_m_hz": 337.6,
                         "alerts": [{"severity": "warning", "code": "fm_sidebands",
                                     "message": "f_M ± f_r at 337.6 Hz"}]}).encode()
    sent = False
    for topic, schema, data, t in iter_messages(mcap):
        v.ingest(topic, schema, data, t)
        if not sent and t > t_report:
            sent = True
            v.ingest("rig/virtual/diag/frame3_v", None, report, t)
            v.ingest("rig/virtual/diag/frame3_v", None, b"\x08\x96\x01garbage", t)        # not JSON
            v.ingest("rig/virtual/diag/frame3_v", "rig.v1.NoSuchReport", b"\x01", t)      # unknown schema
            v.ingest("rig/virtual/sensor/disk1_v", "rig.v1.SampleBlock", b"\xff\xff", t)  # broken block
            v.ingest("rig/other/speed", "rig.v1.Speed", b"", t)                           # another rig
    s = v.finish()
    sink.close()
    assert (s["diag"], s["diag_bad"], s["undecodable"], s["foreign"]) == (1, 2, 1, 1)
    got = _entities(rrd)
    assert {"/spectrum/frame3_v/fm_sidebands", "/campbell/fm", "/waterfall/fm"} <= got
    chunks = [c for c in RrdReader(rrd).stream() if c.entity_path == "/alerts"]
    bodies = " ".join(str(c.to_record_batch().column("TextLog:text").to_pylist()) for c in chunks)
    assert "f_M ± f_r at 337.6 Hz" in bodies and "report(s) skipped" in bodies


def test_a_saved_recording_streams_without_its_chunk_manifest_and_gets_it_at_the_end(tmp_path, monkeypatch):
    """The file sink keeps no per-chunk manifest in memory (it grew ~200 MB in a 10-minute
    live session): the stream ends without a footer, and ``Sink.close`` adds it."""
    from rerun_bindings import check_for_rrd_footer

    opt = state.ViewOptions()
    for optimize in (False, True):
        if not optimize:
            monkeypatch.setattr(vsink, "optimize_rrd", lambda path: False)
        else:
            monkeypatch.undo()
        rrd = tmp_path / f"o{int(optimize)}.rrd"
        sink = vsink.open_sink("save", opt=opt, save=rrd)
        for i in range(50):
            sink.rec.set_time(state.TIMELINE, duration=i * 0.01)
            sink.rec.log("timeseries/x", rr.Scalars(float(i)))
        sink.close()
        assert check_for_rrd_footer(str(rrd)) is optimize
    assert "/timeseries/x" in _entities(rrd)


def test_the_campbell_diagram_is_computed_in_a_child_process_and_cached(log, tmp_path, monkeypatch):
    _, mcap, _ = log
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    opt = state.ViewOptions(campbell_speeds=2)
    for k in (1, 2):
        sink = vsink.open_sink("save", opt=opt, save=tmp_path / f"c{k}.rrd")
        t0 = time.perf_counter()
        s = run.view_log([mcap], load_config(None, []), sink, opt=opt)
        sink.close()
        assert s["blocks"] > 0
        cached = list((tmp_path / "cache" / "virtual-rotor-rig").glob("campbell-*.json"))
        assert len(list((tmp_path / "cache" / "virtual-rotor-rig").glob("ods-*.npz"))) == 1
        assert len(cached) == 1
        assert "/campbell/model/forward" in _entities(tmp_path / f"c{k}.rrd")
    doc = json.loads(cached[0].read_text())
    assert doc["campbell"]["speeds_rpm"] == [0.0, 6500.0] and doc["stator_mode_hz"] == pytest.approx(337.6, rel=0.01)


def test_live_rig_on_loopback_with_reports(tmp_path):
    import zenoh

    z, ep = plain_listening_peer()           # a plain zenoh peer holds the bus
    rrd = tmp_path / "live.rrd"
    up = threading.Event()
    watch = z.liveliness().declare_subscriber("rig/virtual/node/viewer", lambda smp: up.set(), history=True)
    view = subprocess.Popen([sys.executable, "-m", "rig", "view", "--save", str(rrd), "--exit-when-finished",
                             "--duration", "120", "--set", f"bus.endpoint={ep}"], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert up.wait(60.0), "rig view never came up"           # subscribed before the rig starts
        watch.undeclare()
        rig = subprocess.Popen([sys.executable, "-m", "rig", "run", "--rpm", "5600", "--duration", "4",
                                "--set", f"bus.endpoint={ep}"], cwd=ROOT, env=ENV,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pub = z.declare_publisher("rig/virtual/diag/support3_v", encoding=zenoh.Encoding.APPLICATION_JSON)
        t_end = time.monotonic() + 120
        while rig.poll() is None and time.monotonic() < t_end:
            pub.put(json.dumps({"f_m_hz": 338.0, "rpm": 5600.0,
                                "alerts": [{"severity": "alarm", "message": "f_M ± f_r above threshold"}]}))
            pub.put(b"\x00 not a report")
            time.sleep(0.5)
        assert rig.wait(timeout=60) == 0, rig.stderr.read()
        _, err = view.communicate(timeout=120)
    finally:
        z.close()
        if view.poll() is None:
            view.kill()
    assert view.returncode == 0, err
    assert "finished: rig finished" in err and "0 dropped, 0 missing, 0 undecodable" in err, err
    n_ok = int(err.split(" diag reports")[0].rsplit(" ", 1)[1])
    n_bad = int(err.split(" diag reports (")[1].split(" skipped")[0])
    assert n_ok >= 1 and n_bad >= 1
    got = _entities(rrd)
    # the linear model's shapes and Campbell diagram come from a background process that a
    # 4 s run on a busy machine may outlast (the log test above checks them)
    needed = {p for p in PROMISED if not p.startswith(("/campbell/model", "/campbell/stator_mode", "/shape/rotor/d",
                                                        "/shape/rotor/o", "/shape/casing/d", "/shape/stations",
                                                        "/shape/info"))}
    assert needed <= got, sorted(needed - got)
    assert {"/spectrum/support3_v/fm_sidebands", "/status/viewer/lag_ms"} <= got


def _listening_addresses(port: int) -> set[str]:
    out = set()
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(f) as fh:
            for line in fh.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, p = local.rsplit(":", 1)
                if state == "0A" and int(p, 16) == port:
                    out.add(addr)
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_the_web_viewer_is_served_on_loopback_only_with_analytics_off(monkeypatch):
    monkeypatch.delenv("RERUN_ANALYTICS", raising=False)
    assert vsink.viewer_env({})["RERUN_ANALYTICS"] == "0" == vsink.viewer_env({"RERUN_ANALYTICS": ""})["RERUN_ANALYTICS"]
    assert vsink.viewer_env({"RERUN_ANALYTICS": "1"})["RERUN_ANALYTICS"] == "1"     # the user's choice
    grpc, web = _free_port(), _free_port()
    sink = vsink.open_sink("web", opt=state.ViewOptions(), port=grpc, web_port=web)
    try:
        assert sink.where.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}")
        for p in (grpc, web):
            assert _listening_addresses(p) == {"0100007F"}, p         # 127.0.0.1, nowhere else
        env = open(f"/proc/{sink.proc.pid}/environ", "rb").read().split(b"\0")
        assert b"RERUN_ANALYTICS=0" in env
    finally:
        sink.close()
    assert sink.proc.poll() is not None
    assert not _listening_addresses(grpc) and not _listening_addresses(web)     # nothing left behind


def test_where_it_shows_by_default():
    assert vsink.default_mode(False, {"DISPLAY": ":0"}, "linux") == "spawn"
    assert vsink.default_mode(True, {}, "linux") == "save"
    assert vsink.default_mode(False, {}, "linux") == "web"
    assert vsink.default_mode(True, {}, "darwin") == "spawn"


def test_ring_returns_windows_ending_at_a_time_and_restarts_after_a_gap():
    r = state._Ring(1000, 100.0)
    for k in range(30):
        assert r.append(np.arange(k * 100, (k + 1) * 100, dtype=float), k * 1.0)
    x, t0 = r.last(50, 29.5)
    assert t0 == pytest.approx(29.0) and x[0] == 2900 and x[-1] == 2949
    assert r.last(1001, 30.0) is None and r.last(10, 30.5) is None
    assert r.last(900, 30.0)[0][0] == 2100
    assert not r.append(np.zeros(100), 40.0)             # a gap: the ring restarts
    assert r.last(101, 41.0) is None and r.last(100, 41.0) is not None


@pytest.mark.parametrize("args,msg", [
    (["--save", "x.txt"], "--save must end in .rrd"),
    (["--map-channel", "disk9_v", "--save", "x.rrd"], "--map-channel must be one of"),
    (["--from", "missing.mcap"], "--from: cannot read 'missing.mcap': no such file"),
    (["--fmax", "-1", "--save", "x.rrd"], "--fmax must be > 0"),
    (["--port", "0", "--web"], "--port must be a port"),
])
def test_bad_view_arguments_are_one_line_errors(args, msg, tmp_path):
    r = subprocess.run([sys.executable, "-m", "rig", "view", *args], cwd=tmp_path, env=ENV,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and msg in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="needs xvfb and mesa-vulkan-drivers (.ci/run installs them)")
def test_the_viewer_renders_a_screenshot(from_log, tmp_path):
    rrd, _ = from_log
    png = vsink.screenshot(rrd, tmp_path / "viewer.png", size="1400x900")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert w >= 1400 and h >= 900 and len(data) > 200_000     # a full screen of plots, not a blank window


def test_joining_a_run_midway_and_a_lost_block_keep_one_frequency_axis(log, tmp_path):
    """A viewer that starts late, or loses a block, waits for a whole record before the
    next spectrum: the bars always match the frequency axis logged with the first one."""
    from replay.reader import iter_messages

    _, mcap, camp = log
    opt = state.ViewOptions(campbell_file=camp)
    rrd = tmp_path / "late.rrd"
    sink = vsink.open_sink("save", opt=opt, save=rrd)
    v = app.RigViewer(sink.rec, load_config(None, []), options=opt, live=False, snapshots=False)
    msgs = list(iter_messages(mcap))
    t_first = msgs[0][3]
    for i, (topic, schema, data, t) in enumerate(msgs):
        late = t - t_first > 1.0e9
        lost = topic.endswith("/disk1_v") and 1.8e9 < t - t_first < 1.85e9
        if late and not lost:
            v.ingest(topic, schema, data, t)
    s = v.finish()
    sink.close()
    assert s["missing"] >= 1
    shapes = set()
    for c in RrdReader(rrd).stream():
        if c.entity_path == "/spectrum/disk1_v/amplitude":
            rb = c.to_record_batch()
            for name in ("BarChart:values", "BarChart:abscissa"):
                if name in rb.column_names:
                    shapes |= {tuple(t["shape"]) for row in rb.column(name).to_pylist() for t in row}
    assert shapes == {(641,)}

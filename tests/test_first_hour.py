"""A newcomer's first hour: the usual mistakes are refused up front in one line (exit 2),
nothing is written that was not asked for, and every printed number says its unit."""

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loopback import free_endpoint, listening_session

from rig.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command reaches its work (the model, the bus, the plot)."""
    import rig.cli.commands
    import rig.cli.nodes

    def work(*a, **kw):
        raise AssertionError("the command started its work before refusing its arguments")

    for mod, name in ((rig.cli.commands, "simulate"), (rig.cli.commands, "modal"), (rig.cli.nodes, "run")):
        monkeypatch.setattr(mod, name, work)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--rpm", "0", "--duration", "1", "--out", "r.npz"], "--rpm must be > 0"),
    (["simulate", "--rpm", "100000", "--duration", "1", "--out", "r.npz"], "sim.max_rpm"),
    (["simulate", "--rpm", "100000", "--duration", "1", "--out", "r.mcap"], "sim.max_rpm"),
    (["simulate", "--ramp", "0:100000", "--duration", "1", "--out", "r.mcap"], "--ramp"),
    (["run", "--rpm", "100000", "--duration", "1"], "--rpm"),
    (["run", "--ramp", "1000:20000", "--duration", "1"], "--ramp"),
    (["modal", "--plot", "m.txt"], "--plot must end in an image format"),
    (["modal", "--set", "bearing3.clearance=1"], "bearing3.clearance must be < bearing3.roller_diameter"),
    (["modal", "--set", "run.rpm_high=50000"], "run.rpm_high"),
])
def test_out_of_range_arguments_are_refused_before_any_work(argv, needle, capsys, no_work, tmp_path,
                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert needle in _one_line(capsys)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("fs", ["100", "700"])
def test_a_sample_rate_that_does_not_resolve_the_kept_modes_is_refused_before_the_run(fs, tmp_path, capsys,
                                                                                      monkeypatch):
    import sim.simulate

    def run(*a, **kw):
        raise AssertionError("the run started")

    monkeypatch.setattr(sim.simulate.Simulator, "run", run)
    out = tmp_path / "r.npz"
    assert main(["simulate", "--rpm", "3000", "--duration", "1", "--fs", fs, "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert "--fs must be > 2636 Hz" in err and "1318 Hz" in err, err
    assert not out.exists()


def test_a_scenario_profile_outside_the_speed_range_is_refused(tmp_path, capsys):
    sc = tmp_path / "fast.toml"
    sc.write_text('[profile]\nrpm = 60000.0\nduration_s = 1.0\n')
    assert main(["simulate", "--scenario", str(sc), "--out", str(tmp_path / "r.npz")]) == 2
    assert "profile.rpm" in capsys.readouterr().err
    assert not (tmp_path / "r.npz").exists()


def test_modal_writes_no_file_it_was_not_asked_for(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["modal"]) == 0
    out = capsys.readouterr().out
    assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())
    assert "wrote" not in out and " Hz" in out and " rpm" in out


@pytest.mark.parametrize("argv", [
    ["diagnose", "{missing}"], ["diagnose", "{dir}"],
    ["replay", "{missing}"], ["replay", "{dir}"],
    ["export", "{missing}", "--to", "csv"], ["export", "{dir}", "--to", "csv"],
    ["recover", "{missing}", "out.mcap"], ["recover", "{dir}", "out.mcap"],
    ["campaign", "{missing}", "--out", "c"], ["campaign", "{dir}", "--out", "c"],
    ["simulate", "--scenario", "{missing}", "--out", "r.npz"], ["simulate", "--scenario", "{dir}", "--out", "r.npz"],
    ["view", "--from", "{dir}"], ["modal", "--config", "{dir}"], ["modal", "--config", "{missing}"],
])
def test_an_unreadable_input_file_reads_the_same_in_every_command(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    argv = [a.format(missing="gone.mcap", dir="adir") for a in argv]
    assert main(argv) == 2
    err = _one_line(capsys)
    path = "gone.mcap" if "gone.mcap" in argv else "adir"
    why = "no such file" if path == "gone.mcap" else "it is a directory"
    assert err.endswith(f": cannot read '{path}': {why}\n"), err


def _log(path: Path, n_blocks: int = 400) -> Path:
    """A recording of one channel, disk1_v, 40 ms blocks at 25.6 kHz, and its speed."""
    from replay.writer import LogWriter
    from rig.bus import wire

    cal = wire.pb.Calibration(unit="m", quantity="displacement", sensitivity_v_per_unit=1.0, volts_per_count=1e-6)
    with LogWriter(path) as w:
        for seq in range(n_blocks):
            t0 = 1_700_000_000_000_000_000 + seq * 40_000_000
            data = wire.sample_block("disk1_v", cal, t0, 25600.0, seq,
                                     np.round(1e3 * np.sin(np.arange(1024) * (0.1 + seq))))
            w.write(wire.topic("virtual", "sensor", "disk1_v"), "rig.v1.SampleBlock", data,
                    log_ns=t0, publish_ns=t0, sequence=seq)
            sp = wire.pb.Speed(t_ns=t0 + 20_000_000, rpm=3000.0, sequence=seq).SerializeToString()
            w.write(wire.topic("virtual", "speed"), "rig.v1.Speed", sp, log_ns=t0, publish_ns=t0, sequence=seq)
    return path


def test_python_warnings_reach_the_user_as_one_line(tmp_path):
    """A truncated recording: the reader's warning is said in one line, without the
    file name and source line of our code that raised it."""
    whole = _log(tmp_path / "whole.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    r = subprocess.run([sys.executable, "-m", "rig", "export", str(cut), "--to", "npz"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and ".py:" not in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "rig", "diagnose", str(cut), "--window", "0.5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "Warning" not in r.stderr and ".py:" not in r.stderr, r.stderr
    assert any(line.startswith("rig: warning: ") and "recovered" in line for line in r.stderr.splitlines())
    csv = tmp_path / "empty.csv"
    csv.write_text("time,rpm,disk1_v\n")
    r = subprocess.run([sys.executable, "-m", "rig", "diagnose", str(csv)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Warning" not in r.stderr and ".py:" not in r.stderr, r.stderr


@pytest.fixture
def slow_first_call(monkeypatch):
    """The integrator as on a fresh clone: its first call takes 1.5 s (numba compiling)."""
    import time

    from sim import integrate

    real, calls = integrate.run, []

    def run(*a, **kw):
        if not calls:
            time.sleep(1.5)
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(integrate, "run", run)


@pytest.mark.parametrize("out", ["r.npz", "r.mcap"])
def test_the_first_call_says_it_compiles_and_its_speed_leaves_the_compile_out(out, slow_first_call, tmp_path,
                                                                             capsys):
    import re
    import time

    t0 = time.perf_counter()
    assert main(["simulate", "--rpm", "3000", "--duration", "0.2", "--out", str(tmp_path / out)]) == 0
    wall = time.perf_counter() - t0
    cap = capsys.readouterr()
    assert "compiling the integrator (once; cached for later runs)" in cap.err, cap.err
    (line,) = [ln for ln in cap.out.splitlines() if ln.startswith("run: ")]
    m = re.fullmatch(r"run: 0\.2 s \+ 1 s settle simulated at 25600 Hz in ([0-9.]+) s \(([0-9.]+)x real time\).*",
                     line)
    assert m and float(m.group(1)) < wall - 1.4, (line, wall)   # the 1.5 s of compiling are not in it
    bar = re.findall(r"100%\s+([0-9.]+)x real time", cap.err)
    assert bar and abs(float(bar[-1]) / float(m.group(2)) - 1) < 0.25, (bar, line)


# ---------------------------------------------------------------- one rig id, one publisher

def test_a_second_rig_run_with_the_same_id_is_refused_naming_rig_id(tmp_path):
    ep = free_endpoint()
    rig = [sys.executable, "-m", "rig", "run", "--set", f"bus.endpoint={ep}", "--ramp", "1000:1500"]
    first = subprocess.Popen([*rig, "--duration", "8", "--record", str(tmp_path / "one.mcap"), "--listen"], cwd=ROOT,
                             stderr=subprocess.PIPE, text=True)
    try:
        import time

        t_end = time.monotonic() + 60
        while not (tmp_path / "one.mcap").exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        second = subprocess.run([*rig, "--duration", "2", "--record", str(tmp_path / "two.mcap")], cwd=ROOT,
                                capture_output=True, text=True, timeout=120)
        _, err1 = first.communicate(timeout=120)
    finally:
        first.kill()
    assert second.returncode == 2, second.stderr
    last = second.stderr.strip().splitlines()[-1]
    assert last.startswith("rig: error: rig.id 'virtual' is taken on this bus") and "--set rig.id=" in last, last
    assert not (tmp_path / "two.mcap").exists()
    assert first.returncode == 0 and "0 missing by sequence" in err1 and "second publisher" not in err1, err1


def test_of_two_publishers_started_together_exactly_one_keeps_the_id():
    from rig import bus

    a, ep = listening_session()
    b = bus.open_session(endpoint=ep)
    try:
        ca, cb = bus.Claim(a, "twin"), bus.Claim(b, "twin")
        held = [ca.holder(), cb.holder()]
        assert sorted(h is None for h in held) == [False, True], held
        other = bus.Claim(a, "other")
        assert other.holder() is None                      # another id is free
        for c in (ca, cb, other):
            c.close()
    finally:
        a.close()
        b.close()


def test_a_source_mark_reads_back():
    from rig.bus import wire

    assert wire.source_of(wire.source_mark("ab12")) == b"ab12"
    assert wire.source_of(wire.replay_mark(b"r1", 3, 4)) == b"replay/r1"
    assert wire.source_of(None) == wire.source_of(b"other") == b""


def test_the_recorder_keeps_one_source_per_topic_and_sums_up_its_gaps(tmp_path):
    """Two publishers as one rig (no claim: an older rig, a router that was slow to pass
    the token): the recorder writes the first one's blocks only, says once that a second
    one sends, and a lossy publisher's gaps make a line per period, not one per gap."""
    import signal
    import time

    from rig import bus
    from rig import wire_pb2 as pb

    s1, ep = listening_session()
    out = tmp_path / "rec.mcap"
    rec = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out), "--set", f"bus.endpoint={ep}"],
                           cwd=ROOT, stderr=subprocess.PIPE, text=True)
    s2 = bus.open_session(endpoint=ep)
    try:
        key = "rig/virtual/sensor/disk1_v"
        p1 = bus.data_publisher(s1, key, "rig.v1.SampleBlock")
        p2 = bus.data_publisher(s2, key, "rig.v1.SampleBlock")
        assert bus.wait_for_subscribers(p1, 30.0) and bus.wait_for_subscribers(p2, 30.0)
        def put(pub, s, q, t0_ms):
            m = pb.SampleBlock(channel="disk1_v", t0_ns=t0_ms * 10**6, sample_rate_hz=25600.0, sequence=q)
            m.counts.extend(range(16))
            pub.put(m.SerializeToString(), attachment=b"rig.source/" + str(s.zid()).encode())   # wire.source_mark

        put(p1, s1, 0, 0)
        time.sleep(0.5)                             # the first publisher is the first heard
        for q in range(2, 400, 2):                  # it loses every other block
            put(p1, s1, q, q)
            put(p2, s2, q // 2, 5000 + q // 2)
        time.sleep(1.0)
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=30)
    finally:
        s1.close()
        s2.close()
    from replay.reader import load_log

    log = load_log(out, engineering=False)
    assert log.channels["disk1_v"].missing_blocks == 199, err                 # the first publisher's own gaps, nothing else
    assert err.count("a second publisher sends as rig/virtual/") == 1, err
    assert "199 messages of a second publisher skipped" in err, err
    assert sum("gap" in line for line in err.splitlines()) <= 3, err
    assert err.count("gap on rig/virtual/sensor/disk1_v: 1 message(s) missing before sequence 2") == 1, err


def test_gap_lines_are_summed_up_per_period():
    from replay.recording import GapLog

    g = GapLog(period_s=5.0)
    lines = [g.note("t/a", 1, 2 * i, 1024, now=0.01 * i) for i in range(1, 300)]
    lines += [g.note("t/b", 3, 7, None, now=3.0)]             # another topic's first gap: in full
    said = [line for line in lines if line]
    assert said == ["record: gap on t/a: 1 message(s) missing before sequence 2 (1024 samples)",
                    "record: gap on t/b: 3 message(s) missing before sequence 7"]
    lines = [g.note("t/b", 2, 9 + i, None, now=3.0 + 0.1 * i) for i in range(60)]
    said = [line for line in lines if line]
    assert said == ["record: 320 more gap(s) in 5 s on 2 topic(s): 342 message(s) missing (305152 samples)"]
    assert g.due(9.0, final=True) == "record: 38 more gap(s) in 4 s on 1 topic(s): 76 message(s) missing"
    assert g.due(100.0, final=True) == ""


def test_a_topic_changes_hands_only_after_its_publisher_fell_silent():
    from replay.recorder import SourceGuard

    g = SourceGuard(quiet_s=5.0)
    assert g.admit("t", b"a", 0.0) == (True, False)
    assert g.admit("t", b"b", 1.0) == (False, False)
    assert g.admit("t", b"a", 2.0) == (True, False)
    assert g.admit("u", b"b", 2.0) == (True, False)       # per topic
    assert g.admit("t", b"b", 6.9) == (False, False)
    assert g.admit("t", b"b", 7.0) == (True, True)        # a after 5 s of silence: b takes over
    assert g.skipped == 2


# ---------------------------------------------------------------- small inconsistencies

def test_an_exported_csv_reads_back_at_the_rate_it_was_recorded(tmp_path):
    from rig.diagnostics.loaders import load_channels

    src = _log(tmp_path / "a.mcap", 50)
    assert main(["export", str(src), "--to", "csv"]) == 0
    _, fs, *_ = load_channels(tmp_path / "a.csv")
    assert abs(fs - 25600.0) < 1e-3, fs


def test_export_offers_only_the_formats_it_writes(capsys):
    from replay.export import FORMATS
    from rig.cli.parser import EXPORT_FORMATS

    assert EXPORT_FORMATS == FORMATS
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert "parquet" not in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["export", "x.mcap", "--to", "parquet"])
    assert e.value.code == 2


def test_recover_of_a_file_with_no_message_writes_nothing_and_says_so(tmp_path, capsys):
    src = _log(tmp_path / "a.mcap", 5)
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(src.read_bytes()[:100])
    out = tmp_path / "out.mcap"
    assert main(["recover", str(stub), str(out)]) == 2
    assert "nothing to recover" in _one_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "stub.mcap"]
    out.write_bytes(b"an earlier file")
    assert main(["recover", str(stub), str(out)]) == 2
    assert out.read_bytes() == b"an earlier file"                # left as it was
    capsys.readouterr()
    assert main(["recover", str(src), str(out)]) == 0
    assert "wrote" in capsys.readouterr().out and out.stat().st_size > 1000


def test_printed_paths_can_be_pasted_into_the_next_command(tmp_path, capsys):
    out = tmp_path / "my run.npz"
    assert main(["simulate", "--rpm", "3000", "--duration", "0.1", "--out", str(out)]) == 0
    (line,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("wrote ")]
    assert shlex.split(line) == ["wrote", str(out)]


@pytest.mark.parametrize("node", ["record", "run", "view"])
def test_ctrl_c_exits_130_as_an_interrupted_command_does(node, tmp_path):
    import signal
    import time

    ep = free_endpoint()
    argv = {"record": ["record", "--out", str(tmp_path / "r.mcap")],
            "run": ["run", "--rpm", "3000", "--duration", "60"],
            "view": ["view", "--save", str(tmp_path / "v.rrd")]}[node]
    ready = {"record": "record: rig/**", "run": "rig 'virtual'", "view": "Ctrl-C ends"}[node]
    p = subprocess.Popen([sys.executable, "-m", "rig", *argv, "--listen", "--set", f"bus.endpoint={ep}"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and not any(ready in ln for ln in lines):
            lines.append(p.stderr.readline())
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, "".join(lines) + err
    assert "Traceback" not in err and "SIGINT" in out + err, out + err


def test_diagnose_images_say_their_units_and_are_named_after_their_recording(tmp_path):
    """m and m/s never share the Bode plot's amplitude axis, and the images of two
    recordings analysed into one folder do not overwrite each other."""
    import matplotlib.image

    from rig.diagnostics.plots import diagnose_plots

    fs, n = 2560.0, 2560 * 4
    t = np.arange(n) / fs
    chans = {"disk1_v": 1e-6 * np.sin(2 * np.pi * 50 * t), "frame3_v": 1e-4 * np.sin(2 * np.pi * 50 * t)}
    ws = [{"t_start": float(k), "t_end": k + 1.0, "rpm": 3000.0 + k, "amp_1x": 1e-6 * (k + 1),
           "phase_1x_deg": 10.0 * k, "detected": False, "ambiguous": False, "f_m_hz": None,
           "sidebands": [], "threshold_sideband_db": 10.0} for k in range(4)]
    paths = {}
    for rec in ("a.mcap", "b.mcap"):
        doc = {"file": str(tmp_path / rec), "window_s": 1.0, "f_m_reference_hz": None,
               "windows": {c: ws for c in chans},
               "summary": {"disk1_v": {"unit": "m"}, "frame3_v": {"unit": "m/s"}}}
        paths[rec] = diagnose_plots(doc, chans, fs, np.full(n, 3000.0), tmp_path)
    names = sorted(p.name for ps in paths.values() for p in ps)
    assert names == sorted(f"{r}_{k}.png" for r in "ab" for k in ("waterfall_disk1_v", "waterfall_frame3_v", "bode"))
    one = matplotlib.image.imread(tmp_path / "a_waterfall_disk1_v.png")
    bode = matplotlib.image.imread(tmp_path / "a_bode.png")
    assert bode.shape[1] > 1.8 * one.shape[1]               # a column per unit


# ---------------------------------------------------------------- rig diagnose's own output

def _pickup_with_spall(fs: float, n: int, f_r: float, order: float, rng) -> np.ndarray:
    """A casing pickup's velocity: impacts at order·f_r each ringing a 3 kHz resonance,
    over a little noise (m/s)."""
    t = np.arange(n) / fs
    x = 1e-6 * rng.standard_normal(n)
    ring = np.exp(-t[:200] * 3000.0) * np.sin(2 * np.pi * 3000.0 * t[:200])
    for t_hit in np.arange(0.0, n / fs - 0.01, 1.0 / (order * f_r)):
        i = int(t_hit * fs)
        x[i:i + 200] += 1e-4 * ring[: len(x[i:i + 200])]
    return x + 1e-3 * np.sin(2 * np.pi * f_r * t)


def test_the_envelope_spectrum_reads_a_modulation_index():
    """A 3 kHz carrier of 2 units amplitude-modulated at 100 Hz with index 0.5: its
    envelope's 100 Hz line is 0.5 · 2 = 1 unit."""
    from rig.diagnostics.dsp import envelope_spectrum

    fs, n = 25600.0, 25600
    t = np.arange(n) / fs
    x = 2.0 * (1 + 0.5 * np.cos(2 * np.pi * 100 * t)) * np.cos(2 * np.pi * 3000 * t)
    f, a = envelope_spectrum(x, fs, band_hz=(1000.0, 5000.0))
    k = int(np.argmin(abs(f - 100)))
    assert a[k] == pytest.approx(1.0, rel=0.05)
    assert np.max(a[(f > 150) & (f < 2000)]) < 0.02
    with pytest.raises(ValueError, match="band_hz"):
        envelope_spectrum(x, fs, band_hz=(1000.0, 20000.0))


def test_diagnose_shows_the_envelope_at_the_bearings_kinematic_orders():
    """Impacts at BPFO stand out of the envelope spectrum at BPFO on the pickup that has
    them (and not at BPFI); a pickup of noise shows nothing; probes (m) get no envelope."""
    from rig.config import load_config
    from rig.diagnostics.analysis import crb_defect_orders, diagnose_arrays
    from rig.diagnostics.report import format_table

    rng = np.random.default_rng(3)
    fs, n, rpm = 25600.0, 25600 * 3, 3000.0
    orders = crb_defect_orders(load_config())
    chans = {"support3_v": _pickup_with_spall(fs, n, rpm / 60, orders["bearing3"]["BPFO"], rng),
             "frame3_v": 1e-6 * rng.standard_normal(n), "disk1_v": 1e-6 * rng.standard_normal(n)}
    meta = {"units": {"support3_v": "m/s", "frame3_v": "m/s", "disk1_v": "m"}}
    doc = diagnose_arrays(chans, fs, np.full(n, rpm), None, meta, bearings=orders, workers=1)
    env = doc["envelope"]["channels"]
    assert set(env) == {"support3_v", "frame3_v"}
    assert env["support3_v"]["BPFO"]["snr_db"] > 30 and env["support3_v"]["BPFI"]["snr_db"] < 12
    assert env["support3_v"]["BPFO"]["f_hz"] == pytest.approx(orders["bearing3"]["BPFO"] * rpm / 60, abs=1.5)
    assert max(v["snr_db"] for v in env["frame3_v"].values()) < 12
    table = format_table(doc)
    assert "envelope spectrum" in table and "BPFO 5.727X" in table


def test_diagnose_prints_every_amplitude_with_its_unit_and_the_windows_it_used(tmp_path):
    """The ratio table's 1X column says µm or mm/s (never bare m next to m/s), the JSON
    gives each channel's unit, and the table names the number of windows it took."""
    import json

    from rig.diagnostics.report import command

    fs, n = 2560.0, 2560 * 3
    t = np.arange(n) / fs
    path = tmp_path / "rec.npz"
    np.savez(path, fs=fs, rpm=np.full(n, 3000.0), units=np.str_(json.dumps({"a_v": "m", "b_v": "m/s"})),
             a_v=4e-6 * np.sin(2 * np.pi * 50 * t), b_v=2e-3 * np.sin(2 * np.pi * 50 * t))
    out = tmp_path / "rec.json"
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert command({}, str(path), json_out=str(out), f_m_hz=300.0) == 0
    text = buf.getvalue()
    assert "4 µm" in text and "2 mm/s" in text, text
    assert "median over 3 windows" in text and "up to 32" not in text
    doc = json.loads(out.read_text())
    assert doc["summary"]["a_v"]["unit"] == "m" and doc["summary"]["b_v"]["unit"] == "m/s"


def test_two_json_outputs_in_one_folder_keep_their_own_images(tmp_path):
    from rig.diagnostics.report import command

    fs, n = 2560.0, 2560 * 2
    t = np.arange(n) / fs
    path = tmp_path / "rec.npz"
    np.savez(path, fs=fs, rpm=np.full(n, 3000.0), a_v=1e-6 * np.sin(2 * np.pi * 50 * t))
    for j in ("one", "two"):
        assert command({}, str(path), json_out=str(tmp_path / f"{j}.json")) == 0
    names = {p.name for p in tmp_path.glob("*.png")}
    assert {"one_bode.png", "two_bode.png", "one_waterfall_a_v.png", "two_waterfall_a_v.png"} <= names


def test_diagnose_into_a_closed_pipe_stops_quietly(tmp_path, monkeypatch, capsys):
    """`rig diagnose F | head -1`: no 'Broken pipe' error, the exit status of a command
    stopped by SIGPIPE."""
    import os

    fs, n = 2560.0, 2560 * 2
    t = np.arange(n) / fs
    path = tmp_path / "rec.npz"
    np.savez(path, fs=fs, rpm=np.full(n, 3000.0), a_v=1e-6 * np.sin(2 * np.pi * 50 * t))
    r, w = os.pipe()
    os.close(r)                                        # the reader is gone
    out = os.fdopen(w, "w", buffering=1)
    monkeypatch.setattr(sys, "stdout", out)
    try:
        assert main(["diagnose", str(path)]) == 141
    finally:
        monkeypatch.undo()
        out.close()
    assert "error" not in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_prints_the_table_rig_diagnose_reads_from_its_file(tmp_path):
    """One analysis: the ratio table `rig simulate --out F.npz` prints is the one
    `rig diagnose F.npz --f-m <frame mode> --channels <its stations>` prints."""
    out = tmp_path / "s.npz"
    sim = subprocess.run([sys.executable, "-m", "rig", "simulate", "--rpm", "5600", "--duration", "2",
                          "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert sim.returncode == 0, sim.stderr
    hint = [ln for ln in sim.stdout.splitlines() if ln.startswith("(as `rig diagnose")][0]
    argv = shlex.split(hint[len("(as `"):hint.index("` reads it")])[1:]
    diag = subprocess.run([sys.executable, "-m", "rig", *argv], capture_output=True, text=True, cwd=ROOT,
                          timeout=600)
    assert diag.returncode == 0, diag.stderr

    def table(text):
        lines = text.splitlines()
        i = next(k for k, ln in enumerate(lines) if ln.startswith("at the run's f_M"))
        return lines[i:i + 6]

    assert table(sim.stdout) == table(diag.stdout)
    assert "µm" in table(sim.stdout)[2]


HEALTHY = sorted(p for p in (ROOT / "examples" / "scenarios").glob("*.toml")
                 if '"bearing3.clearance" = 0.0' in p.read_text() and 'type = "clearance"' not in p.read_text())


def test_the_healthy_examples_are_found():
    assert {"healthy_supercritical.toml", "outer_race.toml"} <= {p.name for p in HEALTHY}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", HEALTHY, ids=lambda p: p.stem)
def test_no_healthy_example_scenario_raises_the_f_m_verdict(scenario, tmp_path):
    """A rig without clearance (some with other faults) never reports f_M ± f_r with the
    default options (the outer-race spall did at 746 / 1632 Hz, the healthy rig at
    2062 / 2155 Hz, before the run-level decision)."""
    import json

    out, js = tmp_path / "h.mcap", tmp_path / "h.json"
    r = subprocess.run([sys.executable, "-m", "rig", "simulate", "--scenario", str(scenario), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "rig", "diagnose", str(out), "--json", str(js)],
                       capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    doc = json.loads(js.read_text())
    assert doc["windows"] and all(len(ws) > 0 for ws in doc["windows"].values())
    assert sum(w["detected"] for ws in doc["windows"].values() for w in ws) == 0


@pytest.mark.slow
def test_the_outer_race_scenario_shows_bpfo_in_the_envelope_spectrum(tmp_path):
    import json

    out, js = tmp_path / "o.mcap", tmp_path / "o.json"
    scen = ROOT / "examples" / "scenarios" / "outer_race.toml"
    assert subprocess.run([sys.executable, "-m", "rig", "simulate", "--scenario", str(scen), "--out", str(out)],
                          capture_output=True, cwd=ROOT, timeout=900).returncode == 0
    assert subprocess.run([sys.executable, "-m", "rig", "diagnose", str(out), "--json", str(js)],
                          capture_output=True, cwd=ROOT, timeout=900).returncode == 0
    env = json.loads(js.read_text())["envelope"]["channels"]
    assert env["support3_v"]["BPFO"]["snr_db"] > 30
    assert (js.parent / "o_envelope_support3_v.png").is_file()


def test_a_campaign_whose_draws_leave_the_speed_range_is_refused_before_any_run(tmp_path, capsys):
    spec = tmp_path / "c.toml"
    spec.write_text('[campaign]\nname = "c"\n[[class]]\nname = "fast"\nruns = 3\n[class.profile]\n'
                    'rpm = 5600.0\nduration_s = 2.0\n[class.random]\n'
                    '"profile.rpm" = { uniform = [9000.0, 20000.0] }\n[[detector]]\nuse = "fm_sideband"\n')
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert "sim.max_rpm" in _one_line(capsys)
    assert not (tmp_path / "out" / "runs").exists()


def test_a_campaign_class_scenario_of_the_wrong_type_is_one_line(tmp_path, capsys):
    spec = tmp_path / "c.toml"
    spec.write_text('[campaign]\nname = "c"\n[[class]]\nname = "a"\nruns = 1\n[class.scenario]\nseed = 1\n'
                    '[class.profile]\nrpm = 5600.0\nduration_s = 2.0\n[[detector]]\nuse = "fm_sideband"\n')
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert "scenario must be the path of a scenario file" in _one_line(capsys)

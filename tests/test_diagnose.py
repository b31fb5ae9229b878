"""`rig diagnose`: loading NPZ/CSV, the run's f_M through a ramp that crosses an order, the
per-window decision at it, the JSON and plots, and one-line errors for bad input. (The
run-level identification on its own: tests/test_lines.py.)"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main
from rig.diagnostics import dsp
from rig.diagnostics.analysis import analyse_channel
from rig.diagnostics.detect import DetectParams
from rig.diagnostics.dsp import speed_and_angle
from rig.diagnostics.loaders import load_channels

ROOT = Path(__file__).resolve().parents[1]
FS = 4096.0
F_M = 338.0


def ramp_record(seconds=20.0, rpm=(4800.0, 6000.0), seed=0):
    """f_r 80 → 100 Hz: 4X crosses f_M = 338 Hz at 84.5 Hz (t ≈ 4.5 s). Channel 'fm' has
    harmonics and f_M with f_M ± f_r; 'harm' only harmonics; 'locked' a speed-locked
    order 3.7 with its ±1 combinations (a roller pass, say)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    t = np.arange(n) / FS
    r = np.linspace(*rpm, n)
    th = dsp.angle_from_rpm(r, FS)
    harm = sum(a * np.cos(k * th + k) for k, a in enumerate((1.0, 0.3, 0.1, 0.05, 0.03), start=1))
    ph = 2 * np.pi * F_M * t
    fm = harm + 0.4 * np.cos(ph) + 0.2 * np.cos(ph - th) + 0.25 * np.cos(ph + th)
    locked = harm + 0.4 * np.cos(3.7 * th) + 0.2 * np.cos(2.7 * th) + 0.25 * np.cos(4.7 * th)
    noise = lambda: 0.003 * rng.standard_normal(n)  # noqa: E731
    return t, r, th, {"fm": fm + noise(), "harm": harm + noise(), "locked": locked + noise()}


@pytest.fixture(scope="module")
def record():
    return ramp_record()


def test_ramp_crossing_an_order_f_m_named_ambiguous_at_the_crossing(record):
    t, r, th, ch = record
    a = analyse_channel(ch["fm"], FS, r / 60.0, th, window_s=1.0)
    assert a.f_m["f_m_hz"] == pytest.approx(F_M, abs=0.05) and a.f_m["kind"] == "stator line"
    assert len(a.windows) == 20 and a.learned_orders == ()
    for w in a.windows:
        fr_lo, fr_hi = r[int(w["t_start"] * FS)] / 60, r[int(w["t_end"] * FS) - 1] / 60
        on_order = any(n * fr_lo - 2 <= F_M <= n * fr_hi + 2 for n in (3, 4, 5))
        if w["detected"]:
            assert w["f_m_hz"] == pytest.approx(F_M, abs=0.2) and not on_order
        else:
            assert w["ambiguous"] and on_order, (w["t_start"], w["rpm"])   # never silently undecided
    assert sum(w["ambiguous"] for w in a.windows) >= 1               # the 4X crossing at t ≈ 4.5 s
    assert sum(w["detected"] for w in a.windows) >= 17
    fam = [(f["kind"], f["role"], f["slope_hz_per_hz"]) for f in a.families]
    assert ("stator line", "f_M") in [k[:2] for k in fam]
    sides = sorted(round(s) for kind, _, s in fam if kind == "sideband")   # f_M ± f_r move with speed
    assert sides == [-1, 1], fam


def test_ramp_harmonics_and_speed_locked_family_not_f_m(record):
    t, r, th, ch = record
    for name in ("harm", "locked"):
        a = analyse_channel(ch[name], FS, r / 60.0, th, window_s=1.0)
        assert len(a.windows) == 20, name
        assert a.f_m["f_m_hz"] is None, name
        assert not any(w["detected"] for w in a.windows), name
        assert all(f["kind"] in ("locked family", "sideband") or f["windows"] < 3 for f in a.families), \
            (name, [(f["kind"], f["f_hz"]) for f in a.families])


def test_slow_ramp_learns_an_unknown_speed_locked_order():
    """0.5 Hz/s: the order 3.7 family sweeps < 2 bins a window, so each window alone takes
    it for a fixed line; across the run its order stays put while its frequency moves."""
    t, r, th, ch = ramp_record(rpm=(4800.0, 5400.0))
    a = analyse_channel(ch["locked"], FS, r / 60.0, th, window_s=1.0)
    assert a.learned_orders and abs((a.learned_orders[0] + 0.3) % 1.0) < 0.01     # 2.7, 3.7 or 4.7
    assert a.f_m["f_m_hz"] is None and not any(w["detected"] for w in a.windows)
    a = analyse_channel(ch["fm"] + ch["locked"] - ch["harm"], FS, r / 60.0, th, window_s=1.0)
    assert a.f_m["f_m_hz"] == pytest.approx(F_M, abs=0.05)              # with f_M as well: f_M is found
    assert sum(w["detected"] for w in a.windows) >= 15


def _write_npz(path, record, *, keyphasor=False):
    t, r, th, ch = record
    d = {"fs": np.array(FS), **{k: v.astype(np.float32) for k, v in ch.items()}}
    if keyphasor:
        d["keyphasor"] = np.interp(2 * np.pi * np.arange(1, int(th[-1] / (2 * np.pi)) + 1), th, t)
    else:
        d["rpm"] = r
    d["bearing3_contact"] = np.zeros(len(t))          # simulator truth: not a channel
    np.savez(path, **d)
    return path


def test_load_npz_rpm_or_keyphasor_and_csv_agree(tmp_path, record):
    t, r, th, ch = record
    chans, fs, rpm, kp, meta = load_channels(_write_npz(tmp_path / "a.npz", record))
    assert set(chans) == {"fm", "harm", "locked"} and fs == FS and kp is None
    assert meta["source"] == "rig simulate" and "bearing3_contact" in meta["skipped"]
    chans2, fs2, rpm2, kp2, _ = load_channels(_write_npz(tmp_path / "b.npz", record, keyphasor=True),
                                              ["fm"])
    assert list(chans2) == ["fm"] and rpm2 is None and len(kp2) > 1000
    f_r, ang = speed_and_angle(np.arange(len(t)) / fs2, fs2, rpm2, kp2)
    mid = slice(len(t) // 10, -len(t) // 10)
    assert np.allclose(f_r[mid], r[mid] / 60, rtol=1e-3)
    csv = tmp_path / "c.csv"
    n = 2 * int(FS)
    np.savetxt(csv, np.column_stack([t[:n], r[:n], ch["fm"][:n]]), delimiter=",",
               header="time,rpm,fm", comments="")
    chans3, fs3, rpm3, _, meta3 = load_channels(csv)
    assert list(chans3) == ["fm"] and fs3 == pytest.approx(FS) and meta3["format"] == "csv"
    assert np.allclose(chans3["fm"], ch["fm"][:n])


def test_cli_json_table_and_plots(tmp_path, record, capsys):
    f = _write_npz(tmp_path / "run.npz", record)
    out = tmp_path / "diag.json"
    assert main(["diagnose", str(f), "--json", str(out), "--window", "1",
                 "--channels", "fm,harm", "--locked-orders", "none"]) == 0
    text = capsys.readouterr().out
    assert "run's f_M = 338.0 Hz: a stator line" in text and "f_M ± f_r detected in" in text
    doc = json.loads(out.read_text())
    assert set(doc["windows"]) == {"fm", "harm"}
    assert doc["f_m"]["f_m_hz"] == pytest.approx(F_M, abs=0.1) and doc["f_m"]["kind"] == "stator line"
    # the per-window decision at the run's f_M: what the headline counts, per channel
    det = {name: sum(w["detected"] for w in ws) for name, ws in doc["windows"].items()}
    assert det["fm"] >= 17 and det["harm"] == 0
    assert doc["summary"]["fm"]["windows_detected"] == det["fm"]
    assert any(f["role"] == "f_M" and f["kind"] == "stator line" for f in doc["families"])
    w = next(w for w in doc["windows"]["fm"] if w["detected"])
    assert {"t_start", "t_end", "rpm", "f_r_hz", "amp_1x", "phase_1x_deg", "f_m_hz", "amp_f_m",
            "sidebands", "detected", "ambiguous"} <= set(w)
    assert {"k", "freq_hz", "amplitude", "ratio_to_1x", "snr_db"} <= set(w["sidebands"][0])
    assert sorted(s["k"] for s in w["sidebands"]) == [-3, -2, -1, 1, 2, 3]
    s = doc["summary"]["fm"]
    assert s["f_m_found"] and abs(s["f_m_hz"] - F_M) < 0.5 and s["rpm_range"][1] > s["rpm_range"][0]
    assert not doc["summary"]["harm"]["f_m_found"]
    assert doc["summary"]["fm"]["at_f_m"]["ratio_upper"] == pytest.approx(0.25, rel=0.1)
    for png in ("diag_waterfall_fm.png", "diag_waterfall_harm.png", "diag_bode.png"):   # after the JSON
        assert (tmp_path / png).stat().st_size > 10_000


def _one_line(capsys) -> str:
    """The error line (a warning about the file may come before it, one line too)."""
    err = "".join(ln for ln in capsys.readouterr().err.splitlines(True) if not ln.startswith("rig: warning: "))
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.fixture
def files(tmp_path, record):
    good = _write_npz(tmp_path / "good.npz", record)
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    (tmp_path / "notime.csv").write_text("t,rpm,x\n0,100,1\n1,100,2\n")
    np.savez(tmp_path / "nospeed.npz", fs=np.array(100.0), x=np.zeros(100))
    (tmp_path / "run.mcap").write_bytes(b"\x89MCAP0\r\n")
    return tmp_path, good


@pytest.mark.parametrize("argv, needle", [
    (["missing.npz"], "missing.npz"),
    (["notes.txt"], "notes.txt"),
    (["broken.npz"], "broken.npz"),
    (["notime.csv"], "'time'"),
    (["good.npz", "--channels", "fm,nope"], "'nope'"),
    (["good.npz", "--window", "50"], "longer than the data"),
    (["good.npz", "--window", "-1"], "--window"),
    (["good.npz", "--band", "500"], "--band"),
    (["good.npz", "--band", "500:100"], "--band"),
    (["good.npz", "--locked-orders", "a,b"], "--locked-orders"),
    (["good.npz", "--pfa", "2"], "--pfa"),
    (["good.npz", "--f-m", "-3"], "--f-m"),
    (["good.npz", "--json", "no/such/dir/x.json"], "--json"),
    (["nospeed.npz"], "nospeed.npz"),
    (["run.mcap"], "run.mcap"),
])
def test_bad_input_one_line_exit_2(files, argv, needle, capsys, monkeypatch):
    tmp, _ = files
    monkeypatch.chdir(tmp)
    assert main(["diagnose", *argv]) == 2
    assert needle in _one_line(capsys)


def test_subprocess_no_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rig", "diagnose", str(tmp_path / "gone.csv")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == f"rig: error: FILE: cannot read '{tmp_path / 'gone.csv'}': no such file"


def test_params_reach_the_detector(tmp_path, record):
    from rig.diagnostics.analysis import diagnose_file

    f = _write_npz(tmp_path / "run.npz", record)
    doc = diagnose_file(f, channels=["fm"], params=DetectParams(band_hz=(100.0, 200.0)))
    assert not doc["summary"]["fm"]["f_m_found"]


def test_probe_pairs_and_precession():
    from rig.diagnostics.analysis import precession_at, probe_pairs

    assert probe_pairs(["disk1_v", "disk1_h", "frame3_y", "frame3_z", "frame3_y_vel", "frame3_z_vel", "x"]) == [
        ("disk1_v", "disk1_h"), ("frame3_y", "frame3_z"), ("frame3_y_vel", "frame3_z_vel")]
    t = np.arange(int(2 * FS)) / FS
    th = 2 * np.pi * 50.0 * t
    ph = 2 * np.pi * F_M * t
    v = np.cos(th) + 0.2 * np.cos(ph)                  # 1X forward circle, f_M backward circle
    h = np.sin(th) - 0.2 * np.sin(ph)
    ws = [{"t_start": 0.0, "t_end": 1.0, "f_r_hz": 50.0}, {"t_start": 1.0, "t_end": 2.0, "f_r_hz": 50.0}]
    p = precession_at(v, h, FS, ws, F_M)
    assert p["forward_1x"] == pytest.approx(1.0, rel=1e-3) and p["reverse_1x"] < 1e-3
    assert p["reverse_f_m"] == pytest.approx(0.2, rel=1e-3) and p["forward_f_m"] < 1e-3


def _write_mcap(path, record, *, model=None, block=1024):
    """Channel 'fm' of the record as our MCAP log: sample blocks, speed readings, the rig's
    meta (with the model's frame mode when given)."""
    import json as _json

    from replay.writer import LogWriter
    from rig.bus import wire
    from rig import wire_pb2 as pb

    t, r, th, ch = record
    cal_doc = {"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 1.0, "volts_per_count": 1e-6}
    cal = wire.calibration_message(cal_doc)
    meta = {"rig_id": '"v"', "calibration": _json.dumps({"fm": cal_doc})}
    if model is not None:
        meta["model"] = _json.dumps(model)
    start = 1_700_000_000_000_000_000
    with LogWriter(path, metadata={"rig/v/meta": meta}) as w:
        for i in range(len(t) // block):
            t0 = start + int(round(i * block / FS * 1e9))
            counts = np.round(ch["fm"][i * block:(i + 1) * block] / 1e-6).astype(np.int32)
            w.write_outgoing(wire.Outgoing("rig/v/sensor/fm", "rig.v1.SampleBlock",
                                           wire.sample_block("fm", cal, t0, FS, i, counts), t0, i))
            tm = t0 + int(round(block / 2 / FS * 1e9))
            w.write_outgoing(wire.Outgoing("rig/v/speed", "rig.v1.Speed", pb.Speed(
                t_ns=tm, rpm=float(r[i * block + block // 2]), sequence=i).SerializeToString(), tm, i))
    return path


def test_mcap_shows_the_models_frame_mode_beside_the_finding(tmp_path, record, capsys):
    """Our MCAP's meta may carry the rig model's frame mode (rig.source.simulated: `rig modal`'s
    stator mode): `rig diagnose` shows it beside the run's f_M, and finds the same f_M
    without it."""
    with_model = _write_mcap(tmp_path / "m.mcap", record, model={"frame_mode_hz": 337.6})
    without = _write_mcap(tmp_path / "n.mcap", record)
    out = tmp_path / "m.json"
    assert main(["diagnose", str(with_model), "--json", str(out), "--locked-orders", "none"]) == 0
    text = capsys.readouterr().out
    assert "the rig's linear model: frame mode 337.6 Hz" in text
    doc = json.loads(out.read_text())
    assert doc["f_m"]["model_frame_mode_hz"] == 337.6
    assert doc["f_m"]["f_m_hz"] == pytest.approx(F_M, abs=0.1) and doc["f_m"]["kind"] == "stator line"
    out2 = tmp_path / "n.json"
    assert main(["diagnose", str(without), "--json", str(out2), "--locked-orders", "none"]) == 0
    doc2 = json.loads(out2.read_text())
    assert doc2["f_m"]["model_frame_mode_hz"] is None and doc2["f_m"]["f_m_hz"] == doc["f_m"]["f_m_hz"]
    assert [w["detected"] for w in doc2["windows"]["fm"]] == [w["detected"] for w in doc["windows"]["fm"]]

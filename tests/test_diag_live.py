"""Live diagnostics: blocks in, reports out at the hop rate, f_M found and decided by the
same run-level rule as `rig diagnose` (the two agree on a ramp), harmonics never called
f_M, bad payloads skipped."""

import numpy as np
import pytest

from rig.bus import wire
from rig import wire_pb2 as pb
from rig.diagnostics.detect import DetectParams
from rig.diagnostics.live import LiveAnalyzer

FS = 25600.0
CAL = wire.calibration_message({"quantity": "velocity", "unit": "m/s", "sensitivity_v_per_unit": 1.0,
                                "volts_per_count": 1e-7})


def _stream(x, f_r_hz, block=1024, channel="frame3_v", start_ns=10**18):
    """The bus messages of a signal x (m/s) with speed readings (f_r_hz: a number, or one
    per sample), in 40 ms blocks."""
    out = []
    f_r = np.broadcast_to(np.asarray(f_r_hz, float), (len(x),))
    for i in range(len(x) // block):
        t0 = start_ns + int(round(i * block / FS * 1e9))
        counts = np.round(x[i * block:(i + 1) * block] / 1e-7).astype(np.int32)
        mid = i * block + block // 2
        out.append(("rig/v/speed", "rig.v1.Speed",
                    pb.Speed(t_ns=t0 + int(round(block / 2 / FS * 1e9)), rpm=60.0 * f_r[mid],
                             sequence=i).SerializeToString()))
        out.append((f"rig/v/sensor/{channel}", "rig.v1.SampleBlock",
                    wire.sample_block(channel, CAL, t0, FS, i, counts)))
    return out


def _signal(f_r, f_m, seconds=4.0, sideband=0.3, seed=1):
    t = np.arange(int(seconds * FS)) / FS
    rng = np.random.default_rng(seed)
    x = 1e-3 * np.sin(2 * np.pi * f_r * t)                                     # 1X
    x += 1e-3 * 0.8 * (1 + 2 * sideband * np.cos(2 * np.pi * f_r * t)) * np.sin(2 * np.pi * f_m * t)
    return x + 2e-5 * rng.standard_normal(len(t))


def _run(msgs, **kw):
    a = LiveAnalyzer(window_s=1.0, hop_s=0.5, rig_id="v", **kw)
    reps = [r for m in msgs for r in a.feed(*m)]
    return a, reps


def test_reports_at_the_hop_rate_find_f_m_and_its_sidebands():
    """At constant speed no line can be confirmed as a stator line: decided at the f_M given
    (the stator mode of `rig modal`, say); without it nothing is decided."""
    _, reps = _run(_stream(_signal(93.3, 337.6), 93.3))
    assert len(reps) == 7 and not any(r.detected for r in reps)
    a, reps = _run(_stream(_signal(93.3, 337.6), 93.3), f_m_hz=337.6)
    assert len(reps) == 7                                  # windows ending at 1.0, 1.5, ... 4.0 s
    assert np.allclose(np.diff([r.t_end_ns for r in reps]) / 1e9, 0.5, atol=0.041)
    assert all(r.detected and not r.ambiguous for r in reps)
    assert all(abs(r.f_m_hz - 337.6) < 0.2 for r in reps)
    for r in reps:
        sb = {s.k: s for s in r.sidebands}
        assert abs(sb[-1].freq_hz - (337.6 - 93.3)) < 0.3 and abs(sb[1].freq_hz - (337.6 + 93.3)) < 0.3
        assert sb[1].ratio_to_1x == pytest.approx(0.24, rel=0.15)   # 0.8 · 0.3 of 1X
        assert r.unit == "m/s" and r.amp_1x == pytest.approx(1e-3, rel=0.02)
    assert reps[0].channel == "frame3_v" and [r.sequence for r in reps] == list(range(7))
    assert a.topic("frame3_v") == "rig/v/diag/frame3_v"


def test_harmonics_only_never_trigger():
    t = np.arange(int(4 * FS)) / FS
    x = sum(1e-3 / n * np.sin(2 * np.pi * n * 93.3 * t + n) for n in range(1, 9))
    x += 2e-5 * np.random.default_rng(2).standard_normal(len(t))
    _, reps = _run(_stream(x, 93.3))
    assert reps and not any(r.detected for r in reps)


def test_roller_pass_lines_are_speed_locked_not_f_m():
    """A line at the CRB's roller-pass order with its 1X sidebands is not the stator mode."""
    order = 5.727
    _, reps = _run(_stream(_signal(93.3, order * 93.3), 93.3),
                   params=DetectParams(locked_orders=(order,)))
    assert reps and not any(r.detected for r in reps)


def test_garbage_and_foreign_topics_are_counted_and_skipped():
    a = LiveAnalyzer(rig_id="v")
    assert a.feed("rig/v/sensor/x", "rig.v1.SampleBlock", b"\xff\xff\xff") == []
    assert a.feed("rig/v/sensor/x", None, b"abc") == []
    assert a.feed("rig/v/speed", "rig.v1.SampleBlock", b"") == []     # schema not the topic's
    assert a.skipped == 3


def test_a_gap_restarts_the_window_instead_of_splicing():
    msgs = _stream(_signal(93.3, 337.6, seconds=3.0), 93.3)
    del msgs[2 * 30:2 * 31]                                # one block lost at 1.2 s
    _, reps = _run(msgs)
    # the first full window after the gap ends ≥ 1 s after the gap
    assert reps[0].t_end_ns - 10**18 == pytest.approx(1.0e9, abs=0.05e9)
    later = reps[1:]
    assert len(later) >= 2 and all(r.t_start_ns - 10**18 >= 1.2e9 for r in later)


def test_alarm_needs_two_detected_windows_in_a_row_and_six_clear_ones_to_reset():
    from rig.diagnostics.live import Alarm

    a = Alarm(on_after=2, off_after=6)
    flips = [True, False, True, False, True, True]            # a decision flipping near threshold
    assert [a.update(d) for d in flips] == [None] * 5 + ["raised"]
    assert [a.update(d) for d in [False] * 5 + [True]] == [None] * 6   # a clear run broken: still up
    assert [a.update(d) for d in [False] * 6] == [None] * 5 + ["cleared"]
    assert not a.active


def test_live_and_offline_decide_the_same_windows_of_a_ramp():
    """A 16 s ramp 4000 → 6400 rpm with 1X–4X and a stator line at 337.6 Hz with f_M ± f_r:
    the live analyser (past windows only) and `rig diagnose`'s analysis (the whole run)
    name the same f_M and decide the same 1 s windows alike once the line has been
    followed over a few seconds of speed change."""
    from rig.diagnostics import dsp
    from rig.diagnostics.analysis import analyse_channel

    n = int(16 * FS)
    t = np.arange(n) / FS
    f_r = np.linspace(4000.0, 6400.0, n) / 60.0
    th = dsp.angle_from_rpm(60.0 * f_r, FS)
    rng = np.random.default_rng(5)
    x = 1e-3 * (np.cos(th) + 0.05 * np.cos(2 * th + 1) + 0.02 * np.cos(3 * th + 2) + 0.02 * np.cos(4 * th + 3))
    ph = 2 * np.pi * 337.6 * t
    x += 2e-5 * np.cos(ph) + 8e-6 * np.cos(ph - th) + 9e-6 * np.cos(ph + th)
    x += 2e-7 * rng.standard_normal(n)
    off = analyse_channel(x, FS, f_r, th)
    assert off.f_m["f_m_hz"] == pytest.approx(337.6, abs=0.1) and off.f_m["kind"] == "stator line"
    _, reps = _run(_stream(x, f_r))
    live = {round((r.t_end_ns - 10**18) / 1e9, 3): r for r in reps}
    pairs = [(w, live.get(round(w["t_end"], 3))) for w in off.windows if w["t_start"] >= 6.0]
    assert len(pairs) == 10 and all(r is not None for _, r in pairs)
    assert sum(w["detected"] for w, _ in pairs) >= 8
    assert all(abs(r.f_m_hz - 337.6) < 0.5 for _, r in pairs if r.has_f_m)
    same = sum(w["detected"] == r.detected and w["ambiguous"] == r.ambiguous for w, r in pairs)
    assert same >= 9, [(w["t_end"], w["detected"], r.detected, w["ambiguous"], r.ambiguous) for w, r in pairs]

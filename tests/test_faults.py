"""Faults in the physics (sim.faults): each one's signature comes out of the model's forces,
stiffnesses and contacts. Short steady runs (0.5 s settle + 1–2 s); the baselines run with
zero clearance at the 3# CRB, so the healthy response is periodic and each signature
stands alone."""

import copy

import numpy as np
import pytest
import scipy.linalg as sla

from rig.config import load_config
from sim import faults as F
from sim.model import build_model
from sim.simulate import Profile, Simulator

FS = 25600.0
QUIET = ["bearing3.clearance=0"]


def _run(faults, rpm, *, sets=QUIET, duration=1.0, settle=0.5):
    cfg = F.apply_to_config(load_config(sets=list(sets)), faults)
    sim = Simulator(cfg)
    sched = F.FaultSchedule(sim, faults) if faults else None
    parts = list(sim.stream(Profile.constant(rpm, duration), block=1024, settle=settle, faults=sched))
    out = {k: np.concatenate([p.y[k] for p in parts]) for k in parts[0].y}
    out.update({k + "_vel": np.concatenate([p.v[k] for p in parts]) for k in parts[0].v})
    out["rub_steps"] = sum(p.stats["rub_steps"] for p in parts)
    out["n"] = sum(len(p.t) for p in parts)
    return out


def _amp(x, f_hz, fs=FS):
    """Peak amplitude of the component at f_hz (Hann, demodulated: exact for a line)."""
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(len(x))
    t = np.arange(len(x)) / fs
    return 2.0 * abs(np.sum(x * w * np.exp(-2j * np.pi * f_hz * t))) / w.sum()


def _spectrum(x, fs=FS):
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(len(x))
    return np.fft.rfftfreq(len(x), 1 / fs), np.abs(np.fft.rfft(x * w)) * 2 / w.sum()


def test_no_active_fault_is_the_healthy_rig_bit_for_bit():
    cfg = load_config()
    sim = Simulator(cfg)
    p = Profile.ramp(5000.0, 5600.0, 0.2)
    whole = sim.run(p, settle=0.05)
    late = F.FaultSchedule(sim, [F.Rub(onset_s=9.0), F.Misalignment(onset_s=9.0), F.OuterRace(onset_s=9.0),
                                 F.FrameCrack(onset_s=9.0), F.Unbalance(onset_s=9.0)])
    parts = list(sim.stream(p, block=1024, settle=0.05, faults=late))
    for lab in whole.y:
        np.testing.assert_array_equal(np.concatenate([b.y[lab] for b in parts]), whole.y[lab])
    assert whole.contact.any()


def test_misalignment_raises_2x():
    rpm = 3000.0
    fr = rpm / 60.0
    healthy = _run([], rpm)
    mis = _run([F.Misalignment(offset_m=1e-4)], rpm)
    for st in ("disk1_y", "disk2_y"):
        a1, a2 = _amp(healthy[st], fr), _amp(healthy[st], 2 * fr)
        b1, b2 = _amp(mis[st], fr), _amp(mis[st], 2 * fr)
        print(f"{st}: 1X {a1 * 1e6:.3f} → {b1 * 1e6:.3f} µm, 2X {a2 * 1e6:.4f} → {b2 * 1e6:.3f} µm")
        assert b2 > 50 * a2                       # the 2X appears
        assert b2 > 0.2 * b1                      # and is of the order of 1X


def _whirl_bands_hz(rpm: float, station: str, k_contact: float, whirl: str) -> list[tuple[float, float]]:
    """Each of the first three rotor modes of ``whirl`` ("F" or "B") at ``rpm``, its
    frequency from free (no contact) to the seal in full contact at ``station``
    (``k_contact`` on both translations): where a rub that touches part of the time can make
    the rotor whirl."""
    from sim import modal

    m0 = build_model(load_config(sets=QUIET))
    iy, iz = (int(i) for i in m0.stations[station])
    freqs = []
    for k in (0.0, k_contact):
        m = copy.copy(m0)
        m.K_crb_linear = m0.K_crb_linear.copy()
        m.K_crb_linear[iy, iy] += k
        m.K_crb_linear[iz, iz] += k
        md = modal.modes(m, rpm, fmax_hz=400.0)
        freqs.append([f for f, w in zip(md.frequencies_hz, md.whirl) if w == whirl][:3])
    return [(float(lo), float(hi)) for lo, hi in zip(*freqs)]


def _largest_whirl_line(y, z, lo_hz, hi_hz, fs=FS):
    """The largest line of the full (two-sided) spectrum of y + iz with lo < |f| < hi:
    (|f|, "F" or "B", its amplitude, the amplitude of the same frequency whirling the other way)."""
    c = (np.asarray(y) - np.mean(y)) + 1j * (np.asarray(z) - np.mean(z))
    w = np.hanning(len(c))
    spec = np.abs(np.fft.fft(c * w)) / w.sum()
    f = np.fft.fftfreq(len(c), 1 / fs)
    band = (np.abs(f) > lo_hz) & (np.abs(f) < hi_hz)
    i = int(np.argmax(np.where(band, spec, 0.0)))
    j = int(np.argmin(np.abs(f + f[i])))
    return abs(float(f[i])), ("F" if f[i] > 0 else "B"), float(spec[i]), float(spec[j])


@pytest.mark.parametrize("rpm", [6400.0, 6800.0])
def test_rub_gives_harmonics_and_sub_synchronous_whirl(rpm):
    """6400 and 6800 rpm (the rub scenario's speeds, about twice the first critical): the
    partial rub of Disk 2 on an offset seal clips the orbit once per turn (2X, 3X and a ½X
    line, none of them in the healthy rig) and throws the rotor into a sub-synchronous
    backward whirl (the friction drags the contact point against the rotation) on a backward
    mode stiffened by the seal; the orbit stays bounded. Which mode is not robust (the
    motion is multistable: 46, 68 or 101 Hz with the settle time and the libraries'
    rounding), so the test asks for the band of any of the first three."""
    fr = rpm / 60.0
    healthy = _run([], rpm, duration=1.5)
    rub_fault = F.Rub(station="disk2")
    rub = _run([rub_fault], rpm, duration=1.5)
    frac = rub["rub_steps"] / rub["n"]
    assert 0.05 < frac < 0.95                      # a partial rub
    x0, x1 = healthy["disk2_y"][-25600:], rub["disk2_y"][-25600:]
    early, late = np.ptp(rub["disk2_y"][:12800]), np.ptp(x1[-12800:])
    assert late < 3 * early and late < 2e-4, (early, late)     # bounded: no whip
    for k in (2, 3, 0.5):
        print(f"{k}X: {_amp(x0, k * fr) * 1e6:.4f} → {_amp(x1, k * fr) * 1e6:.4f} µm")
        assert _amp(x1, k * fr) > 10 * _amp(x0, k * fr) + 1e-9
    f_sub, whirl, a_sub, a_other = _largest_whirl_line(rub["disk2_y"][-25600:], rub["disk2_z"][-25600:],
                                                       5.0, fr - 3.0)
    a_sub_healthy = _largest_whirl_line(x0, healthy["disk2_z"][-25600:], 5.0, fr - 3.0)[2]
    bands = _whirl_bands_hz(rpm, "disk2", rub_fault.stiffness_n_m, "B")
    print(f"largest sub-synchronous line {f_sub:.1f} Hz {whirl} ({a_sub / a_other:.0f}× the other way, "
          f"{a_sub / a_sub_healthy:.0f}× the healthy rig's largest); backward modes free → in full "
          f"contact {[(round(lo, 1), round(hi, 1)) for lo, hi in bands]} Hz; "
          f"rub {100 * frac:.0f} % of the time; p-p {early * 1e6:.0f} → {late * 1e6:.0f} µm")
    assert a_sub > 10 * a_sub_healthy
    assert whirl == "B" and a_sub > 3 * a_other, (whirl, a_sub, a_other)
    assert any(lo - 1.0 <= f_sub <= hi + 1.0 for lo, hi in bands), (f_sub, bands)


def test_a_rub_that_whips_is_refused_saying_where_and_when(tmp_path, capsys):
    """Above a few per cent of friction in full contact the rub feeds a backward whirl that
    a penalty contact does not bound (dry whip): the run stops with one line, exit 2, and
    no file, rather than write metres of displacement."""
    from rig.cli import main
    from sim.simulate import Diverged

    with pytest.raises(Diverged, match=r"diverged at t = [0-9.]+ s: (disk1|disk2|support\d|frame3) is"):
        _run([F.Rub(station="disk2", friction=0.3)], 7800.0, duration=1.0)
    sc = tmp_path / "whip.toml"
    sc.write_text('[profile]\nrpm = 7800.0\nduration_s = 1.0\n[config]\n"bearing3.clearance" = 0.0\n'
                  '[[fault]]\ntype = "rub"\nstation = "disk2"\nfriction = 0.3\n')
    out = tmp_path / "whip.npz"
    assert main(["simulate", "--scenario", str(sc), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("rig: error: the simulation diverged") and "Traceback" not in "".join(err)
    assert not out.exists()


def test_frame_crack_lowers_f_m():
    """The paper's clearance rig at 5600 rpm: the f_M line at frame3 falls as √scale."""
    def f_m(faults):
        # the contact excites the frame mode broadband: a hump over 330–350 Hz whose highest
        # 1 Hz bin wanders from run to run (or is the locked roller-pass line Z f_c − 2 f_r =
        # 347.8 Hz beside it); the hump's power-weighted centre (1 s spectra averaged over
        # 2 s, ±25 Hz around the highest bin) is the mode's frequency
        r = _run(faults, 5600.0, sets=(), duration=2.0, settle=1.0)
        x, n = r["frame3_y"], int(FS)
        f = _spectrum(x[:n])[0]
        p = np.mean([_spectrum(x[i:i + n])[1] ** 2 for i in range(0, len(x) - n + 1, n)], axis=0)
        sel = (f > 200) & (f < 450)
        f_top = f[sel][np.argmax(p[sel])]
        hump = np.abs(f - f_top) <= 25.0
        return float(np.sum(f[hump] * p[hump]) / np.sum(p[hump]))
    f0 = f_m([])
    built = f_m([F.FrameCrack(stiffness_scale=0.7)])
    later = f_m([F.FrameCrack(stiffness_scale=0.7, onset_s=0.04)])
    print(f"f_M {f0:.0f} Hz → {built:.0f} Hz (crack built in), {later:.0f} Hz (from 0.04 s)")
    for f in (built, later):
        assert f / f0 == pytest.approx(np.sqrt(0.7), abs=0.03)


@pytest.mark.parametrize("fault, rtol", [(F.FrameCrack(stiffness_scale=0.8), 1e-4),
                                         (F.FrameCrack(stiffness_scale=0.5), 1e-3),
                                         (F.SupportLooseness(stiffness_scale=0.3), 1e-2)])
def test_stiffness_fault_added_on_the_healthy_basis_matches_a_rebuilt_model(fault, rtol):
    """ΔK of a fault appearing mid-run enters as Tᵀ ΔK T on the healthy reduction basis:
    the modes below 450 Hz (linearised CRB) agree with the rebuilt, re-reduced model (measured
    3·10⁻⁵, 3·10⁻⁴ and 6·10⁻³ at most: a Ritz estimate, from above)."""
    cfg = load_config()
    sim = Simulator(cfg)
    p = F.FaultSchedule(sim, [F.__dict__[type(fault).__name__](**{**fault.__dict__, "onset_s": 1.0})])(2.0)
    cfg2 = copy.deepcopy(cfg)
    fault.modify(cfg2)
    sim2 = Simulator(cfg2)

    def freqs(s, K):
        T = s.red.T
        Kc = T.T @ (s.model.K_crb_linear - s.model.K) @ T
        w2 = sla.eigh(K + Kc, s.red.M, eigvals_only=True)
        f = np.sqrt(np.abs(w2)) / (2 * np.pi)
        return f[f < 450]
    a, b = freqs(sim, p.K), freqs(sim2, sim2.red.K)
    assert len(a) == len(b)
    np.testing.assert_allclose(a, b, rtol=rtol)
    dK = p.K - sim.red.K
    np.testing.assert_allclose(p.C - sim.red.C, sim.model.rayleigh[1] * dK,
                               atol=1e-9 * sim.model.rayleigh[1] * np.abs(dK).max())


def test_unbalance_step_moves_the_1x_vector():
    """On a linear rig (3# bearing linear, Disk 2's unbalance alone) the 1X change is the
    response to the added unbalance: twice the configured 20 g·mm, 90° ahead."""
    rpm = 5600.0
    fr = rpm / 60.0
    r = _run([F.Unbalance(disk="disk2", added_kgm=4e-5, added_phase_deg=90.0, onset_s=0.5)], rpm,
             sets=['support3.bearing="linear"', "unbalance.disk1=0"], duration=1.0)
    x = r["disk2_y"]
    t = np.arange(len(x)) / FS
    def vec(seg):
        xs, ts = x[seg] - x[seg].mean(), t[seg]
        return 2 * np.mean(xs * np.exp(-2j * np.pi * fr * ts))
    before = vec(slice(0, 12800 - 1024))
    after = vec(slice(12800 + 2560, 25600))
    # linear rotor: the change is the response to the added unbalance alone, which has the
    # configured 20 g·mm's response ×2 turned by 90°
    ratio = (after - before) / before
    print(f"1X {abs(before) * 1e6:.2f} → {abs(after) * 1e6:.2f} µm, change/before = {ratio:.3f}")
    assert abs(ratio) == pytest.approx(2.0, rel=0.05)   # the step's transient still rings
    assert np.degrees(np.angle(ratio)) == pytest.approx(90.0, abs=3.0)


def test_clearance_grows_block_by_block():
    cfg = load_config(sets=QUIET)
    sim = Simulator(cfg)
    f = F.Clearance(onset_s=0.2, clearance_m=5e-5, growth_m_per_s=1e-5)
    sched = F.FaultSchedule(sim, [f])
    assert sched(0.16).clearance == 0.0
    assert sched(0.2).clearance == pytest.approx(5e-5)
    assert sched(1.2).clearance == pytest.approx(6e-5)


def test_fault_tables_are_checked():
    with pytest.raises(ValueError, match="clearance_m"):
        F.fault_from_dict({"type": "clearance", "clearance_m": -1.0})
    with pytest.raises(ValueError, match="unknown key 'clearence_m'"):
        F.fault_from_dict({"type": "clearance", "clearence_m": 1e-4})
    with pytest.raises(ValueError, match="fault type"):
        F.fault_from_dict({"type": "crack"})
    with pytest.raises(ValueError, match="disk"):
        F.FaultSchedule(Simulator(load_config()), [F.Unbalance(disk="disk9")])


"""Scenario files: the library parses, bad files stop with one line, and a scenario's run
carries its fault labels on rig/<id>/truth (MCAP) with onsets quantized to the block."""

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig import wire_pb2 as pb
from rig.cli import main
from rig.config import load_config
from rig.source.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = sorted((ROOT / "examples" / "scenarios").glob("*.toml"))


def test_the_library_parses_and_builds_its_rigs():
    assert len(LIBRARY) >= 10
    cfg = load_config()
    types = set()
    for p in LIBRARY:
        sc = load_scenario(p)
        rig = sc.rig_config(cfg)
        prof = sc.speed_profile(rig)
        assert prof.t[0] == 0 and prof.t[-1] > 0, p
        types |= {f.TYPE for f in sc.faults}
    assert types >= {"clearance", "unbalance", "misalignment", "rub", "support_looseness", "frame_crack",
                     "outer_race", "probe_saturation", "dropout", "noise_burst", "keyphasor_miss"}


def test_built_in_faults_change_the_rig_and_later_ones_do_not():
    doc = {"profile": {"rpm": 3000.0, "duration_s": 1.0}, "noise": {"scale": 2.0}, "scenario": {"seed": 9},
           "config": {"bearing3": {"clearance": 0.0}},
           "fault": [{"type": "frame_crack", "stiffness_scale": 0.8},
                     {"type": "support_looseness", "onset_s": 1.0, "stiffness_scale": 0.5}]}
    cfg = load_config()
    rig = parse_scenario(doc).rig_config(cfg)
    assert rig["stator"]["frame3"]["stiffness_scale"] == pytest.approx(0.8)
    assert rig["support3"]["stiffness"] == cfg["support3"]["stiffness"]
    assert rig["bearing3"]["clearance"] == 0.0
    assert rig["daq"]["seed"] == 9
    assert rig["daq"]["pickup_noise_floor"] == pytest.approx(2 * cfg["daq"]["pickup_noise_floor"])


@pytest.mark.parametrize("text, needle", [
    ("[profile]\nrpm = 3000.0\n", "profile.duration_s"),
    ("[profile]\nrpm = 3000.0\nduration_s = 1.0\n[[fault]]\ntype = \"crack\"\n", "fault[0]"),
    ("[profile]\nrpm = 3000.0\nduration_s = 1.0\n[[fault]]\ntype = \"rub\"\nclearence_m = 1e-5\n",
     "clearence_m"),
    ("[profile]\nrpm = 3000.0\nduration_s = 1.0\n[[fault]]\ntype = \"clearance\"\nclearance_m = -1.0\n",
     "clearance_m"),
    ("[profile]\nrpm = 3000.0\nduration_s = 1.0\n[config]\n\"bearing3.clearence\" = 0.0\n", "bearing3.clearence"),
    ("[profile]\nramp = [1000.0]\nduration_s = 1.0\n", "profile.ramp"),
    ("[profil]\nrpm = 1.0\n", "[profil]"),
    ("[profile\n", "invalid TOML"),
])
def test_a_bad_scenario_stops_with_one_line(tmp_path, capsys, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["simulate", "--scenario", str(f), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1 and needle in err, err


def test_simulate_scenario_to_mcap_carries_fault_labels(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("""
[scenario]
seed = 5
[profile]
rpm = 5600.0
duration_s = 0.5
settle_s = 0.1
[config]
"bearing3.clearance" = 0.0
[[fault]]
type = "clearance"
onset_s = 0.21
clearance_m = 5.0e-5
growth_m_per_s = 1.0e-4
[[fault]]
type = "dropout"
channels = ["frame3_h"]
probability = 1.0
onset_s = 0.3
duration_s = 0.1
""")
    out = tmp_path / "s.mcap"
    assert main(["simulate", "--scenario", str(f), "--out", str(out)]) == 0
    truth, seqs, start = [], [], None
    with open(out, "rb") as fh:
        for _s, ch, msg in make_reader(fh).iter_messages():
            if ch.topic == "rig/virtual/truth":
                truth.append(pb.GroundTruth.FromString(msg.data))
            elif ch.topic == "rig/virtual/sensor/frame3_h":
                seqs.append(msg.sequence)
    start = truth[0].t0_ns - int(round(1e9 / 25600))        # the first block's samples start one step in
    lab = [[(x.name, x.active) for x in g.faults] for g in truth]
    on = [g.faults[0].onset_ns - start for g in truth]
    assert set(on) == {240_000_000}                          # 0.21 s → the block starting at 0.24 s
    act = [g.faults[0].active for g in truth]
    assert act.index(True) == 6 and all(act[6:]) and not any(act[:6])
    clr = np.array([g.clearance_m for g in truth])
    assert np.all(clr[:6] == 0) and clr[6] == pytest.approx(5e-5 + 1e-4 * 0.03)   # grown since 0.21 s
    np.testing.assert_allclose(np.diff(clr[6:]), 1e-4 * 0.04, rtol=1e-6)   # wear, block by block
    assert lab[0][1] == ("dropout", False)
    # the lost frame3_h blocks: gaps in its sequence, and not sent
    assert len(seqs) < len(truth) and seqs == sorted(seqs) and seqs[-1] == len(truth) - 1


def test_simulate_scenario_to_npz(tmp_path):
    f = ROOT / "examples" / "scenarios" / "misalignment.toml"
    out = tmp_path / "m.npz"
    assert main(["simulate", "--scenario", str(f), "--duration", "0.3", "--set", "sim.settle=0.1",
                 "--out", str(out)]) == 0
    z = np.load(out, allow_pickle=False)
    assert len(z["t"]) == int(0.3 * 25600) and "disk1_y" in z and "scenario" in z


def test_a_plain_run_is_a_scenario_without_faults(tmp_path, capsys, monkeypatch):
    """``rig simulate --rpm`` and a fault-free scenario of the same run go through the one
    NPZ writer: the same file (the keys in order, every array bit for bit, through contact
    events; the scenario's document besides) and the same summary."""
    import json
    import re

    from rig.cli import commands

    plans, write = [], commands.simulate_to_npz
    monkeypatch.setattr(commands, "simulate_to_npz", lambda plan, out, **kw: plans.append(plan) or write(plan, out, **kw))
    sc = tmp_path / "plain.toml"
    sc.write_text("[profile]\nrpm = 5600.0\nduration_s = 0.3\nsettle_s = 0.1\n")
    plain, scen = tmp_path / "plain.npz", tmp_path / "scenario.npz"
    assert main(["simulate", "--rpm", "5600", "--duration", "0.3", "--set", "sim.settle=0.1", "--out", str(plain)]) == 0
    said_plain = capsys.readouterr().out
    assert main(["simulate", "--scenario", str(sc), "--out", str(scen)]) == 0
    said_scen = capsys.readouterr().out
    assert [p.scenario is None for p in plans] == [True, False]
    a, b = np.load(plain, allow_pickle=False), np.load(scen, allow_pickle=False)
    assert a.files + ["scenario"] == b.files
    for k in a.files:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    assert a["bearing3_contact"].any() and not a["bearing3_contact"].all()
    assert json.loads(str(b["scenario"]))["faults"] == []

    def words(said: str) -> str:                       # wall times and the file's name aside
        said = re.sub(r"in [0-9.]+ s \([0-9.]+x real time\)|built in [0-9.]+ s", "", said)
        return said.replace(str(plain), "F").replace(str(scen), "F")

    first, _, rest = said_scen.partition("\n")
    assert first == "scenario 'plain': no faults" and words(rest) == words(said_plain)
    assert "contact events" in said_plain

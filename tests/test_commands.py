"""`rig modal` and `rig simulate` from the command line (in-process)."""

import json

import numpy as np
import pytest

from rig.cli import main


def test_modal_json_and_plot(tmp_path, capsys):
    js, png = tmp_path / "m.json", tmp_path / "c.png"
    assert main(["modal", "--json", str(js), "--plot", str(png)]) == 0
    doc = json.loads(js.read_text())
    assert set(doc) >= {"critical_speeds_rpm", "stator_mode_hz", "campbell"}
    c = doc["campbell"]
    assert len(c["speeds_rpm"]) == len(c["frequencies_hz"]) == len(c["whirl"])
    assert {"F", "B"} <= {w for row in c["whirl"][1:] for w in row}
    assert abs(doc["stator_mode_hz"] - 337.6) < 3.4
    assert png.stat().st_size > 10_000
    assert "critical speeds" in capsys.readouterr().out


def test_simulate_npz_has_design_keys(tmp_path):
    out = tmp_path / "r.npz"
    assert main(["simulate", "--rpm", "3000", "--duration", "0.2", "--out", str(out),
                 "--set", "sim.settle=0.1"]) == 0
    d = np.load(out, allow_pickle=False)
    n = len(d["t"])
    assert n == int(0.2 * 25600)
    for st in ("disk1", "disk2", "support3", "frame3"):
        for ax in "yz":
            assert d[f"{st}_{ax}"].shape == (n,)
            assert d[f"{st}_{ax}_vel"].shape == (n,)
    assert d["rpm"][0] == pytest.approx(3000)
    assert set(np.unique(d["bearing3_contact"])) <= {0, 1}
    assert d["bearing3_force_y"].shape == (n,)


def test_simulate_ramp_rpm_follows_profile(tmp_path):
    out = tmp_path / "r.npz"
    assert main(["simulate", "--ramp", "1000:2000", "--duration", "0.2", "--out", str(out),
                 "--set", "sim.settle=0.05"]) == 0
    d = np.load(out, allow_pickle=False)
    assert abs(d["rpm"][-1] - 2000) < 1 and abs(d["rpm"][0] - 1000) < 5
    assert np.all(np.diff(d["rpm"]) > 0)


def test_simulate_mcap_with_fs_is_one_line_error(tmp_path, capsys):
    assert main(["simulate", "--rpm", "3000", "--duration", "0.1", "--fs", "51200",
                 "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fs" in err[0] and "sim.fs" in err[0]



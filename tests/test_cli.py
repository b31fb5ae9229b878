"""rig.cli: bad input gives one line naming what is wrong and exit code 2."""

import subprocess
import sys
import types
from pathlib import Path

import pytest

from rig.cli import main
from rig.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("argv, needle", [
    (["--set", "bearing3.clearance=-1", "modal"], "bearing3.clearance"),
    (["modal", "--set", "bearing3.clearance=-1"], "bearing3.clearance"),
    (["modal", "--set", "bearing3.clerance=1e-4"], "bearing3.clerance"),
    (["modal", "--set", "sim.reduction=guyan"], "sim.reduction"),
    (["modal", "--set", "support3.stiffness=nan"], "support3.stiffness"),
    (["modal", "--set", "noequals"], "noequals"),
    (["modal", "--config", "does-not-exist.toml"], "does-not-exist.toml"),
    (["simulate", "--ramp", "0-7000", "--duration", "1", "--out", "r.npz"], "--ramp"),
    (["simulate", "--ramp", "a:b", "--duration", "1", "--out", "r.npz"], "--ramp"),
    (["simulate", "--rpm", "-1", "--duration", "1", "--out", "r.npz"], "--rpm"),
    (["simulate", "--rpm", "100", "--duration", "-2", "--out", "r.npz"], "--duration"),
    (["simulate", "--rpm", "100", "--duration", "1", "--fs", "0", "--out", "r.npz"], "--fs"),
    (["simulate", "--rpm", "100", "--duration", "1", "--out", "r.csv"], "--out"),
    (["simulate", "--rpm", "100", "--duration", "1", "--out", "no/such/dir/r.npz"], "--out"),
    (["diagnose", "--live", "--nice", "-1"], "--nice"),
    (["view", "--nice", "20", "--duration", "1"], "--nice"),
    # a DAQ rate the simulation rate cannot be decimated to (above it, or no integer ratio)
    (["simulate", "--rpm", "3000", "--duration", "0.1", "--set", "daq.sample_rate=102400", "--out", "r.mcap"],
     "daq.sample_rate"),
    (["simulate", "--rpm", "3000", "--duration", "0.1", "--set", "daq.sample_rate=30000", "--out", "r.mcap"],
     "daq.sample_rate"),
])
def test_bad_input_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in _one_line(capsys)


def test_config_file_error_names_key(tmp_path, capsys):
    f = tmp_path / "rig.toml"
    f.write_text("[support3]\nstiffness = -1.0\n")
    assert main(["modal", "--config", str(f)]) == 2
    assert "support3.stiffness" in _one_line(capsys)


def test_argparse_usage_error_exits_2():
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--rpm", "1"])
    assert e.value.code == 2


@pytest.fixture
def fake_commands(monkeypatch):
    """rig.cli.commands' simulate (given the run's plan) and modal recording their calls."""
    from rig.cli import commands

    calls = []

    def simulate(plan, **kw):
        calls.append(("simulate", plan, kw))
        if plan.duration_s > 100:
            raise InputError("duration 1000 s is longer than\nthe limit")
        return 0

    monkeypatch.setattr(commands, "simulate", simulate)
    monkeypatch.setattr(commands, "modal", lambda cfg, **kw: calls.append(("modal", cfg, kw)) or 0)
    return calls


def test_arguments_reach_commands(fake_commands, tmp_path):
    out = tmp_path / "r.mcap"
    assert main(["--set", "bearing3.clearance=1e-4", "simulate", "--ramp", "0:7000",
                 "--duration", "2", "--out", str(out), "--set", "sim.modes=10"]) == 0
    name, plan, kw = fake_commands[-1]
    assert name == "simulate"
    assert plan.cfg["bearing3"]["clearance"] == 1e-4 and plan.cfg["sim"]["modes"] == 10
    assert plan.scenario is None and plan.faults == []
    assert plan.profile.t.tolist() == [0.0, 2.0] and plan.profile.rpm.tolist() == [0.0, 7000.0]
    assert kw == {"fs": None, "out": out, "rig_id": "virtual"}
    assert main(["modal", "--json", str(tmp_path / "m.json")]) == 0
    assert fake_commands[-1][2] == {"json_path": tmp_path / "m.json", "plot_path": None}


def test_input_value_error_from_commands(fake_commands, capsys):
    assert main(["simulate", "--rpm", "10", "--duration", "1000", "--out", "r.npz"]) == 2
    assert "duration 1000 s is longer than the limit" in _one_line(capsys)


def test_subprocess_no_traceback():
    r = subprocess.run([sys.executable, "-m", "rig", "--set", "bearing3.clearance=-1", "modal"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip() == "rig: error: bearing3.clearance must be >= 0 (got -1.0)"

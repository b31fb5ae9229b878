"""A newcomer's first hour: the usual mistakes are refused up front in one line (exit 2),
nothing is written that was not asked for, and every printed number says its unit."""

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command reaches its work (the model, the bus, the plot)."""
    import rig.commands
    import rig.nodes

    def work(*a, **kw):
        raise AssertionError("the command started its work before refusing its arguments")

    for mod, name in ((rig.commands, "simulate"), (rig.commands, "modal"), (rig.nodes, "run")):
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


def test_python_warnings_reach_the_user_as_one_line(tmp_path):
    """A truncated recording: the reader's warning is said in one line, without the
    file name and source line of our code that raised it."""
    from replay.writer import LogWriter
    from rig import wire

    whole = tmp_path / "whole.mcap"
    cal = wire.pb.Calibration(unit="m", sensitivity_v_per_unit=1.0, volts_per_count=1e-6)
    with LogWriter(whole) as w:
        for seq in range(400):
            data = wire.sample_block("disk1_v", cal, seq * 40_000_000, 25600.0, seq,
                                     np.round(1e3 * np.sin(np.arange(1024) * (0.1 + seq))))
            w.write(wire.topic("virtual", "sensor", "disk1_v"), "rig.v1.SampleBlock", data,
                    log_ns=seq * 40_000_000, publish_ns=seq * 40_000_000, sequence=seq)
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

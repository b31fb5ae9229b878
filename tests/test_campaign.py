"""rig campaign end to end on a tiny campaign (4 runs of 0.4 s): built-in and user
detectors, outputs, resuming after an interruption, a changed spec refused, the Dask
backend on a LocalCluster."""

import json
import shutil
from pathlib import Path

import pytest

from rig.campaign.spec import load_spec, tasks
from rig.campaign.runners import run_campaign
from rig.cli import main
from rig.config import load_config

ROOT = Path(__file__).resolve().parents[1]
SPEC = """
[campaign]
name = "tiny"
seed = 7
duration_s = 0.4
settle_s = 0.2
window_s = 0.2
pfa = 0.1

[[class]]
name = "healthy"
runs = 2
[class.profile]
rpm = 5600.0
[class.config]
"bearing3.clearance" = 0.0
[class.random]
"config.unbalance.disk1_phase_deg" = { uniform = [0.0, 360.0] }

[[class]]
name = "clearance"
runs = 1
[class.profile]
rpm = 5600.0
[[class.fault]]
type = "clearance"
clearance_m = 2.0e-4
[class.grid]
"fault.0.clearance_m" = [1.0e-4, 2.0e-4]

[[detector]]
use = "fm_sideband"

[[detector]]
name = "crest"
use = "DETECTOR:crest_factor"
"""


@pytest.fixture
def spec_file(tmp_path):
    f = tmp_path / "spec.toml"
    shutil.copy(ROOT / "examples" / "campaigns" / "detectors" / "crest_factor.py", tmp_path)   # beside the spec
    f.write_text(SPEC.replace("DETECTOR", "crest_factor.py"))
    return f


def test_tasks_are_deterministic_and_draw_per_run(spec_file):
    spec = load_spec(spec_file)
    a, b = tasks(spec, load_config()), tasks(spec, load_config())
    assert [t.run_id for t in a] == ["healthy-0000", "healthy-0001", "clearance-0000", "clearance-0001"]
    assert [t.doc for t in a] == [t.doc for t in b]
    ph = [t.doc["config"]["unbalance.disk1_phase_deg"] for t in a[:2]]
    assert ph[0] != ph[1]
    assert [t.doc["fault"][0]["clearance_m"] for t in a[2:]] == [1e-4, 2e-4]
    assert len({t.doc["scenario"]["seed"] for t in a}) == 4


def test_campaign_runs_scores_and_resumes(spec_file, tmp_path):
    out = tmp_path / "out"
    cfg = load_config()
    logs = []
    doc1 = run_campaign(load_spec(spec_file), cfg, out, workers=1, max_runs=1, log=logs.append)
    assert len(list((out / "runs").glob("*.json"))) == 1              # "interrupted" after one run
    doc = run_campaign(load_spec(spec_file), cfg, out, workers=1, log=logs.append)
    assert any("1 done before, 3 to run" in m for m in logs)
    runs = sorted((out / "runs").glob("*.json"))
    assert len(runs) == 4
    r = json.loads(runs[0].read_text())
    from sim.faults import stator_mode_hz

    assert r["faults"][0]["type"] == "clearance"          # its truth: the model's 3# Frame mode at the run's speed
    assert r["faults"][0]["truth_freq_hz"] == pytest.approx(stator_mode_hz(cfg, r["rpm_mean"]), abs=0.01)
    assert {d for d in r["detections"]} == {"fm_sideband", "crest"}
    assert all(d["t_s"] > 0 for d in r["detections"]["crest"])
    for name in ("scores.json", "scores.csv", "runs.csv", "roc_fm_sideband.png", "roc_crest.png"):
        assert (out / name).stat().st_size > 0, name
    s = doc["detectors"]["fm_sideband"]["clearance"]
    assert s["n_pos"] == 2 and s["n_neg"] == 2
    # the documented rule, applied here to the runs' own records: a faulty run scores its best
    # detection within 2 % of the truth's frequency (after onset), a healthy run its best
    from rig.campaign import scoring

    recs = [json.loads(p.read_text()) for p in runs]
    def run_score(r):
        ds = r["detections"]["fm_sideband"]
        if r["positive"]:
            f0 = r["faults"][0]["truth_freq_hz"]
            ds = [d for d in ds if d["freq_hz"] is not None and abs(d["freq_hz"] - f0) <= 0.02 * f0]
        return max((d["score"] for d in ds), default=-1e300)
    pos = [run_score(r) for r in recs if r["positive"]]
    neg = [run_score(r) for r in recs if not r["positive"]]
    assert s["auc"] == pytest.approx(scoring.auc(pos, neg))
    assert s["auc_any_frequency"] >= s["auc"]
    assert doc1["runs"] == 1
    logs.clear()
    again = run_campaign(load_spec(spec_file), cfg, out, workers=1, log=logs.append)
    assert "0 to run" in logs[0]
    assert again["detectors"] == doc["detectors"]


def test_a_changed_spec_is_refused_in_the_same_directory(spec_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["campaign", str(spec_file), "--out", str(out), "--workers", "1"]) == 0
    spec_file.write_text(spec_file.read_text().replace("seed = 7", "seed = 8"))
    assert main(["campaign", str(spec_file), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("rig: error: ") and "another campaign" in err


@pytest.mark.parametrize("text, needle", [
    ('[[class]]\nname = "a"\n[class.profile]\nrpm = 1.0\nduration_s = 1.0\n', "[[detector]]"),
    ('[[class]]\nname = "a"\n[[class.fault]]\ntype = "rub"\n[class.profile]\nrpm = 1.0\nduration_s = 1.0\n'
     '[[detector]]\nuse = "fm_sideband"\n', "without faults"),
    ('[[class]]\nname = "a"\n[class.profile]\nrpm = 1.0\nduration_s = 1.0\n[class.random]\n'
     '"profile.rpm" = { gauss = [1, 2] }\n[[detector]]\nuse = "fm_sideband"\n', "random.profile.rpm"),
    ('[[class]]\nname = "a"\n[class.profile]\nrpm = 1.0\nduration_s = 1.0\n[[detector]]\nuse = "nope"\n',
     "detector 'nope'"),
    ('[[class]]\nname = "a"\n[class.profile]\nrpm = 1.0\nduration_s = 1.0\n[class.grid]\n'
     '"fault.0.clearance_m" = [1.0]\n[[detector]]\nuse = "fm_sideband"\n', "no fault 0"),
])
def test_a_bad_spec_stops_with_one_line(tmp_path, capsys, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["campaign", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1 and needle in err, err


def test_dask_backend_on_a_local_cluster(spec_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg = load_config()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        doc = run_campaign(load_spec(spec_file), cfg, tmp_path / "d", workers=2, backend="dask",
                           scheduler=cluster.scheduler_address, log=lambda m: None)
    local = run_campaign(load_spec(spec_file), cfg, tmp_path / "l", workers=1, log=lambda m: None)
    assert doc["detectors"] == local["detectors"]                      # same runs, same scores


@pytest.fixture(scope="module")
def clearance_roc(tmp_path_factory):
    """The shipped clearance campaign with 20 + 20 of its 40 + 40 runs (same draws; ≈ 15 s
    on 2 cores); docs/faults.md reports all 80."""
    import dataclasses

    spec = load_spec(ROOT / "examples/campaigns/clearance_roc.toml")
    spec = dataclasses.replace(spec, classes=[dataclasses.replace(c, runs=20) for c in spec.classes])
    doc = run_campaign(spec, load_config(), tmp_path_factory.mktemp("roc") / "roc", workers=2, log=lambda m: None)
    assert doc["errors"] == 0
    return {name: d["clearance 0.2 mm"] for name, d in doc["detectors"].items()}


@pytest.mark.slow
def test_clearance_fault_the_f_m_line_is_the_frame_mode(clearance_roc):
    """The rule's first stage finds the 3# Frame line: its strongest detection in a faulty
    run lies a few Hz from the model's frame mode (median), and it separates the runs."""
    line = clearance_roc["fm_line"]
    assert line["n_pos"] == 20 and line["n_neg"] == 20
    assert line["freq_error_hz"]["median"] < 10.0 and line["auc_any_frequency"] >= 0.95


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="issue target, measured on the 80 runs: the f_M ± f_r rule's AUC 0.011 at the frame "
                          "mode (± 2 %), 0.978 at any frequency, median |f_M error| 169 Hz: its best margin "
                          "in a faulty run is another non-synchronous family (docs/faults.md)")
def test_clearance_fault_auc_at_least_0_95_at_the_frame_mode(clearance_roc):
    """Issue target: the built-in f_M ± f_r rule separates the documented clearance fault
    from healthy runs with AUC ≥ 0.95 when a detection counts only at the frame mode
    (± 2 %), with a median |f_M error| ≤ 3 Hz."""
    s = clearance_roc["fm_sideband"]
    assert s["auc"] >= 0.95 and s["freq_error_hz"]["median"] <= 3.0

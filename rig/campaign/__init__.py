"""The campaign room: ``rig campaign SPEC.toml --out DIR``, many scenarios offline, detectors
applied to the measured channels, detectors scored.

``spec`` (the TOML below, parsed and checked; its runs), ``runners`` (one run in a worker,
the local and Dask backends, the resumable DIR, the command), ``detectors`` (the built-ins
and the user-detector interface), ``scoring`` (ROC, AUC, P_D, delays; the scores
document), ``report`` (the files and the table).

The spec (TOML; paths relative to the spec's directory)::

    [campaign]
    name = "clearance-roc"
    seed = 2025             # master seed: run j of class i gets its seed and draws from (seed, i, j)
    window_s = 1.0          # analysis window of the built-in detectors (meta["window_s"])
    pfa = 0.05              # false-alarm rate for P_D, the threshold and the delays
    freq_tolerance = 0.02   # a detection of a fault with a frequency hits within this share of it
    duration_s = 2.0        # optional: every run's profile cut or held to this
    settle_s = 1.0          # optional: every run's settle
    scenario = "base.toml"  # optional: a scenario every class starts from

    [[class]]               # a population of runs
    name = "healthy"
    runs = 20               # runs per grid point
    scenario = "x.toml"     # optional: this class's base scenario
    # inline scenario tables, merged over the base: profile, noise, config, [[class.fault]]
    [class.profile]
    rpm = 5600.0
    duration_s = 2.0
    [class.config]
    "bearing3.clearance" = 0.0
    [class.random]          # per-run draws: uniform, loguniform, normal = [a, b]; choice = [...]
    "profile.rpm" = { uniform = [5000.0, 6800.0] }
    "config.unbalance.disk1_phase_deg" = { uniform = [0.0, 360.0] }
    "fault.0.clearance_m" = { uniform = [1.5e-4, 2.5e-4] }
    [class.grid]            # every combination, each `runs` times
    "noise.scale" = [1.0, 2.0]

    [[detector]]
    name = "fm"             # the label in the results (default: use)
    use = "fm_sideband"     # built-in, "module:function" or "file.py:function" (rig.campaign.detectors):
                            # Python code the spec names, run from the spec's folder tree only
    [detector.options]      # keyword arguments of the detector
    channels = ["frame3_v", "frame3_h"]

Paths of draws and grids address the class's scenario document: ``profile.<key>``,
``noise.scale``, ``scenario.seed``, ``config.<dotted key>``, ``fault.<i>.<key>``.
A class with no fault is a population of healthy runs (negatives); every class with a
fault is scored against all healthy runs pooled.

Output in DIR: ``campaign.json`` (the spec and its hash), ``runs/<run>.json`` (each run:
scenario, truth, detections), ``runs.csv`` (a row per run and detector), ``scores.json``
and ``scores.csv`` (per detector and fault class: AUC, the whole ROC, P_D at ``pfa``,
delays after onset, frequency errors), ``roc_<detector>.png``. A run's result is written
when it finishes (atomically), so an interrupted campaign resumes where it stopped (run the
same command again); a changed spec in the same DIR is refused.

Scores are frequency-aware (a localisation ROC): for a fault whose truth has a frequency
(``truth_freq_hz``: the clearance's is the rig model's 3# Frame mode at the run's speed,
sim.faults), a positive run's score is the largest of its detections whose ``freq_hz``
lies within ``freq_tolerance`` (relative) of it; a detection at another frequency is a
miss, and a run with nothing but misses ranks below every healthy run. Detections without
a frequency are not checked (``freq_checked`` says what share of the scoring detections
had one). ``auc_any_frequency`` is the AUC without the check; ``freq_error_hz``
summarises, over the positive runs, |f − truth| of each run's strongest detection.

Backends: a local process pool (``--workers N``, default 2; 1 runs in this process) or Dask
distributed (``--backend dask``: a LocalCluster of N workers, or the scheduler at
``--scheduler ADDR``; workers need this package installed; results travel back to this
process, which writes DIR). Dask is the optional extra ``virtual-rotor-rig[dask]``."""

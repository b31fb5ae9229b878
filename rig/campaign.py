"""``rig campaign SPEC.toml --out DIR``: many scenarios offline, detectors applied to the
measured channels, detectors scored.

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
    use = "fm_sideband"     # built-in, "module:function" or "file.py:function" (rig.detectors):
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
process, which writes DIR). Dask is the optional extra ``virtual-rotor-rig[dask]``.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig import scoring
from rig.atomic import write_atomic
from rig.config import check_speeds, is_loopback, read_toml
from rig.detectors import RunData, code_file, resolve, run_detector
from rig.source.scenario import parse_scenario, source_for

SPEC_VERSION = 1
_DISTS = ("uniform", "loguniform", "normal", "choice")


@dataclass
class DetectorSpec:
    name: str
    use: str
    options: dict = field(default_factory=dict)
    source: str | None = None          # text of a file detector (shipped to workers)


@dataclass
class ClassSpec:
    name: str
    runs: int
    doc: dict                          # scenario document (TOML tables), base merged
    random: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)

    @property
    def positive(self) -> bool:
        return bool(self.doc.get("fault"))


@dataclass
class CampaignSpec:
    name: str
    seed: int
    window_s: float
    pfa: float
    classes: list[ClassSpec]
    detectors: list[DetectorSpec]
    base: Path
    text: str
    duration_s: float | None = None
    settle_s: float | None = None
    freq_tolerance: float = 0.02

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- the spec

def load_spec(path: str | Path, *, allow_code_outside: bool = False,
              log: Callable[[str], None] | None = None) -> CampaignSpec:
    """Read and check a campaign spec; ValueError('input: ...') with one line."""
    p = Path(path)
    doc = read_toml(p, "campaign spec", lambda msg: ValueError(f"input: {msg}"))
    text = p.read_text()
    try:
        return parse_spec(doc, base=p.resolve().parent, text=text, allow_code_outside=allow_code_outside, log=log)
    except ValueError as e:
        raise ValueError(f"input: campaign '{p}': {e}") from None


def parse_spec(doc: dict, *, base: Path, text: str | None = None, allow_code_outside: bool = False,
               log: Callable[[str], None] | None = None) -> CampaignSpec:
    """The spec from its TOML document. A detector that is Python code runs (here, to check
    it, and in every run) only from the spec's folder tree unless ``allow_code_outside``;
    ``log`` hears which file each one runs, before it runs."""
    for k in doc:
        if k not in ("campaign", "class", "detector"):
            raise ValueError(f"unknown table [{k}] (expected campaign, class, detector)")
    head = doc.get("campaign", {})
    allowed = {"name", "seed", "window_s", "pfa", "freq_tolerance", "duration_s", "settle_s", "scenario"}
    for k in head:
        if k not in allowed:
            raise ValueError(f"unknown key campaign.{k} (expected {', '.join(sorted(allowed))})")
    seed = head.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"campaign.seed must be an integer >= 0 (got {seed!r})")
    window_s = _pos(head.get("window_s", 1.0), "campaign.window_s")
    pfa = head.get("pfa", 0.05)
    if isinstance(pfa, bool) or not isinstance(pfa, (int, float)) or not 0 <= pfa < 1:
        raise ValueError(f"campaign.pfa must be in [0, 1) (got {pfa!r})")
    f_tol = head.get("freq_tolerance", 0.02)
    if isinstance(f_tol, bool) or not isinstance(f_tol, (int, float)) or not 0 < f_tol < 1:
        raise ValueError(f"campaign.freq_tolerance must be in (0, 1) (got {f_tol!r})")
    dur = None if head.get("duration_s") is None else _pos(head["duration_s"], "campaign.duration_s")
    settle = None if head.get("settle_s") is None else _pos(head["settle_s"], "campaign.settle_s", strict=False)
    base_doc = _scenario_file(head["scenario"], base) if "scenario" in head else {}
    classes = []
    raw = doc.get("class", [])
    if not isinstance(raw, list) or not raw:
        raise ValueError("needs at least one [[class]]")
    names: dict[str, str] = {}           # file name of its runs → class name
    for i, c in enumerate(raw):
        cs = _class(c, i, base, base_doc, dur, settle)
        if _safe(cs.name) in names:
            raise ValueError(f"class[{i}].name {cs.name!r} is a duplicate of {names[_safe(cs.name)]!r} "
                             f"(as the file name of its runs, {_safe(cs.name)!r})")
        names[_safe(cs.name)] = cs.name
        classes.append(cs)
    if not any(not c.positive for c in classes):
        raise ValueError("needs a class without faults (the healthy runs to score against)")
    dets = []
    for i, d in enumerate(doc.get("detector", [])):
        if not isinstance(d, dict) or "use" not in d:
            raise ValueError(f"detector[{i}] needs use = \"name\" (a built-in, module:function or file.py:function)")
        for k in d:
            if k not in ("name", "use", "options"):
                raise ValueError(f"unknown key detector[{i}].{k} (expected name, use, options)")
        ds = DetectorSpec(name=str(d.get("name", d["use"])), use=str(d["use"]), options=dict(d.get("options", {})))
        code, inside = code_file(ds.use, base=base)
        if not (inside or allow_code_outside):
            raise ValueError(f"detector[{i}] {ds.use!r} runs Python code outside the spec's folder ({code}): "
                             f"move it beside the spec, or give --allow-code-outside-spec")
        if code is not None and log is not None:
            log(f"campaign: detector {ds.name!r} runs Python code from {code}")
        mod, sep, _ = ds.use.rpartition(":")
        if sep and mod.endswith(".py"):
            path = Path(mod) if Path(mod).is_absolute() else base / mod
            try:
                ds.source = path.read_text()
            except OSError as e:
                raise ValueError(f"detector[{i}]: cannot read {path} ({e.strerror})") from None
        resolve(ds.use, base=base, source=ds.source)          # fails now, not in a worker
        dets.append(ds)
    if not dets:
        raise ValueError("needs at least one [[detector]]")
    if len({d.name for d in dets}) != len(dets):
        raise ValueError("detector names must be unique")
    return CampaignSpec(name=str(head.get("name", "campaign")), seed=seed, window_s=window_s, pfa=float(pfa),
                        freq_tolerance=float(f_tol),
                        classes=classes, detectors=dets, base=base,
                        text=text if text is not None else json.dumps(doc, sort_keys=True, default=str),
                        duration_s=dur, settle_s=settle)


def _pos(v, key: str, strict: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (strict and v == 0):
        raise ValueError(f"{key} must be a number {'>' if strict else '>='} 0 (got {v!r})")
    return float(v)


def _scenario_file(name, base: Path) -> dict:
    if not isinstance(name, str) or not name:
        raise ValueError(f"scenario must be the path of a scenario file (got {name!r}; a class's own "
                         f"scenario tables are [class.profile], [class.noise], [class.config], [[class.fault]])")
    p = Path(name) if Path(name).is_absolute() else base / name
    return read_toml(p, "scenario", ValueError)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k == "fault":
            out["fault"] = copy.deepcopy(v)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **copy.deepcopy(v)}
        else:
            out[k] = copy.deepcopy(v)
    return out


def _class(c: dict, i: int, base: Path, base_doc: dict, duration_s: float | None,
           settle_s: float | None) -> ClassSpec:
    if not isinstance(c, dict):
        raise ValueError(f"class[{i}] must be a table")
    allowed = {"name", "runs", "scenario", "profile", "noise", "config", "fault", "random", "grid"}
    for k in c:
        if k not in allowed:
            raise ValueError(f"unknown key class[{i}].{k} (expected {', '.join(sorted(allowed))})")
    name = str(c.get("name", f"class{i}"))
    runs = c.get("runs", 1)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"class {name!r}: runs must be an integer >= 1 (got {runs!r})")
    doc = _merge(base_doc, _scenario_file(c["scenario"], base)) if "scenario" in c else copy.deepcopy(base_doc)
    doc = _merge(doc, {k: c[k] for k in ("profile", "noise", "config", "fault") if k in c})
    doc.setdefault("scenario", {})["name"] = name
    prof = doc.setdefault("profile", {})
    if duration_s is not None:
        prof["duration_s"] = duration_s
    if settle_s is not None:
        prof["settle_s"] = settle_s
    rnd = c.get("random", {})
    grid = c.get("grid", {})
    for key, d in rnd.items():
        if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in _DISTS:
            raise ValueError(f"class {name!r}: random.{key} must be one of "
                             f"{{uniform|loguniform|normal = [a, b]}}, {{choice = [...]}} (got {d!r})")
        kind, args = next(iter(d.items()))
        if not isinstance(args, list) or (kind != "choice" and len(args) != 2) or not args:
            raise ValueError(f"class {name!r}: random.{key}.{kind} needs {'values' if kind == 'choice' else '[a, b]'}")
    for key, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ValueError(f"class {name!r}: grid.{key} must be a non-empty array")
    cs = ClassSpec(name=name, runs=runs, doc=doc, random=rnd, grid=grid)
    # every draw must land somewhere and the scenario must parse
    try:
        parse_scenario(_draw(cs, np.random.default_rng(0), {k: v[0] for k, v in grid.items()}, 0), name=name)
    except ValueError as e:
        raise ValueError(f"class {name!r}: {e}") from None
    return cs


def _set_path(doc: dict, path: str, value) -> None:
    head, _, rest = path.partition(".")
    if not rest:
        raise ValueError(f"path {path!r}: expected table.key")
    if head == "config":
        doc.setdefault("config", {})[rest] = value
    elif head == "fault":
        i, _, key = rest.partition(".")
        faults = doc.get("fault", [])
        if not i.isdigit() or int(i) >= len(faults) or not key:
            raise ValueError(f"path {path!r}: no fault {i} (the class has {len(faults)})")
        faults[int(i)][key] = value
    elif head in ("profile", "noise", "scenario"):
        doc.setdefault(head, {})[rest] = value
    else:
        raise ValueError(f"path {path!r}: expected profile., noise., scenario., config. or fault.<i>.")


def _draw(cs: ClassSpec, rng: np.random.Generator, point: dict, seed: int) -> dict:
    doc = copy.deepcopy(cs.doc)
    doc["scenario"]["seed"] = seed
    for key, v in point.items():
        _set_path(doc, key, v)
    for key in sorted(cs.random):
        kind, args = next(iter(cs.random[key].items()))
        if kind == "uniform":
            v = float(rng.uniform(args[0], args[1]))
        elif kind == "loguniform":
            v = float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
        elif kind == "normal":
            v = float(rng.normal(args[0], args[1]))
        else:
            v = args[int(rng.integers(len(args)))]
        _set_path(doc, key, v)
    return doc


@dataclass
class Task:
    """One run: everything a worker needs, JSON-able."""
    run_id: str
    cls: str
    index: int
    positive: bool
    doc: dict
    cfg: dict
    detectors: list[dict]
    window_s: float
    base: str


def tasks(spec: CampaignSpec, cfg: dict) -> list[Task]:
    """Every run of the campaign, deterministic from the spec."""
    out = []
    for ci, cs in enumerate(spec.classes):
        keys = sorted(cs.grid)
        points = [dict(zip(keys, vals)) for vals in itertools.product(*(cs.grid[k] for k in keys))] or [{}]
        j = 0
        for point in points:
            for _ in range(cs.runs):
                ss = np.random.SeedSequence([spec.seed, ci, j])
                seed = int(ss.generate_state(1)[0] % (2 ** 31))
                doc = _draw(cs, np.random.default_rng(ss.spawn(1)[0]), point, seed)
                # a draw outside the model's speed range is refused before any run starts
                check_speeds(cfg, parse_scenario(doc, name=cs.name).speed_profile(cfg).rpm,
                             f"class {cs.name!r}: run {j}'s profile (a draw of [class.random])")
                out.append(Task(run_id=f"{_safe(cs.name)}-{j:04d}", cls=cs.name, index=j, positive=cs.positive,
                                doc=doc, cfg=cfg, window_s=spec.window_s, base=str(spec.base),
                                detectors=[{"name": d.name, "use": d.use, "options": d.options,
                                            "source": d.source} for d in spec.detectors]))
                j += 1
    return out


# ---------------------------------------------------------------- one run (in a worker)

_CACHE: dict = {}


def _simulator(rig: dict):
    """A Simulator for ``rig``, reusing the Craig–Bampton reduction of the same linear model
    (it depends on M, K and the CRB's DOFs only: not on clearance, load or unbalance)."""
    from sim.model import build_model
    from sim.simulate import Simulator

    model = build_model(rig)
    key = ("red", hashlib.sha1(model.M.tobytes() + model.K.tobytes() + model.C.tobytes()).hexdigest(),
           rig["sim"]["reduction"], rig["sim"]["modes"])
    red = _CACHE.get(key)
    sim = Simulator(rig, model=model, reduced=red)
    if red is None:
        if len(_CACHE) > 32:
            _CACHE.clear()
        _CACHE[key] = sim.red
    return sim


def _truth_frequency(fault, rig: dict, f_r: float) -> float | None:
    key = ("f", type(fault).__name__, json.dumps(fault.to_dict(), sort_keys=True),
           hashlib.sha1(json.dumps(rig, sort_keys=True).encode()).hexdigest(), round(f_r, 1))
    if key not in _CACHE:
        from sim.faults import apply_to_config

        _CACHE[key] = fault.truth_frequency_hz(apply_to_config(rig, [fault], t_s=math.inf), f_r)
    return _CACHE[key]


def execute(task: Task | dict) -> dict:
    """Simulate one run (sim → DAQ with its faults), apply the detectors, return its result
    (JSON-able). Errors come back as {"error": "..."}, never raised: one bad run must not
    stop a campaign."""
    t = task if isinstance(task, Task) else Task(**task)
    t_wall = time.perf_counter()
    out = {"run_id": t.run_id, "class": t.cls, "index": t.index, "positive": t.positive}
    try:
        sc = parse_scenario(t.doc, name=t.cls)
        rig = sc.rig_config(t.cfg)
        sim = _simulator(rig)
        src = source_for(t.cfg, sc, rig_id="campaign", simulator=sim)
        a = src.arrays()
        meta = {"config": t.cfg, "calibration": src.calibration, "window_s": t.window_s}
        data = RunData(channels=a["channels"], fs_hz=a["fs_hz"], t0_s=a["t0_s"], rpm=a["rpm"],
                       keyphasor_s=a["keyphasor_s"], units=a["units"], meta=meta)
        f_r = float(np.mean(src.profile.rpm)) / 60.0 if len(a["rpm"]) == 0 else float(np.mean(a["rpm"])) / 60.0
        faults = []
        for f in sc.faults:
            on = src.effective_onset_s[id(f)]
            tf = _truth_frequency(f, rig, f_r) if hasattr(f, "truth_frequency_hz") else None
            faults.append({"label": f.label, "type": f.TYPE, "severity": float(f.severity),
                           "onset_s": float(max(on, 0.0)), "truth_freq_hz": tf})
        det = {}
        for d in t.detectors:
            fn = resolve(d["use"], base=Path(t.base), source=d.get("source"))
            det[d["name"]] = [x.to_dict() for x in run_detector(fn, data, dict(d["options"]))]
        out.update(scenario=sc.to_dict(), faults=faults,
                   onset_s=min((f["onset_s"] for f in faults), default=None),
                   rpm_mean=60.0 * f_r, duration_s=float(src.duration_s), detections=det)
    except Exception as e:  # noqa: BLE001 - recorded in the run's result
        out["error"] = f"{type(e).__name__}: {' '.join(str(e).removeprefix('input:').split())}"
    out["wall_s"] = time.perf_counter() - t_wall
    return out


def _worker_init(parent_pid: int) -> None:
    """Pool workers: one BLAS thread each (the pool is the parallelism), kernel loaded, and
    gone within a second if the campaign process dies (no orphans running its queue)."""
    import threading

    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[k] = "1"

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    import sim.integrate  # noqa: F401  (numba cache loaded once per worker)


# ---------------------------------------------------------------- backends

def _local(todo: list[Task], workers: int) -> Iterable[dict]:
    if workers <= 1:
        for t in todo:
            yield execute(t)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    old = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    for k in old:
        os.environ[k] = "1"          # inherited by the spawned workers before numpy loads
    try:
        ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init, initargs=(os.getpid(),))
        futs = [ex.submit(execute, t) for t in todo]
        try:
            for f in as_completed(futs):
                yield f.result()
        except BaseException:
            # interrupted: what is done is on disk; stop the workers now, not after the queue
            procs = list(getattr(ex, "_processes", {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
            raise
        else:
            ex.shutdown(wait=True)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _dask(todo: list[Task], workers: int, scheduler: str | None,
          tls: tuple[str, str, str] | None = None) -> Iterable[dict]:
    """Runs on Dask. Dask moves pickles both ways (tasks out, results back): whoever runs or
    reaches the scheduler runs code in this process and on the workers. The LocalCluster
    listens on loopback only, over TLS with a certificate made for the session; a remote
    scheduler is reached over TLS with ``tls`` = (CA, certificate, key) files, or Dask's
    own configuration (distributed.comm.tls) for a ``tls://`` address."""
    try:
        from distributed import Client, LocalCluster, Security, as_completed
    except ImportError:
        raise ValueError("input: --backend dask needs the extra: pip install 'virtual-rotor-rig[dask]'") from None
    cluster = None
    if scheduler:
        security = None
        if tls is not None:
            security = Security(tls_ca_file=tls[0], tls_client_cert=tls[1], tls_client_key=tls[2],
                                require_encryption=True)
            scheduler = scheduler if "://" in scheduler else f"tls://{scheduler}"
        elif not scheduler.startswith("tls://") and not is_loopback(scheduler.replace("://", "/", 1)):
            print(f"campaign: the scheduler {scheduler} is reached unencrypted and unauthenticated, and Dask "
                  f"moves pickles: use tls:// (--tls-ca-file, --tls-cert, --tls-key)", file=sys.stderr)
        client = Client(scheduler, security=security)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                               dashboard_address=None, host="127.0.0.1", security=True)
        client = Client(cluster)
    try:
        futs = client.map(execute, [t.__dict__ for t in todo], pure=False)
        for f in as_completed(futs):
            yield f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------- the campaign

def _write_json(path: Path, doc) -> None:
    write_atomic(path, json.dumps(doc, indent=1, allow_nan=False).encode())


def prepare_dir(spec: CampaignSpec, out: Path, cfg: dict) -> Path:
    """DIR for ``spec``: created, or the same campaign's to resume (refused otherwise)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"input: --out '{out}' is not a directory")
    if not out.parent.is_dir():
        raise ValueError(f"input: --out: directory does not exist for '{out}'")
    out.mkdir(exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    head = out / "campaign.json"
    cfg_hash = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]
    doc = {"version": SPEC_VERSION, "name": spec.name, "spec_hash": spec.hash, "config_hash": cfg_hash,
           "spec": spec.text}
    if head.exists():
        old = json.loads(head.read_text())
        if old.get("spec_hash") != spec.hash or old.get("config_hash") != cfg_hash:
            raise ValueError(f"input: --out '{out}' holds another campaign ({old.get('name')!r}; the spec or "
                             f"the rig config changed): use a new directory")
    else:
        _write_json(head, doc)
    return out


def run_campaign(spec: CampaignSpec, cfg: dict, out: Path, *, workers: int = 2, backend: str = "local",
                 scheduler: str | None = None, log: Callable[[str], None] | None = None,
                 max_runs: int | None = None, tls: tuple[str, str, str] | None = None) -> dict:
    """Run what is not done yet, then score everything: returns the scores document."""
    log = log or (lambda m: print(m, file=sys.stderr))
    all_tasks = tasks(spec, cfg)           # before DIR: a spec whose draws are refused writes nothing
    out = prepare_dir(spec, out, cfg)
    done = {}
    for t in all_tasks:
        p = out / "runs" / f"{t.run_id}.json"
        if p.exists():
            try:
                r = json.loads(p.read_text())
                if "error" not in r:
                    done[t.run_id] = r
            except (ValueError, OSError):
                pass
    todo = [t for t in all_tasks if t.run_id not in done]
    if max_runs is not None:
        todo = todo[:max_runs]
    log(f"campaign '{spec.name}': {len(all_tasks)} runs in {len(spec.classes)} classes, "
        f"{len(done)} done before, {len(todo)} to run ({backend}, {workers} worker{'s' * (workers != 1)})")
    t0 = time.perf_counter()
    it = _dask(todo, workers, scheduler, tls) if backend == "dask" else _local(todo, workers)
    n_err = 0
    for k, r in enumerate(it, 1):
        _write_json(out / "runs" / f"{r['run_id']}.json", r)
        if "error" in r:
            n_err += 1
            log(f"campaign: run {r['run_id']} failed: {r['error']}")
        else:
            done[r["run_id"]] = r
        el = time.perf_counter() - t0
        if k == len(todo) or k % max(1, len(todo) // 10) == 0:
            log(f"campaign: {k}/{len(todo)} runs in {el:.0f} s"
                + (f", about {el / k * (len(todo) - k):.0f} s to go" if k < len(todo) else ""))
    results = [done[t.run_id] for t in all_tasks if t.run_id in done]
    if len(results) < len(all_tasks):
        log(f"campaign: {len(all_tasks) - len(results)} runs missing or failed: scoring the {len(results)} there")
    doc = score(results, spec)
    write_outputs(out, results, doc, spec)
    doc["errors"] = n_err
    return doc


# ---------------------------------------------------------------- scoring

def _run_score(r: dict, det: str, freq_tolerance: float | None = None) -> tuple[float, list]:
    """A run's score and the detections that count: after the onset for a positive run and,
    with ``freq_tolerance``, only those at the fault's truth frequency (module docstring)."""
    ds = r["detections"].get(det, [])
    if r["positive"] and r.get("onset_s") is not None:
        ds = [d for d in ds if d["t_s"] > r["onset_s"] + 1e-9]
    truth = [f["truth_freq_hz"] for f in r.get("faults", []) if f.get("truth_freq_hz")]
    if r["positive"] and freq_tolerance is not None and truth:
        ds = [d for d in ds if d.get("freq_hz") is None
              or min(abs(d["freq_hz"] - f) / f for f in truth) <= freq_tolerance]
    scores = [d["score"] for d in ds if d["score"] is not None]
    return (max(scores) if scores else -math.inf), ds


def _answer(r: dict, det: str) -> tuple[float | None, bool]:
    """|f − truth| (Hz) of a positive run's strongest detection after onset (None when the
    fault has no frequency or the detection gives none), and whether it gave one."""
    _, ds = _run_score(r, det)
    truth = [f["truth_freq_hz"] for f in r.get("faults", []) if f.get("truth_freq_hz")]
    best = max((d for d in ds if d["score"] is not None), key=lambda d: d["score"], default=None)
    if best is None or best.get("freq_hz") is None or not truth:
        return None, best is not None and best.get("freq_hz") is not None
    return min(abs(best["freq_hz"] - f) for f in truth), True


def score(results: list[dict], spec: CampaignSpec) -> dict:
    """Per detector and fault class (and all faults pooled): AUC (frequency-aware), ROC,
    P_D at spec.pfa with its threshold, delays after onset, the AUC without the frequency
    check and the frequency errors (module docstring)."""
    tol = spec.freq_tolerance
    out = {"campaign": spec.name, "pfa": spec.pfa, "freq_tolerance": tol, "runs": len(results), "detectors": {}}
    neg = [r for r in results if not r["positive"]]
    pos_classes = [c.name for c in spec.classes if c.positive]
    groups = {c: [r for r in results if r["class"] == c] for c in pos_classes}
    if len(pos_classes) > 1:
        groups["all faults"] = [r for r in results if r["positive"]]
    for d in spec.detectors:
        per = {}
        s_neg = np.array([_run_score(r, d.name)[0] for r in neg])
        for g, runs in groups.items():
            if not runs or len(s_neg) == 0:
                continue
            sp = [_run_score(r, d.name, tol) for r in runs]
            s_pos = np.array([s for s, _ in sp])
            s_any = np.array([_run_score(r, d.name)[0] for r in runs])
            fpr, tpr, thr = scoring.roc(_clip(s_pos), _clip(s_neg))
            op = scoring.pd_at_pfa(_clip(s_pos), _clip(s_neg), spec.pfa)
            delays = []
            for r, (s, ds) in zip(runs, sp):
                if not s > op["threshold"]:
                    continue
                tc = scoring.first_crossing([x["t_s"] for x in ds], [x["score"] for x in ds],
                                            op["threshold"], r["onset_s"] if r["onset_s"] is not None else -math.inf)
                if tc is not None:
                    delays.append(tc - (r["onset_s"] or 0.0))
            answers = [_answer(r, d.name) for r in runs]
            per[g] = {"n_pos": len(runs), "n_neg": int(len(s_neg)),
                      "auc": scoring.auc(_clip(s_pos), _clip(s_neg)),
                      "auc_any_frequency": scoring.auc(_clip(s_any), _clip(s_neg)),
                      "pd_at_pfa": op["pd"], "pfa": op["pfa"], "threshold": op["threshold"],
                      "delay_s": scoring.summary(delays),
                      "freq_error_hz": scoring.summary([e for e, _ in answers]),
                      "freq_checked": float(np.mean([c for _, c in answers])),
                      "roc": {"fpr": fpr.tolist(), "tpr": tpr.tolist(),
                              "threshold": [float(x) if math.isfinite(x) else None for x in thr]},
                      "scores_pos": s_pos.tolist(), "scores_neg": s_neg.tolist()}
        out["detectors"][d.name] = per
    return _json_safe(out)


def _clip(v: np.ndarray) -> np.ndarray:
    """−inf (no detection at all) ranks below every score: a large negative number."""
    return np.where(np.isfinite(v), v, np.where(v > 0, 1e300, -1e300))


def _json_safe(v):
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_outputs(out: Path, results: list[dict], doc: dict, spec: CampaignSpec) -> list[Path]:
    paths = [out / "scores.json", out / "scores.csv", out / "runs.csv"]
    _write_json(paths[0], doc)
    with open(paths[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["detector", "class", "n_pos", "n_neg", "auc", "auc_any_frequency", "freq_tolerance",
                    "pfa_target", "pfa", "pd_at_pfa", "threshold", "delay_median_s", "delay_p90_s",
                    "freq_error_median_hz"])
        for dn, per in doc["detectors"].items():
            for g, s in per.items():
                w.writerow([dn, g, s["n_pos"], s["n_neg"], _f(s["auc"]), _f(s["auc_any_frequency"]),
                            spec.freq_tolerance, spec.pfa, _f(s["pfa"]), _f(s["pd_at_pfa"]),
                            _f(s["threshold"]), _f(s["delay_s"]["median"]), _f(s["delay_s"]["p90"]),
                            _f(s["freq_error_hz"]["median"])])
    with open(paths[2], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run_id", "class", "positive", "faults", "severity", "onset_s", "seed", "rpm", "noise_scale",
                    "detector", "score", "score_any_frequency", "t_first_s", "freq_hz", "channel", "truth_freq_hz",
                    "wall_s"])
        for r in results:
            for d in spec.detectors:
                s_any, ds = _run_score(r, d.name)
                s = _run_score(r, d.name, spec.freq_tolerance)[0]
                best = max(ds, key=lambda x: x["score"]) if ds else {}
                w.writerow([r["run_id"], r["class"], int(r["positive"]), ";".join(x["label"] for x in r["faults"]),
                            ";".join(f"{x['severity']:.6g}" for x in r["faults"]), _f(r.get("onset_s")),
                            r["scenario"]["seed"], _f(r["rpm_mean"]), _f(r["scenario"]["noise"]["scale"]), d.name,
                            _f(s), _f(s_any), _f(ds[0]["t_s"] if ds else None), _f(best.get("freq_hz")),
                            best.get("channel"),
                            ";".join(_f(x["truth_freq_hz"]) for x in r["faults"]), _f(r.get("wall_s"))])
    paths += plot_roc(out, doc)
    return paths


def _f(v) -> str:
    if v is None:
        return ""
    v = float(v)
    return f"{v:.6g}" if math.isfinite(v) else ""


def plot_roc(out: Path, doc: dict) -> list[Path]:
    """roc_<detector>.png: the ROC of every fault class, AUC and the operating point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for dn, per in doc["detectors"].items():
        if not per:
            continue
        fig, ax = plt.subplots(figsize=(5.2, 5.0), dpi=110)
        for g, s in per.items():
            ax.step(s["roc"]["fpr"], s["roc"]["tpr"], where="post",
                    label=f"{g}: AUC {s['auc']:.3f} (n {s['n_pos']}/{s['n_neg']})")
            ax.plot([s["pfa"]], [s["pd_at_pfa"]], "o", ms=5, color=ax.lines[-1].get_color())
        ax.plot([0, 1], [0, 1], ":", color="0.6", lw=1)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("false-alarm rate (healthy runs)")
        ax.set_ylabel("probability of detection")
        ax.set_title(f"{doc['campaign']}: {dn} (● P_D at P_FA ≤ {doc['pfa']:g})", fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / f"roc_{_safe(dn)}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def _safe(name: str) -> str:
    """A name as a file name inside --out: letters, digits, - and _ only, at most 100."""
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)[:100]


def format_table(doc: dict) -> str:
    lines = [f"AUC: a detection of a fault with a frequency counts within ±{100 * doc.get('freq_tolerance', 0.02):g} % "
             f"of it; AUC any f: without that check; f err: median |f − truth| of each faulty run's strongest detection",
             f"{'detector':18s} {'class':18s} {'runs':>9s} {'AUC':>6s} {'AUC any f':>9s} {'P_D':>6s} {'@P_FA':>6s} "
             f"{'delay (s)':>9s} {'f err (Hz)':>10s}"]
    for dn, per in doc["detectors"].items():
        for g, s in per.items():
            dl = s["delay_s"]["median"]
            fe = s["freq_error_hz"]["median"]
            lines.append(f"{dn:18s} {g:18s} {s['n_pos']:4d}/{s['n_neg']:<4d} {s['auc']:6.3f} "
                         f"{s['auc_any_frequency']:9.3f} {s['pd_at_pfa']:6.2f} "
                         f"{s['pfa']:6.2f} {('—' if dl is None else f'{dl:.2f}'):>9s} "
                         f"{('—' if fe is None else f'{fe:.1f}'):>10s}")
    return "\n".join(lines)


def command(cfg: dict, spec_path: str, *, out: str, workers: int = 2, backend: str = "local",
            scheduler: str | None = None, allow_code_outside: bool = False,
            tls: tuple[str, str, str] | None = None) -> int:
    """`rig campaign`: bad input raises ValueError('input: ...') (one line, exit 2)."""
    if backend not in ("local", "dask"):
        raise ValueError(f"input: --backend must be local or dask (got {backend!r})")
    if not 1 <= workers <= 256:
        raise ValueError(f"input: --workers must be in 1..256 (got {workers})")
    if scheduler and backend != "dask":
        raise ValueError("input: --scheduler needs --backend dask")
    if tls is not None and not scheduler:
        raise ValueError("input: --tls-ca-file/--tls-cert/--tls-key are for a --scheduler (a LocalCluster "
                         "makes its own)")
    import signal

    spec = load_spec(spec_path, allow_code_outside=allow_code_outside, log=lambda m: print(m, file=sys.stderr))

    def on_term(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, on_term)      # SIGTERM like Ctrl-C: workers stopped, results kept
    try:
        doc = run_campaign(spec, cfg, Path(out), workers=workers, backend=backend, scheduler=scheduler, tls=tls)
    finally:
        signal.signal(signal.SIGTERM, old)
    print(format_table(doc))
    print(f"wrote {Path(out) / 'scores.json'}, scores.csv, runs.csv, roc_*.png")
    return 1 if doc.get("errors") else 0

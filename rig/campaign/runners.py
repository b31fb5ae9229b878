"""Running a campaign: one run in a worker (simulate, apply the detectors), the local pool and
Dask backends, the resumable output directory, and ``rig campaign`` itself."""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from rig.campaign.detectors import RunData, resolve, run_detector
from rig.campaign.report import _write_json, format_table, write_outputs
from rig.campaign.scoring import score
from rig.campaign.spec import SPEC_VERSION, CampaignSpec, Task, load_spec, tasks
from rig.config import is_loopback
from rig.errors import InputError, input_message
from rig.files import output_dir
from rig.source.scenario import parse_scenario, scenario_plan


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
        run = scenario_plan(t.cfg, sc)
        rig = run.cfg
        sim = _simulator(rig)
        src = run.source(rig_id="campaign", start_ns=0, simulator=sim)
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
        out["error"] = f"{type(e).__name__}: {input_message(e) or ' '.join(str(e).split())}"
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
        raise InputError("--backend dask needs the extra: pip install 'virtual-rotor-rig[dask]'") from None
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

def prepare_dir(spec: CampaignSpec, out: Path, cfg: dict) -> Path:
    """DIR for ``spec``: created, or the same campaign's to resume (refused otherwise)."""
    out = output_dir(out, "--out")
    (out / "runs").mkdir(exist_ok=True)
    head = out / "campaign.json"
    cfg_hash = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]
    doc = {"version": SPEC_VERSION, "name": spec.name, "spec_hash": spec.hash, "config_hash": cfg_hash,
           "spec": spec.text}
    if head.exists():
        old = json.loads(head.read_text())
        if old.get("spec_hash") != spec.hash or old.get("config_hash") != cfg_hash:
            raise InputError(f"--out '{out}' holds another campaign ({old.get('name')!r}; the spec or "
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


def command(cfg: dict, spec_path: str, *, out: str, workers: int = 2, backend: str = "local",
            scheduler: str | None = None, allow_code_outside: bool = False,
            tls: tuple[str, str, str] | None = None) -> int:
    """`rig campaign`: bad input raises InputError (one line, exit 2)."""
    if backend not in ("local", "dask"):
        raise InputError(f"--backend must be local or dask (got {backend!r})")
    if not 1 <= workers <= 256:
        raise InputError(f"--workers must be in 1..256 (got {workers})")
    if scheduler and backend != "dask":
        raise InputError("--scheduler needs --backend dask")
    if tls is not None and not scheduler:
        raise InputError("--tls-ca-file/--tls-cert/--tls-key are for a --scheduler (a LocalCluster "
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

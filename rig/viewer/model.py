"""The rig's linear model in the viewer: the 1X operating deflection shape and the Campbell
diagram, computed in a child process (its dense solves would hold the viewer's GIL and,
multi-threaded, fight the rig for the cores) and cached between sessions.

Run as ``python -m rig.viewer.model`` with the job as JSON on stdin: that is the child.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rig.viewer.panels import Panels
    from rig.viewer.state import ViewState


def model_job(cfg: dict, *, ods_speeds_rpm: Sequence[float], ods_path: str,
              campbell_speeds_rpm: Sequence[float] | None = None, fmax_hz: float = 450.0,
              campbell_path: str | None = None) -> None:
    """The linear-model work of the viewer, for a child process (its dense solves would hold
    a viewer's GIL and, multi-threaded, fight the rig for the cores): first the 1X shape of
    every DOF on the ``ods_speeds_rpm`` grid (``.npz``: ``speeds_rpm``, ``Q``), then, when a
    path is given, the ``campbell_doc`` as JSON with critical speeds interpolated on the
    grid. Each file is written atomically as soon as it is ready."""
    import io

    from rig.files import write_atomic
    from rig.modal import campbell_doc
    from sim.modal import unbalance_shape
    from sim.model import build_model

    with contextlib.suppress(OSError, AttributeError):
        os.nice(10)
    model = build_model(cfg)

    def atomic(path: str, write) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        buf = io.BytesIO()
        write(buf)
        write_atomic(path, buf.getvalue())

    speeds = np.asarray(ods_speeds_rpm, float)
    Q = np.array([unbalance_shape(model, s) for s in speeds])
    atomic(ods_path, lambda f: np.savez(f, speeds_rpm=speeds, Q=Q))
    if campbell_path is None:
        return
    doc, _ = campbell_doc(model, campbell_speeds_rpm, fmax_hz=fmax_hz, with_critical=False)
    c = doc["campbell"]
    doc["critical_speeds_rpm"] = critical_from_campbell(c["speeds_rpm"], c["frequencies_hz"], c["whirl"])
    doc["critical_speeds_note"] = "interpolated on the Campbell grid"
    atomic(campbell_path, lambda f: f.write(json.dumps(doc).encode()))


def node_lines(model) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Axial positions (m) and (y, z) DOF indices of the rotor nodes and of the casing
    nodes, each sorted along x: {"rotor": (x, idx[n, 2]), "casing": (x, idx[n, 2])}."""
    out = {}
    for name, nodes in (("rotor", model.rotor_nodes),
                        ("casing", [n for n in model.stator_nodes if n.startswith("casing")])):
        if not nodes:
            continue
        x = np.array([model.node_x[n] for n in nodes])
        idx = np.array([model.dofs[n][:2] for n in nodes])
        o = np.argsort(x)
        out[name] = (x[o], idx[o])
    return out


def critical_from_campbell(speeds_rpm: Sequence[float], frequencies_hz: Sequence[Sequence[float]],
                           whirl: Sequence[Sequence[str]]) -> list[float]:
    """Speeds (rpm) where the k-th forward-whirl line crosses 1X, interpolated linearly on
    the Campbell grid (``sim.modal.critical_speeds`` refines them on fresh eigensolutions)."""
    s = np.asarray(speeds_rpm, float)
    fwd = [[f for f, w in zip(fs, ws) if w == "F"] for fs, ws in zip(frequencies_hz, whirl)]
    if not fwd or len(s) < 2:
        return []
    out = []
    for k in range(min(len(f) for f in fwd)):
        h = np.array([fwd[i][k] for i in range(len(s))]) - s / 60.0
        idx = np.nonzero(np.sign(h[:-1]) != np.sign(h[1:]))[0]
        if len(idx):
            i = idx[0]
            out.append(float(s[i] - h[i] * (s[i + 1] - s[i]) / (h[i + 1] - h[i])))
    return sorted(out)


def _cache_path(kind: str, cfg: dict, speeds: np.ndarray, fmax: float, suffix: str) -> Path:
    """Where the linear model's results for this config and grid are kept between sessions."""
    key = hashlib.sha256(json.dumps([cfg, list(map(float, speeds)), fmax], sort_keys=True, default=str).encode())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "virtual-rotor-rig"
    return root / f"{kind}-{key.hexdigest()[:16]}{suffix}"


class LinearModel:
    """The model of the session's config, built on first use (``ensure``), its shapes and
    Campbell diagram from ``--campbell`` and the cache or else from the child; what becomes
    ready is drawn through ``panels``."""

    def __init__(self, state: ViewState, panels: Panels):
        self.s, self.panels = state, panels
        self.model = None
        self.nodes = None
        self.ods: tuple[np.ndarray, np.ndarray] | None = None    # (speeds rpm, Q[speed, dof])
        self.campbell: dict | None = None
        self._job = None                      # the child process of the linear-model work
        self._job_err = ""
        self._campbell_path: Path | None = None
        self._ods_path: Path | None = None
        self._campbell_logged = False

    def reset(self) -> None:
        """The rig's own config or speed range arrived: model, shapes and Campbell again."""
        self.stop()
        self._job = None
        self.model, self.ods = None, None
        if self.s.opt.campbell_file is None:
            self.campbell = None
        self._campbell_logged = False

    def stop(self) -> None:
        """End the child's work, if it is still running."""
        if self._job is not None and self._job.poll() is None:
            self._job.terminate()

    def ensure(self) -> bool:
        """True once the model is built (the first time: its static shape drawn, the child started)."""
        if self.model is None:
            try:
                from sim.model import build_model

                self.model = build_model(self.s.cfg)
                self.nodes = node_lines(self.model)
            except Exception as e:  # noqa: BLE001 - a config the model cannot build: no shape, no Campbell
                self.model = False
                self.panels.alert("warn", f"viewer: no linear model for the shape and Campbell ({e})")
            else:
                self.panels.shape_static(self.s.cfg, self.nodes)
                self._start_job()
        if self.ods is None and self._job is not None:
            self.ready(wait_ods=not self.s.live)       # a log waits the second it takes
        return bool(self.model)

    def _start_job(self) -> None:
        """The linear model's 1X shapes and Campbell diagram: from ``--campbell`` and the
        cache, else from a child process (niced, one BLAS thread) that writes them there."""
        opt = self.s.opt
        if opt.campbell_file is not None:
            try:
                from rig.bus.wire import json_value

                doc = json_value(Path(opt.campbell_file).read_bytes())
                if not isinstance(doc, dict) or not isinstance(doc.get("campbell", {}), dict):
                    raise ValueError("not the JSON of rig modal --json")
                self.campbell = doc
            except (OSError, ValueError) as e:
                self.panels.alert("warn", f"--campbell {opt.campbell_file}: {e}")
        ods_speeds = np.arange(0.0, self.s.rpm_max + 1e-9, opt.ods_rpm_step)
        camp_speeds = np.linspace(0.0, self.s.rpm_max, opt.campbell_speeds)
        self._ods_path = _cache_path("ods", self.s.cfg, ods_speeds, 0.0, ".npz")
        self._campbell_path = _cache_path("campbell", self.s.cfg, camp_speeds, opt.campbell_fmax_hz, ".json")
        self._load_files()
        if self.ods is not None and self.campbell is not None:
            return
        job = {"cfg": self.s.cfg, "ods_speeds_rpm": ods_speeds.tolist(), "ods_path": str(self._ods_path),
               "campbell_speeds_rpm": camp_speeds.tolist(), "fmax_hz": opt.campbell_fmax_hz,
               "campbell_path": None if self.campbell is not None else str(self._campbell_path)}
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._job = subprocess.Popen([sys.executable, "-m", model_job.__module__],
                                     stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     env=env, text=True)
        self._job.stdin.write(json.dumps(job, default=str))
        self._job.stdin.close()
        threading.Thread(target=self._read_job_err, args=(self._job,), daemon=True).start()

    def _read_job_err(self, proc) -> None:
        self._job_err = proc.stderr.read().strip()

    def _load_files(self) -> None:
        if self.ods is None and self._ods_path is not None and self._ods_path.exists():
            with contextlib.suppress(OSError, ValueError, KeyError):
                with np.load(self._ods_path, allow_pickle=False) as z:
                    self.ods = (z["speeds_rpm"], z["Q"])
        if self.campbell is None and self._campbell_path is not None and self._campbell_path.exists():
            with contextlib.suppress(OSError, ValueError):
                self.campbell = json.loads(self._campbell_path.read_text())

    def ready(self, wait: bool = False, wait_ods: bool = False) -> None:
        """Take what the child has written (``wait``: until it ends; ``wait_ods``: until the
        shapes are there); the Campbell diagram drawn once it is."""
        p = self._job
        if p is not None:
            t_end = time.monotonic() + 120.0
            while wait_ods and self.ods is None and p.poll() is None and time.monotonic() < t_end:
                time.sleep(0.05)
                self._load_files()
            if wait:
                p.wait()
            self._load_files()
            if p.poll() is not None:
                self._job = None
                if p.returncode != 0 and (self.ods is None or self.campbell is None):
                    err = self._job_err.splitlines()[-1] if self._job_err else ""
                    self.panels.alert("warn", f"viewer: linear model work failed (exit code {p.returncode}"
                                              + (f": {err}" if err else "") + ")")
        if self.campbell is not None and not self._campbell_logged:
            self._campbell_logged = True
            self.panels.campbell_model(self.campbell)


if __name__ == "__main__":
    model_job(**json.load(sys.stdin))

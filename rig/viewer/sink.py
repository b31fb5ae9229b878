"""Where a recording shows: a native viewer (spawned, or the one already listening), a web
viewer served on loopback, or an .rrd file (compacted when closed); PNG screenshots of an .rrd."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import uuid
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

from rig.errors import InputError
from rig.viewer.blueprint import blueprint
from rig.viewer.state import APP_ID, ViewOptions


def rerun_executable() -> str:
    """The ``rerun`` binary of the installed rerun-sdk (``RERUN_CLI_PATH`` if set), else the
    ``rerun`` launcher next to the interpreter or on PATH. The binary itself, so that ending
    the process we started ends the viewer (the launcher would leave it running)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if binary.is_file() and sys.platform != "darwin":
            return str(binary)
    except ImportError:
        pass
    here = Path(sys.executable).parent / "rerun"
    if here.exists():
        return str(here)
    found = shutil.which("rerun")
    if found is None:
        raise InputError("the 'rerun' executable was not found (pip install rerun-sdk)")
    return found


def viewer_env(env: dict | None = None) -> dict:
    """The environment of the Rerun processes: usage analytics off unless the user turned
    them on (RERUN_ANALYTICS=1)."""
    env = dict(os.environ if env is None else env)
    if not env.get("RERUN_ANALYTICS"):
        env["RERUN_ANALYTICS"] = "0"
    return env


def has_display(env: dict | None = None, platform: str | None = None) -> bool:
    env = os.environ if env is None else env
    platform = platform or sys.platform
    return platform in ("darwin", "win32") or bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def default_mode(from_log: bool, env: dict | None = None, platform: str | None = None) -> str:
    """``spawn`` where a display exists; otherwise ``save`` for a log, ``web`` live."""
    if has_display(env, platform):
        return "spawn"
    return "save" if from_log else "web"


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex((host, port)) == 0


def _wait_listening(host: str, port: int, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if _listening(host, port):
            return
        if proc.poll() is not None:
            raise InputError(f"rerun exited with code {proc.returncode} before listening on {host}:{port}")
        time.sleep(0.1)
    raise InputError(f"rerun did not listen on {host}:{port} within {timeout_s:.0f} s")


def _loopback(bind: str) -> str:
    return "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind


@dataclass
class Sink:
    """Where a recording goes: the stream, what to tell the user, a child process to end."""
    rec: rr.RecordingStream
    mode: str
    where: str
    proc: subprocess.Popen | None = None

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        if self.mode == "save":
            optimize_rrd(Path(self.where))
        if self.proc is not None and self.mode == "web":
            # the server we started, with anything it started (its own process group)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)


def open_sink(mode: str, *, opt: ViewOptions, save: Path | None = None, bind: str = "127.0.0.1",
              port: int = 9876, web_port: int = 9090, memory_limit: str = "2GB",
              name: str = "rig") -> Sink:
    """A recording stream with the blueprint, sent to a new native viewer (``spawn``, or the
    one already on ``port``), a web viewer served on ``bind`` (``web``) or a file (``save``)."""
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    rec.set_log_tick_enabled(False)
    rec.set_log_time_enabled(False)
    bp = blueprint(opt)
    env = viewer_env()
    proc = None
    if mode == "save":
        # no footer while streaming: its manifest of every chunk stays in memory until the
        # end (rerun #12623; ~200 MB in a 10-minute live session); Sink.close adds it
        rec.set_sinks(rr.FileSink(str(save), write_footer=False), default_blueprint=bp)
        where = str(save)
    elif mode in ("spawn", "web"):
        host = _loopback(bind)
        if mode == "spawn":
            if not _listening(host, port):
                cmd = [rerun_executable(), "--bind", bind, "--port", str(port), "--memory-limit", memory_limit,
                       "--expect-data-soon"]
                proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True)
                _wait_listening(host, port, proc)
            where = f"native viewer on {host}:{port}"
        else:
            cmd = [rerun_executable(), "--serve-web", "--bind", bind, "--port", str(port),
                   "--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit]
            proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            _wait_listening(host, port, proc)
            _wait_listening(host, web_port, proc)
            grpc = f"rerun+http://{host}:{port}/proxy"
            where = f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
        rec.set_sinks(rr.GrpcSink(f"rerun+http://{host}:{port}/proxy"), default_blueprint=bp)
    else:
        raise ValueError(f"mode: unknown '{mode}'")
    rec.send_blueprint(bp, make_active=True, make_default=True)
    rec.send_recording_name(name)
    return Sink(rec, mode, where, proc)


def optimize_rrd(path: Path) -> bool:
    """Compact the chunks of an .rrd in place (``rerun rrd optimize``): smaller, loaded fully
    before a viewer's first frames, and with the footer (chunk manifest) the streaming sink
    leaves out. The file is left as it was if that fails."""
    from rig.files import temporary_beside

    tmp = temporary_beside(path, ".optimizing")     # ours, made exclusively: rerun writes over it
    try:
        subprocess.run([rerun_executable(), "rrd", "optimize", str(path), "-o", str(tmp)], env=viewer_env(),
                       stdin=subprocess.DEVNULL, capture_output=True, timeout=600, check=True)
        tmp.replace(path)
        return True
    except (OSError, ValueError, subprocess.SubprocessError):
        tmp.unlink(missing_ok=True)
        return False


def screenshot(rrd: Path, png: Path, *, size: str = "1600x1000", timeout_s: float = 180.0) -> Path:
    """A PNG of the native viewer showing ``rrd``, rendered under Xvfb with software Vulkan
    (Debian: xvfb, mesa-vulkan-drivers)."""
    import tempfile

    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise InputError("Xvfb not found (apt-get install xvfb mesa-vulkan-drivers)")
    w, h = (int(v) for v in size.split("x"))
    r, wfd = os.pipe()
    # the pointer starts at the centre of the screen: make that lie off the window (drawn at
    # 2x here), so no hover box shows up in the picture
    x = subprocess.Popen([xvfb, "-displayfd", str(wfd), "-screen", "0", f"{4 * w + 200}x{4 * h + 200}x24",
                          "-nolisten", "tcp"],
                         pass_fds=[wfd], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(wfd)
    try:
        with os.fdopen(r) as f:
            display = f.readline().strip()
        if not display:
            raise InputError("Xvfb did not start")
        with tempfile.TemporaryDirectory() as runtime:
            env = viewer_env({**os.environ, "DISPLAY": f":{display}", "XDG_RUNTIME_DIR": runtime})
            env.pop("WAYLAND_DISPLAY", None)
            png = Path(png).resolve()
            subprocess.run([rerun_executable(), "--window-size", size, "--screenshot-to", str(png), str(Path(rrd).resolve())],
                           env=env, cwd=runtime, stdin=subprocess.DEVNULL, capture_output=True, timeout=timeout_s,
                           check=True)
    finally:
        x.terminate()
        x.wait(timeout=10)
    return png

"""The processes of the rig on the bus: ``rig run`` (live rig), ``rig record`` (recorder
node), ``rig replay`` and ``rig diagnose --live``. Signals, subprocesses and printing live
here; the loops are ``rig.source.pacing.run_live``, ``replay.recorder.Recorder``,
``replay.replayer.Replayer`` and ``rig.diagnostics.live.LiveAnalyzer``."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rig import bus
from rig.bus import wire
from rig.bus.stop import exit_code, stop_on_signals
from rig.cli.terminal import quoted
from rig.errors import InputError
from rig.source.scenario import Plan
from rig.source.simulated import compile_kernels


def _status_printer():
    """A status line: rewritten in place on a terminal, every 5 s as a new line otherwise."""
    tty = sys.stderr.isatty()
    last = [-1e9]

    def show(sim_s: float, rpm: float, lag_s: float) -> None:
        if not tty and sim_s - last[0] < 5.0:
            return
        last[0] = sim_s
        line = f"rig: t = {sim_s:7.2f} s  {rpm:6.0f} rpm  lag {lag_s * 1e3:6.1f} ms"
        print("\r" + line if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    return show


def run(plan: Plan, *, rig_id: str, speed_factor: float, record: Path | None, zenoh_config: str | None,
        view: bool = False) -> int:
    """The live rig running ``plan`` (rig.source.scenario: with a scenario or without); with
    ``record`` a recorder process, started once the model is built and the rig id is the
    rig's on the bus (``bus.Claim``), stopped last; with ``view`` a ``rig view`` (where it
    shows is its own default) that ends with the rig."""
    if line := plan.describe():
        print(line)
    cfg, profile = plan.cfg, plan.profile
    session = bus.node_session(cfg, zenoh_config)
    claim = bus.Claim(session, rig_id)        # checked once the model is built: the wait overlaps it
    viewer = recorder = None
    try:
        print("rig: building the model ...", file=sys.stderr)
        source = plan.source(rig_id=rig_id, start_ns=time.time_ns())
        compile_kernels(source.sim, source.fs_sim, lambda line: print(f"rig: {line}", file=sys.stderr))
        claim.check("stop it, or give this rig another id: --set rig.id=NAME")
        if view:
            cmd = [sys.executable, "-m", "rig", "view", "--exit-when-finished",
                   "--set", f"bus.endpoint={cfg['bus']['endpoint']}", "--set", f"rig.id={rig_id}"]
            if zenoh_config:
                cmd += ["--zenoh-config", zenoh_config]
            viewer = subprocess.Popen(cmd)
        if record is not None:
            cmd = [sys.executable, "-m", "rig", "record", "--out", str(record), "--keys", f"rig/{rig_id}/**",
                   "--set", f"bus.endpoint={cfg['bus']['endpoint']}"]
            if zenoh_config:
                cmd += ["--zenoh-config", zenoh_config]
            recorder = subprocess.Popen(cmd)
        if cfg["run"]["realtime"]:   # after the monitors are spawned (they stay normal); every thread, zenoh's too
            from rig.source.pacing import RT_PRIORITY, realtime_scheduling

            if why := realtime_scheduling():
                raise ValueError(f"run.realtime: {why}")
            print(f"rig: pacing and publishing under SCHED_RR priority {RT_PRIORITY}", file=sys.stderr)
        if recorder is not None and not _wait_token(session, f"rig/{rig_id}/node/recorder", 20.0, recorder):
            raise InputError(f"the recorder for {quoted(record)} did not come up")
        if viewer is not None and not _wait_token(session, f"rig/{rig_id}/node/viewer", 20.0, viewer):
            print("rig: the viewer did not come up; going on without it", file=sys.stderr)
        speeds = " → ".join(f"{v:.0f}" for i, v in enumerate(profile.rpm) if i == 0 or v != profile.rpm[i - 1])
        print(f"rig '{rig_id}': {source.duration_s:g} s, {speeds} rpm, blocks of {source.block_s * 1e3:.0f} ms at "
              f"×{speed_factor:g} wall-clock pace, on zenoh (keys rig/{rig_id}/...)", file=sys.stderr)
        with stop_on_signals() as stop:
            summary = _run_live(source, session, speed_factor, stop, recorder is not None,
                                bus.lease_s(zenoh_config))
        if sys.stderr.isatty():
            print(file=sys.stderr)
        cut = (f"; {summary.cut_off_blocks} blocks published while cut off from the router "
               f"({', '.join(f'{o:.1f}' for o in summary.outages)} s), up to {summary.at_risk_blocks} before"
               if summary.outages else "")
        if summary.dropped_blocks:
            from rig.source.pacing import HOLD_S

            cut += f"; {summary.dropped_blocks} blocks dropped (the link took nothing for {HOLD_S:g} s)"
        print(f"rig: {summary.blocks} blocks, {summary.sim_s:.1f} s simulated in {summary.wall_s:.1f} s wall;"
              f" publish lag p50 {summary.lag_p50_ms:.1f} ms, p99 {summary.lag_p99_ms:.1f} ms;"
              f" {summary.overruns} overruns ({summary.overruns_behind} with the simulation behind){cut}"
              f" ({summary.reason})")
    finally:
        claim.close()
        session.close()
        if recorder is not None:
            _finish(recorder)
        if viewer is not None:
            _finish(viewer)
    if record is not None:
        print(f"recorded {quoted(Path(record).resolve())}")
    return exit_code(summary.reason)


def _run_live(source, session, speed_factor, stop, wait, lease_s):
    from rig.source.pacing import run_live

    tty = sys.stderr.isatty()
    return run_live(source, session, speed_factor=speed_factor, stop=stop, lease_s=lease_s,
                    source_id=str(session.zid()),
                    wait_subscribers_s=5.0 if wait else 0.0, progress=_status_printer(),
                    log=lambda line: print(("\n" if tty else "") + line, file=sys.stderr, flush=True))


def _wait_token(session, key: str, timeout_s: float, proc: subprocess.Popen) -> bool:
    """Wait for the liveliness token ``key`` of the node ``proc`` started: False after the
    timeout, or at once when ``proc`` ends first."""
    seen = bus.StopFlag()
    sub = bus.watch_liveliness(session, key, lambda k, alive: alive and seen.set(k))
    t_end = time.monotonic() + timeout_s
    try:
        while not seen.wait(0.1):
            if proc.poll() is not None or time.monotonic() >= t_end:
                return False
        return True
    finally:
        sub.undeclare()


def _finish(proc: subprocess.Popen) -> None:
    """Let the recorder drain and close its file; interrupt it if it lingers."""
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30.0)


def record(cfg: dict, *, out: Path, key_expr: str, zenoh_config: str | None,
           split_mb: float | None, split_s: float | None, snapshot_before_s: float | None = None,
           snapshot_after_s: float | None = None, snapshot_only: bool = False) -> int:
    """The recorder node until SIGINT/SIGTERM or until the publishers finish or leave.
    In snapshot mode the key ``t`` on a terminal fires a snapshot too."""
    import queue

    from replay.recorder import record as record_loop
    from replay.snapshot import snapshot_name

    snapshots = snapshot_before_s is not None or snapshot_after_s is not None
    triggers: queue.Queue = queue.Queue()
    session = bus.node_session(cfg, zenoh_config)
    try:
        with stop_on_signals() as stop, _trigger_key(triggers, snapshots) as interactive:
            where = f"{out}" if not snapshot_only else ""
            if snapshots:
                where += (" + " if where else "") + (
                    f"snapshots {snapshot_name(out, 1).name}, ... ({snapshot_before_s or 0:g} s before, "
                    f"{snapshot_after_s or 0:g} s after a trigger on rig/<id>/control/snapshot, a diag alarm"
                    + (", or the key t" if interactive else "") + ")")
            print(f"record: {key_expr} → {where}", file=sys.stderr)
            s = record_loop(session, out, key_expr=key_expr, stop=stop,
                            split_bytes=None if split_mb is None else int(split_mb * 1e6),
                            split_s=split_s, snapshot_before_s=snapshot_before_s,
                            snapshot_after_s=snapshot_after_s, continuous=not snapshot_only,
                            triggers=triggers, log=lambda m: print(m, file=sys.stderr))
    finally:
        session.close()
    missing = sum(s.missing.values())
    on_disk = sum(f.stat().st_size for f in s.files if f.exists())
    files = (", ".join(quoted(f) for f in s.files) + f" ({on_disk / 1e6:.1f} MB)") if s.files else "no continuous file"
    snaps = f"; {len(s.snapshots)} snapshot file(s)" if snapshots else ""
    samples = f" ({sum(s.missing_samples.values())} samples)" if s.missing_samples else ""
    outages = (f"; cut off from the router {len(s.outages)}× ({', '.join(f'{o:.1f}' for o in s.outages)} s)"
               if s.outages else "")
    copies = f", {s.copies} replayed messages that came twice dropped" if s.copies else ""
    second = f", {s.second_source} messages of a second publisher skipped" if s.second_source else ""
    print(f"record: {s.messages} messages in {files}{snaps}; {missing} missing by "
          f"sequence{samples}, {s.skipped} foreign samples skipped{second}{copies}{outages}; finished: {s.reason}",
          file=sys.stderr)
    return 1 if s.reason.startswith(("disk full", "write failed")) else exit_code(s.reason)


@contextlib.contextmanager
def _trigger_key(triggers, enabled: bool):
    if not enabled:
        yield False
        return
    from rig.cli.keyboard import key_presses

    def on_key(ch: str) -> None:
        if ch == "t":
            triggers.put((time.time_ns(), "key t"))

    with key_presses(on_key) as interactive:
        yield interactive


def diagnose_live(cfg: dict, *, zenoh_config: str | None, window_s: float, hop_s: float,
                  params, channels: list[str] | None = None, f_m_hz: float | None = None) -> int:
    """``rig diagnose --live``: reports on ``rig/<id>/diag/<channel>`` for every window, an
    alert line when a channel's latched alarm (:class:`rig.diagnostics.live.Alarm`) is raised or
    cleared; until SIGINT/SIGTERM or the rig finishes."""
    from rig.diagnostics.live import Alarm, LiveAnalyzer

    rid = cfg["rig"]["id"]
    analyzer = LiveAnalyzer(window_s=window_s, hop_s=hop_s, params=params, rig_id=rid,
                            channels=channels, f_m_hz=f_m_hz)
    session = bus.node_session(cfg, zenoh_config)
    pubs: dict[str, object] = {}
    n_reports, latencies = 0, []
    alarms: dict[str, Alarm] = {}             # per channel, latched (ALARM_ON/OFF_WINDOWS)
    reason = "stopped"
    try:
        # a monitor must never slow the rig down: when it falls behind, samples are dropped
        # (counted) and the window restarts after the gap, instead of back-pressuring the bus
        inbox = bus.Inbox(session, f"rig/{rid}/**", drop_when_full=True)
        tok = bus.token(session, f"rig/{rid}/node/diag")
        mark = wire.source_mark(str(session.zid()))       # whose reports (replay.recorder.SourceGuard)
        publishers: dict[str, bool] = {}      # a dropped 'finished' status must not keep us up

        def on_live(key: str, alive: bool) -> None:
            if key.rsplit("/", 1)[-1] in ("rig", "replay"):
                publishers[key] = alive

        watch = bus.watch_liveliness(session, f"rig/{rid}/node/*", on_live)
        uplink = bus.Uplink()            # a dropped link or router takes the rig's token away for a while
        links = bus.RouterLinks(session)
        print(f"diagnose: live on rig/{rid}/sensor/* → rig/{rid}/diag/<channel>, {window_s:g} s windows "
              f"every {hop_s:g} s", file=sys.stderr)
        with stop_on_signals() as stop:
            while not stop.is_set():
                item = inbox.get(0.2)
                now = time.monotonic()          # after the wait: a token gone meanwhile is judged afresh
                for t_change, n_routers in links.changes():
                    if change := uplink.update(n_routers, t_change):
                        print("diagnose: cut off from the router, waiting for zenoh to reconnect" if change == "lost"
                              else f"diagnose: back on the router after {uplink.outages[-1]:.1f} s", file=sys.stderr)
                if item is None:
                    if uplink.left(list(publishers.values()), now):
                        reason = "publishers left the network"
                        break
                    continue
                key, schema, data, *_ = item
                if schema == "rig.v1.RigStatus":
                    try:
                        st = wire.decode(wire.pb.RigStatus, data)
                    except ValueError:
                        continue
                    if st.state == "finished" and st.node in ("rig", "replay"):
                        reason = f"{st.node} finished"
                        break
                for rep in analyzer.feed(key, schema, data):
                    topic = analyzer.topic(rep.channel)
                    p = pubs.get(topic)
                    if p is None:
                        p = pubs[topic] = bus.data_publisher(session, topic, "rig.v1.DiagReport")
                    p.put(rep.SerializeToString(), attachment=mark)
                    n_reports += 1
                    latencies.append(rep.latency_s)
                    if alarms.setdefault(rep.channel, Alarm()).update(rep.detected):
                        _alert(rep)
            else:
                reason = stop.reason or "stopped"
        inbox.close()
        watch.undeclare()
        tok.undeclare()
        links.close()
    finally:
        session.close()
    lat = np.array(latencies) if latencies else np.zeros(1)
    print(f"diagnose: {n_reports} reports, latency p50 {np.percentile(lat, 50) * 1e3:.0f} ms, "
          f"p99 {np.percentile(lat, 99) * 1e3:.0f} ms; {analyzer.skipped} messages skipped, "
          f"{inbox.dropped} dropped (behind); {reason}",
          file=sys.stderr)
    return exit_code(reason)


def _alert(rep) -> None:
    if rep.detected:
        sb = ", ".join(f"{'+' if s.k > 0 else '−'}{abs(s.k)}f_r {100 * s.ratio_to_1x:.0f} %"
                       for s in rep.sidebands if abs(s.k) == 1)
        print(f"diagnose: ALERT {rep.channel}: f_M {rep.f_m_hz:.1f} Hz ({100 * rep.amp_f_m / rep.amp_1x:.0f} % "
              f"of 1X, SNR {rep.snr_f_m_db:.0f} dB) with {sb} at {rep.rpm:.0f} rpm", file=sys.stderr)
    else:
        print(f"diagnose: clear {rep.channel}: no f_M ± f_r at {rep.rpm:.0f} rpm", file=sys.stderr)


REPLAY_KEYS = {" ": "toggle", "s": "step", "q": "quit", "+": "faster", "-": "slower"}


def replay(cfg: dict, *, files: list[Path], options, zenoh_config: str | None, paused: bool = False,
           wait_subscribers_s: float = 2.0) -> int:
    """``rig replay``: a log back on the bus; keys space/s/q/+/- on a terminal."""
    import queue

    from replay.reader import LogFiles
    from replay.replayer import waits_note
    from replay.replayer import replay as replay_loop
    from replay.replayer import rig_id, window

    with LogFiles(files) as log:
        for line in log.check():          # corrupt: one line, exit 2; truncated: say so, go on
            print(f"replay: warning: {line}", file=sys.stderr)
        window(log, options)              # options that do not fit the log: before the bus
        commands: queue.Queue = queue.Queue()
        session = bus.node_session(cfg, zenoh_config)
        keep = bus.key_filter(options.keys) if options.keys else None
        claims = [bus.Claim(session, rid) for rid in sorted({rig_id(t) for t in log.topics()
                                                             if rig_id(t) and (keep is None or keep(t))})]
        try:
            for c in claims:
                c.check("stop it before replaying this log, or replay onto another bus (--set bus.endpoint=...)")
            with stop_on_signals() as stop, _keys(commands) as interactive:
                what = " + ".join(str(p) for p in log.paths)
                pace = "as fast as the consumers take" if options.max_speed else f"×{options.rate:g}"
                print(f"replay: {what} ({log.duration_s:.1f} s) {pace}"
                      + ("; keys: space pause/resume, s step, +/- rate, q quit" if interactive else ""),
                      file=sys.stderr)
                s = replay_loop(session, log, options, stop=stop, commands=commands, paused=paused,
                                wait_subscribers_s=wait_subscribers_s, on_status=_replay_status_printer(),
                                log_line=lambda m: print(("\n" if sys.stderr.isatty() else "") + m,
                                                         file=sys.stderr))
        finally:
            for c in claims:
                c.close()
            session.close()
        if sys.stderr.isatty():
            print(file=sys.stderr)
        for line in log.check():
            print(f"replay: {line}", file=sys.stderr)
    timing = "" if options.max_speed else f"; lag p50 {s.lag_p50_ms:.2f} ms, p99 {s.lag_p99_ms:.2f} ms"
    loops = f", {s.passes} passes" if options.loop else ""
    print(f"replay: {s.messages} messages ({s.bytes / 1e6:.1f} MB) in {s.wall_s:.2f} s wall"
          f" ({s.bytes / 1e6 / max(s.wall_s, 1e-9):.0f} MB/s){loops}{timing}"
          + (f"; {s.skipped} not protobuf, skipped" if s.skipped else "") + waits_note(s) + f" ({s.reason})")
    return exit_code(s.reason)


@contextlib.contextmanager
def _keys(commands):
    from rig.cli.keyboard import key_presses

    with key_presses(lambda ch: ch in REPLAY_KEYS and commands.put(REPLAY_KEYS[ch])) as interactive:
        yield interactive


def _replay_status_printer():
    tty = sys.stderr.isatty()
    last = [-1e9]

    def show(player, state: str) -> None:
        now = time.monotonic()
        if not tty and now - last[0] < 5.0 and state in ("running", "paused", "waiting"):
            return
        last[0] = now
        rate = "max" if player.max_speed else f"×{player.rate:g}"
        line = f"replay: {state:8s} t = {player.position_s:8.2f} s  {rate:>6s}  {player.released} messages"
        print("\r" + line if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    return show

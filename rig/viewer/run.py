"""``rig view``: the recording built from a log (as fast as it reads) or from the bus (live,
until stopped), into the sink the user chose."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from rig.bus import wire
from rig.viewer import data as vd
from rig.viewer.app import RigViewer
from rig.viewer.sink import Sink, default_mode, open_sink
from rig.viewer.state import ViewOptions, rss_mb


def view_log(paths: Iterable[Path], cfg: dict, sink: Sink, *, opt: ViewOptions, rig_id: str | None = None,
             progress=None) -> dict:
    """The recording of a log, as fast as it reads (``rig view --from``)."""
    from replay.reader import iter_messages, read_meta

    paths = [Path(p) for p in paths]
    meta = read_meta(paths)
    rid = rig_id or vd.parse_meta(meta)["rig_id"] or cfg.get("rig", {}).get("id", wire.DEFAULT_RIG_ID)
    v = RigViewer(sink.rec, cfg, rig_id=rid, options=opt, live=False, snapshots=False)
    v.set_meta(meta)
    t0 = time.perf_counter()
    for i, (topic, schema, data, log_ns) in enumerate(iter_messages(paths)):
        v.ingest(topic, schema, data, log_ns)
        if progress is not None and i % 2000 == 0:
            progress(v.state.t_latest)
    s = v.finish()
    s["wall_s"] = time.perf_counter() - t0
    return s


def view_live(session, cfg: dict, sink: Sink, *, opt: ViewOptions, rig_id: str, stop,
              duration_s: float | None = None, exit_when_finished: bool = False, log=None,
              status_every_s: float = 10.0) -> dict:
    """The live viewer: subscribe to ``rig/<id>/**`` and log until ``stop``, the duration or
    (optionally) the rig's ``finished``. A full inbox drops (and counts) rather than slow the rig."""
    from rig import bus

    inbox = bus.Inbox(session, f"rig/{rig_id}/**", maxsize=8192, drop_when_full=True)
    tok = bus.token(session, f"rig/{rig_id}/node/viewer")     # subscribed: a rig run --view waits for it
    v = RigViewer(sink.rec, cfg, rig_id=rig_id, options=opt, live=True, snapshots=sink.mode != "save")
    if sink.mode == "save":
        v.opt.refresh_s = 30.0
    meta_box: dict = {}
    meta_key = wire.topic(rig_id, "meta")

    def ask_meta():
        while not stop.is_set() and "meta" not in meta_box:
            raw = bus.query(session, meta_key, timeout_s=2.0)
            if raw:
                with contextlib.suppress(ValueError):
                    meta_box["meta"] = wire.json_value(raw)
                    return
            stop.wait(1.0)

    threading.Thread(target=ask_meta, name="meta", daemon=True).start()
    t_start = time.monotonic()
    finished_at = None
    t_line, c_line = t_start, dict(v.state.counts)
    try:
        while not stop.is_set():
            item = inbox.get(0.05)
            if item is not None:
                v.ingest(*item[:4])
                for _ in range(256):            # drain what is there before the wall-clock work
                    item = inbox.get(0.0) if inbox.qsize() else None
                    if item is None:
                        break
                    v.ingest(*item[:4])
            if "meta" in meta_box and v.state.meta is None:
                v.set_meta(meta_box["meta"])
            v.state.counts["dropped"] = inbox.dropped
            v.poll()
            now = time.monotonic()
            if log is not None and now - t_line >= status_every_s:
                dt, c = now - t_line, v.state.counts
                log(f"view: {now - t_start:6.0f} s  {(c['samples'] - c_line['samples']) / dt / 1e3:6.1f} kS/s  "
                    f"lag p50 {v.state.lag.percentile_ms(50):.0f} ms, max {v.state.lag_line_max_s * 1e3:.0f} ms (last "
                    f"{dt:.0f} s)  "
                    f"queue {inbox.qsize()}  dropped {c['dropped']}  missing {c['missing']}  "
                    f"memory {rss_mb():.0f} MB")
                t_line, c_line, v.state.lag_line_max_s = now, dict(c), 0.0
            if duration_s is not None and now - t_start >= duration_s:
                stop.set("duration")
            if exit_when_finished and v.state.rig_status.get("state") == "finished":
                finished_at = finished_at or now
                if now - finished_at > 1.0:
                    stop.set("rig finished")
    finally:
        tok.undeclare()
        inbox.close()
    s = v.finish()
    s["wall_s"] = time.monotonic() - t_start
    s["reason"] = stop.reason
    return s


def run_view(cfg: dict, *, from_paths: list[Path] | None, mode: str | None, save: Path | None,
             bind: str, port: int, web_port: int, memory_limit: str, opt: ViewOptions,
             duration_s: float | None, exit_when_finished: bool, zenoh_config: str | None) -> int:
    """``rig view``: pick where it shows, then build the recording from a log or the bus."""
    from rig.bus.stop import exit_code, stop_on_signals

    mode = mode or default_mode(bool(from_paths))
    if mode == "save" and save is None:
        save = Path(from_paths[0]).with_suffix(".rrd") if from_paths else Path("rig-view.rrd")
    rig_id = cfg.get("rig", {}).get("id", wire.DEFAULT_RIG_ID)
    name = f"{Path(from_paths[0]).name}" if from_paths else f"rig {rig_id} live"
    sink = open_sink(mode, opt=opt, save=save, bind=bind, port=port, web_port=web_port,
                     memory_limit=memory_limit, name=name)
    print(f"view: {'web viewer at ' if mode == 'web' else ''}{sink.where}", file=sys.stderr, flush=True)
    reason = ""
    try:
        if from_paths:
            s = view_log(from_paths, cfg, sink, opt=opt)
            print(f"view: {s['data_s']:.1f} s of data ({s['blocks']} blocks, {s['samples'] / 1e6:.1f} M samples) "
                  f"in {s['wall_s']:.1f} s ({s['data_s'] / max(s['wall_s'], 1e-9):.1f}x real time); "
                  f"{s['missing']} blocks missing, {s['undecodable']} undecodable, {s['refused']} refused, "
                  f"{s['diag']} diag reports ({s['diag_bad']} skipped)", file=sys.stderr)
        else:
            from rig import bus

            session = bus.node_session(cfg, zenoh_config)
            try:
                with stop_on_signals() as stop:
                    print(f"view: rig/{rig_id}/** on zenoh; Ctrl-C ends", file=sys.stderr, flush=True)
                    s = view_live(session, cfg, sink, opt=opt, rig_id=rig_id, stop=stop, duration_s=duration_s,
                                  exit_when_finished=exit_when_finished,
                                  log=lambda m: print(m, file=sys.stderr, flush=True))
            finally:
                session.close()
            print(f"view: {s['blocks']} blocks ({s['samples'] / 1e6:.1f} M samples, {s['data_s']:.1f} s of data) "
                  f"in {s['wall_s']:.1f} s; lag p50 {s['lag_p50_ms']:.0f} ms, p99 {s['lag_p99_ms']:.0f} ms, "
                  f"max {s['lag_max_ms']:.0f} ms; {s['dropped']} dropped, {s['missing']} missing, "
                  f"{s['undecodable']} undecodable, {s['refused']} refused, {s['diag']} diag reports "
                  f"({s['diag_bad']} skipped); "
                  f"memory {s['rss_start_mb']:.0f} → {s['rss_mb']:.0f} MB; finished: {s['reason'] or 'stopped'}",
                  file=sys.stderr)
            reason = s["reason"] or ""
    finally:
        sink.close()
    if mode == "save":
        print(f"wrote {save}", file=sys.stderr)
    return exit_code(reason)

"""Soak test of the live rig with the recorder: does it hold real time for M minutes?

    PYTHONPATH=. .venv/bin/python bench/bench_live_soak.py [--minutes 10] [--profile ramp|updown]
                                                          [--out run.mcap] [--set KEY=VALUE ...]

Runs ``rig run --record F.mcap`` as a subprocess on a free loopback port (never 7447) for M
minutes of the rig, then reads F.mcap with the plain mcap reader (messages decoded from the
file's own schemas by mcap_protobuf, none of our code) and reports, against the issue's
targets (publish lag p99 < 50 ms, no drift over 10 minutes, overruns counted):

- latency per sensor block = log_time (the recorder's receive time) − (publish_time + block
  duration), i.e. receive − the end of the block's last sample; p50/p99 over the run and per
  minute; drift = slope of a straight line through it over time, in ms per 10 min;
- the rig's own publish lag (Pacer: last put of a block returned − due), from its summary
  line, and the overruns of the last ``RigStatus`` in the file;
- the machine's own floor over the same minutes (``replay.timing.Floor``, started when the
  rig's first status line comes: a plain process sleeping to each block's due time and
  handing it to another through a pipe, no zenoh and none of our code): how late it had
  each, p50/p99/max, beside the rig's publish lag, so a p99 is judged against what this
  machine lets any process do then;
- gaps by sequence per topic (and messages per topic against the blocks the rig made);
- RSS (VmRSS of /proc/<pid>/status, sampled every 2 s) of the rig and of its recorder
  process (and of the monitors, with ``--with-diag``/``--with-viewer``) at the start (the
  rig's first status line), after the first minute (caches and buffers warmed up), at the
  end (the last sample before each printed its summary) and per minute, their peak, and
  their CPU use; the monitors' last line (their summary).

Profiles: the default profile is 1000 → 7000 → 1000 rpm in 2 min and ``rig run`` cannot
repeat it, so ``ramp`` (default) runs ``--ramp 1000:7000 --duration 60·M`` and ``updown`` the
default shape stretched with ``--set run.ramp_up_s=30·M --set run.ramp_down_s=30·M``; with
M ≤ 2 ``default`` cuts the default profile (``--duration 60·M``).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:            # this checkout's modules, not an installed copy
    sys.path.insert(0, str(ROOT))
from rig.config import load_config  # noqa: E402
from replay.timing import Floor  # noqa: E402
from _common import free_endpoint, table  # noqa: E402
CLK_TCK = os.sysconf("SC_CLK_TCK")


def rss_kb(pid: int) -> int | None:
    """VmRSS of a process in kB, None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


class Watch:
    """Samples RSS and CPU of the rig and its recorder child every ``period_s``."""

    def __init__(self, pid: int, period_s: float = 2.0):
        self.pid, self.period_s = pid, period_s
        self.rec_pid: int | None = None
        self.samples: list[tuple[float, int | None, int | None, float | None, float | None, float]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.rec_pid is None:
                for c in children(self.pid):
                    if " record " in f" {cmdline(c)} ":
                        self.rec_pid = c
            rp = self.rec_pid
            self.samples.append((time.monotonic(), rss_kb(self.pid), rss_kb(rp) if rp else None,
                                 cpu_s(self.pid), cpu_s(rp) if rp else None, os.getloadavg()[0]))
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join()


def read_mcap(path: Path) -> dict:
    """Per sensor block (time since the first block s, latency ns), per-topic sequences,
    the statuses and the metadata, from the file alone."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    seqs: dict[str, list[int]] = defaultdict(list)
    t_s, lat_ns, statuses = [], [], []
    first = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for _sch, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            seqs[ch.topic].append(msg.sequence)
            if "/sensor/" in ch.topic:
                end = msg.publish_time + round(len(dec.counts) * 1e9 / dec.sample_rate_hz)
                first = msg.publish_time if first is None else min(first, msg.publish_time)
                t_s.append(msg.publish_time)
                lat_ns.append(msg.log_time - end)
            elif ch.topic.endswith("/status"):
                statuses.append((msg.log_time, dec))
    t = (np.asarray(t_s, np.int64) - (first or 0)) / 1e9
    statuses.sort(key=lambda x: x[0])
    return {"t_s": t, "lat_ms": np.asarray(lat_ns, np.float64) / 1e6, "seqs": seqs,
            "statuses": [d for _, d in statuses], "meta": meta}


def gaps(seqs: list[int]) -> tuple[int, int]:
    """(missing, duplicates or out of order) in one topic's sequence numbers (file order
    is by chunk, so sort first: a reordering inside the file is not a loss)."""
    s = np.sort(np.asarray(seqs, np.int64))
    d = np.diff(s)
    return int(np.sum(d[d > 1] - 1)), int(np.sum(d < 1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="minutes of rig time (default 10)")
    ap.add_argument("--profile", choices=["ramp", "updown", "default"], default="ramp")
    ap.add_argument("--out", default=None, help="keep the MCAP here (default: a temp file, deleted)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to rig run")
    ap.add_argument("--with-diag", action="store_true", help="run `rig diagnose --live` beside it")
    ap.add_argument("--with-viewer", action="store_true",
                    help="run `rig view --save` (a headless Rerun recording) beside it")
    a = ap.parse_args(argv)
    dur = a.minutes * 60.0
    floor_block_s = float(load_config(sets=a.set)["run"]["block_s"])   # the floor's schedule: the rig's
    if a.profile == "default" and a.minutes > 2:
        ap.error("--profile default is 2 min long; use ramp or updown for more")
    prof = {"ramp": ["--ramp", "1000:7000", "--duration", f"{dur:g}"],
            "updown": ["--set", f"run.ramp_up_s={dur / 2:g}", "--set", f"run.ramp_down_s={dur / 2:g}"],
            "default": ["--duration", f"{dur:g}"]}[a.profile]
    tmp = tempfile.TemporaryDirectory(prefix="soak_")
    out = Path(a.out) if a.out else Path(tmp.name) / "soak.mcap"
    ep = free_endpoint()
    cmd = [sys.executable, "-m", "rig", "run", "--record", str(out), "--set", f"bus.endpoint={ep}",
           *prof, *[x for s in a.set for x in ("--set", s)]]
    load0 = os.getloadavg()
    print(f"soak: {' '.join(shlex.quote(c) for c in cmd[1:])}", file=sys.stderr, flush=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # the other nodes first (consumers come up before the publisher), then the rig
    others: dict[str, subprocess.Popen] = {}
    if a.with_diag:
        others["rig diagnose --live"] = subprocess.Popen(
            [sys.executable, "-m", "rig", "diagnose", "--live", "--set", f"bus.endpoint={ep}"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if a.with_viewer:
        others["rig view --save"] = subprocess.Popen(
            [sys.executable, "-m", "rig", "view", "--save", str(Path(tmp.name) / "soak.rrd"),
             "--exit-when-finished", "--set", f"bus.endpoint={ep}"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # their stderr read as it comes: a pipe nobody reads fills (64 kB) and the node blocks in
    # its next print (the diagnostics' alert lines reach that in ~6 minutes)
    other_lines: dict[str, list[str]] = {k: [] for k in others}

    def drain(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line.rstrip())

    drains = [threading.Thread(target=drain, args=(q.stderr, other_lines[k]), daemon=True)
              for k, q in others.items()]
    for th in drains:
        th.start()
    other_rss: dict[str, list[tuple[float, int | None, float | None]]] = {k: [] for k in others}
    stop_other = threading.Event()

    def watch_others():
        while not stop_other.is_set():
            for k, q in others.items():
                other_rss[k].append((time.monotonic(), rss_kb(q.pid), cpu_s(q.pid)))
            stop_other.wait(2.0)

    threading.Thread(target=watch_others, daemon=True).start()
    if others:
        time.sleep(8.0)
    t_launch = time.monotonic()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watch = Watch(p.pid)
    lines: list[tuple[float, str, str]] = []
    t_running = [None]

    def pump(stream, name):
        for line in stream:
            now = time.monotonic()
            lines.append((now, name, line.rstrip()))
            if t_running[0] is None and line.startswith("rig: t ="):
                t_running[0] = now
            if not line.startswith("rig: t ="):
                print(f"  [{name}] {line.rstrip()}", file=sys.stderr, flush=True)

    pumps = [threading.Thread(target=pump, args=(p.stdout, "out"), daemon=True),
             threading.Thread(target=pump, args=(p.stderr, "err"), daemon=True)]
    for th in pumps:
        th.start()
    floor = None
    while p.poll() is None and t_running[0] is None:
        time.sleep(0.02)
    if t_running[0] is not None:            # the rig's blocks are due every block_s from now on
        floor = Floor(np.arange(1, int(dur / floor_block_s)) * floor_block_s, lead_s=floor_block_s)
    try:
        rc = p.wait(timeout=dur + 300)
    except subprocess.TimeoutExpired:
        p.terminate()
        rc = p.wait(timeout=60)
    for th in pumps:
        th.join(5)
    watch.stop()
    t_end = time.monotonic()
    for k, q in others.items():
        try:
            q.wait(timeout=60)
        except subprocess.TimeoutExpired:
            print(f"soak: {k} did not end within 60 s of the rig; terminated", file=sys.stderr)
            q.terminate()
            try:
                q.wait(timeout=30)
            except subprocess.TimeoutExpired:
                q.kill()
                q.wait()
    stop_other.set()
    for th in drains:
        th.join(5)
    floor_ms = floor.result(timeout_s=120.0)[1] * 1e3 if floor is not None else np.array([])
    if rc != 0 or not out.exists():
        print(f"soak: rig run exited with {rc}; no result", file=sys.stderr)
        return 1

    # ------------------------------------------------------------------ the file
    r = read_mcap(out)
    t, lat = r["t_s"], r["lat_ms"]
    slope_ms_per_s, _ = np.polyfit(t, lat, 1) if len(t) > 2 else (float("nan"), float("nan"))
    win = np.floor(t / 10.0).astype(int)         # drift of the typical block: 10 s medians, fitted
    wk = np.unique(win)
    wmed = np.array([np.median(lat[win == k]) for k in wk])
    med_slope = np.polyfit(wk * 10.0 + 5.0, wmed, 1)[0] if len(wk) > 2 else float("nan")
    minute = np.floor(t / 60.0).astype(int)
    first_min, last_min = lat[minute == 0], lat[minute == minute.max()]
    rig_id = next((k.split("/")[1] for k in r["seqs"] if k.startswith("rig/")), "virtual")
    meta = r["meta"].get(f"rig/{rig_id}/meta", {})
    import json
    cal = json.loads(meta["calibration"]) if "calibration" in meta else {}
    delay_ms = 1e3 * max((c["antialias"]["delay_s"] for c in cal.values() if c["antialias"]["delay_removed"]),
                         default=0.0)
    block_s = json.loads(meta["block_s"]) if "block_s" in meta else 0.04
    last = r["statuses"][-1] if r["statuses"] else None
    max_status_lag = max((s.lag_s for s in r["statuses"]), default=float("nan")) * 1e3

    summary = next((ln for _, n, ln in lines if n == "out" and ln.startswith("rig: ") and "blocks" in ln), "")
    m = re.search(r"p50 ([\d.]+) ms, p99 ([\d.]+) ms; (\d+) overruns", summary)
    pub50, pub99, pub_over = (float(m[1]), float(m[2]), int(m[3])) if m else (float("nan"),) * 3
    rec_line = next((ln for _, n, ln in lines if ln.startswith("record: ") and "messages" in ln), "")

    # ------------------------------------------------------------------ processes
    s = watch.samples
    t0 = t_running[0] or t_launch
    start = next((x for x in s if x[0] >= t0 and x[1] and x[2]), None)
    # the end: the last sample before the process printed its summary (after it, the
    # process tears down and frees memory)
    t_rig_done = next((t for t, n, ln in lines if n == "out" and ln.startswith("rig: ") and "blocks" in ln), t_end)
    t_rec_done = next((t for t, _, ln in lines if ln.startswith("record: ") and "messages" in ln), t_end)
    end_rig = next((x for x in reversed(s) if x[1] and x[0] < t_rig_done), None)
    end_rec = next((x for x in reversed(s) if x[2] and x[0] < t_rec_done), None)

    def cpu_pct(i):
        xs = [x for x in s if x[i] is not None and x[0] >= t0]
        return 100 * (xs[-1][i] - xs[0][i]) / (xs[-1][0] - xs[0][0]) if len(xs) > 1 else float("nan")

    # RSS series (time, kB) of every process from the rig's first status line to its end
    series = {"rig run": [(x[0], x[1]) for x in s if x[1] and start and x[0] >= start[0] and x[0] <= end_rig[0]]
              if end_rig else [],
              "rig record (child)": [(x[0], x[2]) for x in s if x[2] and start and x[0] >= start[0]
                                     and x[0] <= end_rec[0]] if end_rec else []}
    cpus = {"rig run": cpu_pct(3), "rig record (child)": cpu_pct(4)}
    for k, xs in other_rss.items():
        xs = [x for x in xs if x[1] and x[0] >= t0 and x[0] <= t_rig_done]
        series[k] = [(x[0], x[1]) for x in xs]
        cpus[k] = 100 * (xs[-1][2] - xs[0][2]) / (xs[-1][0] - xs[0][0]) if len(xs) > 1 else float("nan")

    def at(xs, t):           # the sample nearest to time t
        return min(xs, key=lambda x: abs(x[0] - t))[1]

    rss_rows, minute_rows = [], []
    for k, xs in series.items():
        if len(xs) < 2:
            continue
        r0, r1, r_end = xs[0][1], at(xs, t0 + 60.0), xs[-1][1]
        rss_rows.append([k, f"{r0 / 1024:.0f}", f"{r_end / 1024:.0f}", f"{max(x[1] for x in xs) / 1024:.0f}",
                         f"{(r_end - r0) / 1024:+.0f} ({100 * (r_end - r0) / r0:+.0f} %)",
                         f"{(r_end - r1) / 1024:+.0f} ({100 * (r_end - r1) / r1:+.0f} %)", f"{cpus[k]:.0f}"])
        minute_rows.append([k] + [f"{at(xs, t0 + 60.0 * m) / 1024:.0f}" for m in range(int(a.minutes) + 1)])

    # ------------------------------------------------------------------ report
    n_blocks = last.blocks if last is not None else 0
    topic_rows = []
    for topic in sorted(r["seqs"]):
        miss, dup = gaps(r["seqs"][topic])
        topic_rows.append((topic, len(r["seqs"][topic]), miss, dup))
    tot_miss = sum(x[2] for x in topic_rows)
    tot_dup = sum(x[3] for x in topic_rows)
    short = [x[0] for x in topic_rows if not x[0].endswith("/status") and "/diag/" not in x[0] and x[1] != n_blocks]
    pct = lambda a, q: float(np.percentile(a, q)) if len(a) else float("nan")   # noqa: E731
    drift = slope_ms_per_s * 600
    rows = [
        ["latency p50 (log_time − block end), ms", f"{pct(lat, 50):.2f}", ""],
        ["latency p99, ms", f"{pct(lat, 99):.2f}", "< 50"],
        ["latency max, ms", f"{lat.max():.1f}" if len(lat) else "-", ""],
        ["drift of 10-s medians (fit slope), ms per 10 min", f"{med_slope * 600:+.2f}", "≈ 0"],
        ["drift of all blocks (least squares), ms per 10 min", f"{drift:+.2f}", "≈ 0"],
        ["median 1st minute → last minute, ms", f"{pct(first_min, 50):.2f} → {pct(last_min, 50):.2f}", ""],
        ["rig publish lag p50 / p99 (its summary), ms", f"{pub50:.1f} / {pub99:.1f}", "p99 < 50"],
        ["machine floor alongside, late p50 / p99 / max, ms",
         f"{pct(floor_ms, 50):.2f} / {pct(floor_ms, 99):.1f} / {floor_ms.max() if len(floor_ms) else float('nan'):.1f}", ""],
        ["rig publish lag p99 / floor p99", f"{pub99 / pct(floor_ms, 99):.2f}" if len(floor_ms) else "-", ""],
        ["max lag_s in RigStatus, ms", f"{max_status_lag:.1f}", ""],
        ["overruns (last RigStatus)", f"{last.overruns}" if last else "-", "counted"],
        ["blocks (last RigStatus), state", f"{n_blocks}, {last.state} ({last.message})" if last else "-", ""],
        ["sim time / wall (rig)", f"{last.sim_ns / 1e9:.1f} s" if last else "-", ""],
        ["gaps by sequence (all topics)", f"{tot_miss} missing, {tot_dup} dup/reordered", "0"],
        ["topics with ≠ blocks messages", ", ".join(short) or "none", "none"],
        ["sensor blocks in the file", f"{len(lat)} (= 8 × {len(lat) // 8})", ""],
    ]
    prof_txt = {"ramp": f"ramp 1000 → 7000 rpm over {dur:g} s", "updown": f"1000 → 7000 → 1000 rpm over {dur:g} s",
                "default": f"default profile cut to {dur:g} s"}[a.profile]
    loads = [x[5] for x in s]
    with_txt = "".join(f" + {k}" for k in others)
    table(f"live soak: rig run --record{with_txt}, {a.minutes:g} min ({prof_txt}), {' '.join(a.set) or 'default rig'}",
          ["figure", "value", "target"], rows,
          [f"block {block_s * 1e3:g} ms; the anti-alias delay removed from the time stamps ({delay_ms:.3f} ms) is "
           "inside the latency",
           summary or "rig: no summary line",
           f"{rec_line}" if rec_line else "recorder: no summary line",
           *(next((ln for ln in reversed(other_lines[k]) if ln.startswith(k.split()[1] + ": ")),
                  f"{k}: no summary line") for k in others),
           f"wall {t_end - t_launch:.0f} s from launch; load 1-min {load0[0]:.2f} before, mean {np.mean(loads):.2f} "
           f"max {np.max(loads):.2f} during, {os.getloadavg()[0]:.2f} after; nproc {os.cpu_count()}"])
    per_min = []
    for k in range(int(minute.max()) + 1 if len(minute) else 0):
        lm = lat[minute == k]
        per_min.append([k, len(lm), f"{pct(lm, 50):.2f}", f"{pct(lm, 99):.2f}", f"{lm.max():.1f}",
                        int(np.sum(lm > block_s * 1e3))])
    table("latency per minute of rig time (sensor blocks, ms)",
          ["minute", "blocks", "p50", "p99", "max", "> 1 block late"], per_min)
    table("processes (VmRSS MB at the rig's first status line and before each printed its summary; "
          "CPU % of one core while running)",
          ["process", "RSS start", "RSS end", "RSS peak", "Δ", "Δ after 1 min", "CPU %"], rss_rows)
    table("VmRSS (MB) per minute of rig time", ["process", *map(str, range(int(a.minutes) + 1))], minute_rows)
    print("\n  reproduce: PYTHONPATH=. .venv/bin/python bench/bench_live_soak.py "
          + " ".join(shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:])))
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

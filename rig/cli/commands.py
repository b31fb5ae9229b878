"""``rig modal`` and ``rig simulate`` (a plan, with a scenario or without, to NPZ or MCAP):
run the model, print a summary, write files. Numerics live in sim/."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rig.cli.terminal import progress, quoted, run_line, say
from rig.errors import InputError

if TYPE_CHECKING:
    from rig.source.scenario import Plan

STATIONS = ("disk1", "disk2", "support3", "frame3")


def modal(cfg: dict, *, json_path: Path | None = None, plot_path: Path | None = None,
          max_rpm: float = 7000.0, n_speeds: int = 29) -> int:
    """Campbell diagram, critical speeds and the stator local mode of the linear model."""
    from rig.modal import campbell_doc
    from sim.model import build_model

    doc, camp = campbell_doc(build_model(cfg), np.linspace(0.0, max_rpm, n_speeds), fmax_hz=450.0)
    crit, f_st0, f_st1 = doc["critical_speeds_rpm"], doc["stator_mode_hz"], doc["stator_mode_hz_at_max_rpm"]
    print(f"critical speeds (forward whirl × 1X): {', '.join(f'{c:.0f} rpm' for c in crit) or 'none'}")
    print(f"stator local mode (3# Frame): {f_st0:.1f} Hz at 0 rpm, {f_st1:.1f} Hz at {max_rpm:.0f} rpm "
          f"({100 * (f_st1 / f_st0 - 1):+.2f} %)")
    print("modes at 0 rpm below 450 Hz:", ", ".join(f"{f:.1f}" for f in camp.frequencies_hz[0][::2]), "Hz")
    if json_path is not None:
        Path(json_path).write_text(json.dumps(doc, indent=1))
        print(f"wrote {quoted(json_path)}")
    if plot_path is not None:
        from rig.diagnostics.plots import campbell_plot

        campbell_plot(camp, crit, f_st0, Path(plot_path))
        print(f"wrote {quoted(plot_path)}")
    return 0


def simulate(plan: Plan, *, fs: float | None = None, out: Path, rig_id: str = "virtual") -> int:
    """``rig simulate``, with a scenario or without (``plan``): offline as fast as possible,
    to an NPZ with the keys of docs/design.md (the physics) or to the MCAP file the live
    rig's recorder would write (sensors, DAQ, truth with fault labels)."""
    out = Path(out)
    if out.suffix.lower() not in (".npz", ".mcap"):
        raise InputError(f"--out {out}: expected a .npz or .mcap file")
    if line := plan.describe():
        print(line)
    settle, duration = plan.settle_s, plan.duration_s
    show = progress("simulate")

    def shown(frac: float) -> None:
        show(frac, settle + frac * duration if frac > 0 else 0.0)

    if out.suffix.lower() == ".mcap":
        r = simulate_to_mcap(plan, out, rig_id=rig_id, progress=shown)
        show(1.0, settle + duration)
        print(run_line(duration, settle, r["fs_hz"], r["wall_s"], events=r["events"], contact=r["contact"]))
        print(f"wrote {quoted(out)}: {r['messages']} messages in {r['blocks']} blocks")
        return 0
    if plan.sensor_faults:
        print("(sensor faults act in the DAQ: not in an NPZ of the physics; write .mcap for them)")
    r = simulate_to_npz(plan, out, fs=fs, progress=shown)
    sim, data = r["simulator"], r["data"]
    print(f"model: {sim.model.ndof} DOF → {sim.red.n} (Craig–Bampton, modes to {sim.red.cutoff_hz:.0f} Hz),"
          f" built in {r['build_s']:.1f} s")
    print(run_line(duration, settle, r["fs_hz"], r["wall_s"], events=r["events"], contact=r["contact"]))
    if np.ptp(plan.profile.rpm) == 0 and duration >= 1.0:
        # the table `rig diagnose F.npz --f-m <frame mode>` prints for the vertical stations:
        # one analysis, the same defaults
        from sim.modal import stator_mode

        from rig.diagnostics.analysis import diagnose_arrays
        from rig.diagnostics.report import format_ratios

        f_frame = stator_mode(sim.model)
        names = [f"{s}_y" for s in STATIONS if f"{s}_y" in data]
        doc = diagnose_arrays({k: data[k] for k in names}, r["fs_hz"], data["rpm"], None,
                              {"units": {k: "m" for k in names}}, f_m_hz=f_frame, workers=1)
        print("\n".join(format_ratios(doc)))
        print(f"(as `rig diagnose {quoted(out)} --f-m {f_frame:.1f} --channels {','.join(names)}` reads it;"
              f" {f_frame:.1f} Hz: the model's 3# Frame mode)")
    else:
        for s in STATIONS:
            y = data.get(f"{s}_y")
            if y is not None:
                print(f"{s:10s} peak |y| {np.max(np.abs(y - y.mean())) * 1e6:8.2f} µm")
    print(f"wrote {quoted(out)}")
    return 0


def simulate_to_npz(plan: Plan, out: Path, *, fs: float | None = None, progress=None) -> dict:
    """``rig simulate --out F.npz``: the physics of the run at the step rate ``fs`` (default
    sim.fs), block by block with the scenario's physics faults acting from their block, into
    the NPZ of docs/design.md (with the scenario's document in ``scenario``)."""
    from rig.config import check_sample_rate
    from rig.source.simulated import compile_kernels
    from sim.faults import FaultSchedule
    from sim.simulate import Result, Simulator

    t0 = time.perf_counter()
    sim = Simulator(plan.cfg)
    build_s = time.perf_counter() - t0
    faults = FaultSchedule(sim, plan.physics_faults) if plan.physics_faults else None
    fs_used = float(fs or plan.cfg["sim"]["fs"])
    check_sample_rate(fs_used, sim.red.cutoff_hz, "--fs" if fs else "sim.fs")
    compile_kernels(sim, fs_used, lambda line: say(f"simulate: {line}"))
    # a physics fault acts from the first block at or after its onset, so those are the live
    # rig's blocks; without one any block gives the same numbers bit for bit, and 1 s ones
    # keep the progress bar moving without the cost of short blocks (~10 % at 40 ms)
    block_s = float(plan.cfg["run"]["block_s"]) if faults is not None else 1.0
    block = max(1, int(round(block_s * fs_used)))
    if progress is not None:
        progress(0.0)
    t0 = time.perf_counter()
    parts = []
    for p in sim.stream(plan.profile, block=block, fs=fs_used, settle=plan.settle_s, faults=faults):
        parts.append(p)
        if progress is not None:
            progress(float(p.t[-1] - plan.profile.t[0]) / plan.duration_s)
    wall_s = time.perf_counter() - t0
    res = Result.joined(parts)
    data = res.to_npz_dict(fs=fs_used)
    if plan.scenario is not None:
        data["scenario"] = np.array(json.dumps(plan.document))
    np.savez(out, **data)
    return {"simulator": sim, "data": data, "fs_hz": fs_used, "wall_s": wall_s, "build_s": build_s,
            "events": int(res.stats["events"] + res.stats.get("settle_events", 0)),
            "contact": float(res.contact.mean()), "files": [str(out)]}


def simulate_to_mcap(plan: Plan, out: Path, *, rig_id: str, progress=None) -> dict:
    """``rig simulate --out F.mcap``: the live rig's messages for ``plan`` (with a scenario's
    faults) straight into a file."""
    from replay.writer import LogWriter
    from rig.source.simulated import compile_kernels

    source = plan.source(rig_id=rig_id, start_ns=time.time_ns())
    compile_kernels(source.sim, source.fs_sim, lambda line: print(f"simulate: {line}", file=sys.stderr))
    t0 = time.perf_counter()
    if progress is not None:
        progress(0.0)
    n_blocks = contact_sum = events = 0
    with LogWriter(out, metadata=source.mcap_metadata()) as w:
        w.write_outgoing(source.status(state="starting", wall_ns=source.start_ns, sim_s=0.0, lag_s=0.0,
                                       overruns=0, blocks=0, rpm=float(source.profile.rpm[0]), speed_factor=0.0))
        sim_s = rpm = 0.0
        for blk in source.blocks():
            for m in blk.messages:
                w.write_outgoing(m)
            n_blocks += 1
            contact_sum += blk.contact_fraction
            events += int(blk.stats.get("events", 0))
            sim_s, rpm = blk.t_end_s, blk.rpm
            if n_blocks % int(round(0.5 / source.block_s)) == 0:   # a status every 0.5 s simulated
                w.write_outgoing(source.status(state="running", wall_ns=source.start_ns + int(sim_s * 1e9),
                                               sim_s=sim_s, lag_s=0.0, overruns=0, blocks=n_blocks,
                                               rpm=rpm, speed_factor=0.0))
            if progress is not None:
                progress(sim_s / source.duration_s)
        w.write_outgoing(source.status(state="finished", wall_ns=source.start_ns + int(sim_s * 1e9),
                                       sim_s=sim_s, lag_s=0.0, overruns=0, blocks=n_blocks, rpm=rpm,
                                       speed_factor=0.0, message="end of profile"))
        messages = w.messages
    return {"blocks": n_blocks, "messages": messages, "wall_s": time.perf_counter() - t0,
            "sim_s": sim_s, "events": events, "contact": contact_sum / max(n_blocks, 1),
            "files": [str(out)], "fs_hz": source.fs_sim}

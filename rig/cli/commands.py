"""``rig modal`` and ``rig simulate`` (with a scenario, to NPZ or MCAP): run the model, print a
summary, write files. Numerics live in sim/."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from rig.cli.terminal import progress, quoted, run_line, say
from rig.errors import InputError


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


def simulate(cfg: dict, *, rpm: float | None = None, ramp: tuple[float, float] | None = None,
             duration: float, fs: float | None = None, out: Path, rig_id: str = "virtual") -> int:
    """Offline run as fast as possible: NPZ with the keys of docs/design.md, or the MCAP file
    the live rig's recorder would write."""
    from rig.config import check_sample_rate
    from rig.source.simulated import compile_kernels
    from sim.simulate import Profile, Simulator

    out = Path(out)
    if out.suffix.lower() not in (".npz", ".mcap"):
        raise InputError(f"--out {out}: expected a .npz or .mcap file")
    profile = Profile.constant(rpm, duration) if ramp is None else Profile.ramp(ramp[0], ramp[1], duration)
    settle = float(cfg["sim"]["settle"])
    if out.suffix.lower() == ".mcap":
        show = progress("simulate")
        r = simulate_to_mcap(cfg, profile, out, rig_id=rig_id, progress=lambda f: show(f, settle + f * duration))
        show(1.0, settle + duration)
        print(run_line(duration, settle, r["fs_hz"], r["wall_s"], events=r["events"], contact=r["contact"]))
        print(f"wrote {quoted(out)}: {r['messages']} messages in {r['blocks']} blocks")
        return 0
    t0 = time.perf_counter()
    sim = Simulator(cfg)
    t_build = time.perf_counter() - t0
    fs_used = float(fs or cfg["sim"]["fs"])
    check_sample_rate(fs_used, sim.red.cutoff_hz, "--fs" if fs else "sim.fs")
    compile_kernels(sim, fs_used, lambda line: say(f"simulate: {line}"))
    show = progress("simulate")
    show(0.0, 0.0)
    res = sim.run(profile, fs=fs, settle=settle, progress=lambda f: show(f, settle + f * duration))
    data = res.to_npz_dict()
    np.savez(out, **data)
    st = res.stats
    print(f"model: {sim.model.ndof} DOF → {st['reduced_dofs']} (Craig–Bampton, modes to {st['cutoff_hz']:.0f} Hz),"
          f" built in {t_build:.1f} s")
    print(run_line(duration, settle, fs_used, st["wall_s"], events=st["events"], contact=float(res.contact.mean())))
    if ramp is None and duration >= 1.0:
        # the table `rig diagnose F.npz --f-m <frame mode>` prints for the vertical stations:
        # one analysis, the same defaults
        from sim.modal import stator_mode

        from rig.diagnostics.analysis import diagnose_arrays
        from rig.diagnostics.report import format_ratios

        f_frame = stator_mode(sim.model)
        names = [f"{s}_y" for s in ("disk1", "disk2", "support3", "frame3") if f"{s}_y" in res.y]
        doc = diagnose_arrays({k: data[k] for k in names}, fs_used, data["rpm"], None,
                              {"units": {k: "m" for k in names}}, f_m_hz=f_frame, workers=1)
        print("\n".join(format_ratios(doc)))
        print(f"(as `rig diagnose {quoted(out)} --f-m {f_frame:.1f} --channels {','.join(names)}` reads it;"
              f" {f_frame:.1f} Hz: the model's 3# Frame mode)")
    else:
        for s in ("disk1", "disk2", "support3", "frame3"):
            key = f"{s}_y"
            if key in res.y:
                print(f"{s:10s} peak |y| {np.max(np.abs(res.y[key] - res.y[key].mean())) * 1e6:8.2f} µm")
    print(f"wrote {quoted(out)}")
    return 0


def simulate_scenario(cfg: dict, scenario_path: str, *, out: Path, rpm=None, ramp=None, duration=None,
                     fs=None, rig_id: str = "virtual") -> int:
    """``rig simulate --scenario F``: the scenario's run to MCAP (sensors, DAQ, truth with
    fault labels) or NPZ (the physics with the faults; the scenario as JSON in ``scenario``)."""
    from rig.config import check_sample_rate
    from rig.source.scenario import describe, load_scenario, profile_for
    from rig.source.simulated import compile_kernels

    sc = load_scenario(scenario_path)
    rig = sc.rig_config(cfg)
    profile = profile_for(sc, rig, rpm, ramp, duration)
    print(describe(sc))
    rig = dict(rig)
    rig["sim"] = {**rig["sim"], "settle": sc.settle_s(rig)}
    settle, duration_s = sc.settle_s(rig), float(profile.t[-1] - profile.t[0])
    if Path(out).suffix.lower() == ".mcap":
        show = progress("simulate")
        r = simulate_to_mcap(rig, profile, Path(out), rig_id=rig_id, faults=sc.faults,
                             progress=lambda f: show(f, settle + f * duration_s),
                             fault_seed=int(rig["daq"]["seed"]), scenario=sc.to_dict())
        show(1.0, settle + duration_s)
        print(run_line(duration_s, settle, r["fs_hz"], r["wall_s"], events=r["events"], contact=r["contact"]))
        print(f"wrote {quoted(out)}: {r['messages']} messages in {r['blocks']} blocks")
        return 0
    from sim.faults import FaultSchedule
    from sim.simulate import Simulator

    if sc.sensor_faults:
        print("(sensor faults act in the DAQ: not in an NPZ of the physics; write .mcap for them)")
    sim = Simulator(rig)
    sched = FaultSchedule(sim, sc.physics_faults) if sc.physics_faults else None
    fs_used = float(fs or rig["sim"]["fs"])
    check_sample_rate(fs_used, sim.red.cutoff_hz, "--fs" if fs else "sim.fs")
    compile_kernels(sim, fs_used, lambda line: say(f"simulate: {line}"))
    block = max(1, int(round(float(rig["run"]["block_s"]) * fs_used)))
    show = progress("simulate")
    show(0.0, 0.0)
    t0 = time.perf_counter()
    parts = []
    for p in sim.stream(profile, block=block, fs=fs_used, settle=settle, faults=sched):
        parts.append(p)
        done = float(p.t[-1] - profile.t[0])
        show(done / duration_s, settle + done)
    wall_s = time.perf_counter() - t0
    res = parts[0]
    data = {"t": np.concatenate([p.t for p in parts]), "rpm": np.concatenate([p.rpm for p in parts])}
    for k in res.y:
        data[k] = np.concatenate([p.y[k] for p in parts])
        data[k + "_vel"] = np.concatenate([p.v[k] for p in parts])
    data["bearing3_contact"] = np.concatenate([p.contact for p in parts])
    fb = np.concatenate([p.bearing_force for p in parts])
    data["bearing3_force_y"], data["bearing3_force_z"] = fb[:, 0], fb[:, 1]
    data["fs"] = np.array(fs_used)
    data["scenario"] = np.array(json.dumps(sc.to_dict()))
    np.savez(out, **data)
    print(run_line(duration_s, settle, fs_used, wall_s, contact=float(np.mean(data["bearing3_contact"]))))
    print(f"wrote {quoted(out)}")
    return 0


def run_scenario(cfg: dict, scenario_path: str, *, rpm=None, ramp=None, duration=None, rig_id: str,
                speed_factor: float, record, zenoh_config, view: bool = False) -> int:
    """``rig run --scenario F``: the live rig running the scenario."""
    from rig.cli import nodes
    from rig.source.scenario import describe, load_scenario, profile_for

    sc = load_scenario(scenario_path)
    rig = sc.rig_config(cfg)
    profile = profile_for(sc, rig, rpm, ramp, duration)
    rig["sim"] = {**rig["sim"], "settle": sc.settle_s(rig)}
    print(describe(sc))
    return nodes.run(rig, profile=profile, rig_id=rig_id, speed_factor=speed_factor, record=record,
                     zenoh_config=zenoh_config, faults=sc.faults, fault_seed=int(rig["daq"]["seed"]),
                     scenario=sc.to_dict(), view=view)


def simulate_to_mcap(cfg: dict, profile, out: Path, *, rig_id: str, progress=None,
                     faults=(), fault_seed: int = 0, scenario: dict | None = None) -> dict:
    """``rig simulate --out F.mcap``: the live rig's messages straight into a file (with a
    scenario's faults, rig.source.scenario)."""
    from replay.writer import LogWriter
    from rig.source.simulated import RigSource, compile_kernels

    source = RigSource(cfg, profile, rig_id=rig_id, start_ns=time.time_ns(),
                       block_s=float(cfg["run"]["block_s"]), faults=faults, fault_seed=fault_seed,
                       scenario=scenario)
    compile_kernels(source.sim, source.fs_sim, lambda line: print(f"simulate: {line}", file=sys.stderr))
    t0 = time.perf_counter()
    if progress is not None:
        progress(0.0)
    n_blocks = contact_sum = events = 0
    with LogWriter(out, metadata=source.mcap_metadata()) as w:
        w.write_outgoing(source.status(state="starting", wall_ns=source.start_ns, sim_s=0.0, lag_s=0.0,
                                       overruns=0, blocks=0, rpm=float(profile.rpm[0]), speed_factor=0.0))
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

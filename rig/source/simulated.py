"""The rig as a message source: simulation → sensors → wire messages, block by block.

No sockets and no clock here: ``RigSource`` yields the messages of each block as fast as
it can compute them. ``rig run`` paces and publishes them; ``rig simulate --out F.mcap``
writes them straight to a file, so both produce the same bytes.

Faults (a scenario's, rig.source.scenario): the physics faults go to the simulator as a per-block
schedule (sim.faults), the sensor faults act around the DAQ (sensors.faults: a lost block
is not sent, its sequence number skipped); every block's ``truth`` message carries their
labels. ``cfg`` must already hold the built-in faults (``sim.faults.apply_to_config``).
:meth:`RigSource.arrays` gives the measured channels as arrays instead of messages.
"""

from __future__ import annotations

import functools
import itertools
import math
import platform
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata

import numpy as np

from rig import wire_pb2 as pb
from rig.bus import wire
from rig.config import ConfigError, check_sample_rate
from rig.source.pacing import Ahead
from sensors.daq import CHANNELS, Daq, to_engineering
from sensors.faults import SensorFault, SensorFaultRuntime
from sim.faults import Fault, FaultSchedule
from sim.simulate import Profile, Simulator

# Physics blocks computed ahead of their measurement (rig.source.pacing.Ahead): one in hand,
# one more ready
PHYSICS_AHEAD = 2


@dataclass
class Block:
    """The messages of one block and where the simulation stands after it."""
    messages: list[wire.Outgoing]
    t_end_s: float          # simulated time at the end of the block, since the run start
    rpm: float
    contact_fraction: float
    stats: dict = field(default_factory=dict)


def compile_kernels(sim: Simulator, fs_hz: float, say: Callable[[str], None], *, quiet_s: float = 1.0) -> float:
    """Integrate two steps, so that numba compiles the integrator (or loads it from its
    cache) now, before any timed or paced run; ``say`` so when it takes longer than
    ``quiet_s`` (a first call compiles for tens of seconds; a cached load takes ~0.05 s).
    Returns the seconds it took."""
    t0 = time.perf_counter()
    done, failed = threading.Event(), []

    def work() -> None:
        try:
            sim.run(Profile.constant(1000.0, 2.0 / fs_hz), fs=fs_hz)
        except BaseException as e:  # noqa: BLE001 - raised in the caller's thread
            failed.append(e)
        finally:
            done.set()

    threading.Thread(target=work, name="rig-compile", daemon=True).start()
    if not done.wait(quiet_s):
        say("compiling the integrator (once; cached for later runs) ...")
        done.wait()
        say(f"compiled in {time.perf_counter() - t0:.0f} s")
    if failed:
        raise failed[0]
    return time.perf_counter() - t0


def software_version() -> str:
    try:
        return importlib_metadata.version("virtual-rotor-rig")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


class RigSource:
    """Blocks of messages for ``profile`` (times from 0 at the profile start).

    ``start_ns`` is the epoch time of t = 0; every message time derives from it and the
    sample counts, never from the wall clock, so the data are the same offline and live.
    """

    def __init__(self, cfg: dict, profile: Profile, *, rig_id: str = wire.DEFAULT_RIG_ID,
                 start_ns: int = 0, block_s: float = 0.04, simulator: Simulator | None = None,
                 settle_s: float | None = None, faults: list | tuple = (), fault_seed: int = 0,
                 scenario: dict | None = None):
        self.cfg, self.profile, self.rig_id, self.start_ns = cfg, profile, rig_id, int(start_ns)
        self.sim = simulator or Simulator(cfg)
        self.faults = list(faults)
        phys = [f for f in self.faults if isinstance(f, Fault)]
        other = [f for f in self.faults if not isinstance(f, (Fault, SensorFault))]
        if other:
            raise ValueError(f"faults: not a fault: {other[0]!r}")
        self.schedule = FaultSchedule(self.sim, phys) if phys else None
        self.sensor_faults = SensorFaultRuntime([f for f in self.faults if isinstance(f, SensorFault)],
                                                seed=fault_seed)
        self.scenario = scenario
        self.fs_sim = float(cfg["sim"]["fs"])
        check_sample_rate(self.fs_sim, self.sim.red.cutoff_hz, "sim.fs")
        # probes are gapped with the rotor at rest (installation practice): they read the
        # displacement from the static equilibrium under gravity, not from the bearing axis
        rest_m = dict(zip(self.sim.labels, self.sim.O @ self.sim.q_static))
        try:
            self.daq = Daq(cfg, self.fs_sim, rest_position_m=rest_m)
        except ValueError as e:               # a sensor/DAQ combination the config cannot run
            raise ConfigError(str(e)) from None
        self.block_steps = max(1, int(round(block_s * self.fs_sim)))
        self.block_s = self.block_steps / self.fs_sim
        self.settle_s = float(cfg["sim"]["settle"]) if settle_s is None else settle_s
        self.calibration = self.daq.calibration()
        self._cal = {ch: wire.calibration_message(c) for ch, c in self.calibration.items()}
        self._seq: dict[str, int] = {}
        self.duration_s = float(profile.t[-1] - profile.t[0])
        t_first = float(profile.t[0])
        # a physics fault acts from the first block starting at or after its onset
        self.effective_onset_s = {
            id(f): (f.onset_s if f.onset_s <= t_first or not isinstance(f, Fault) else
                    t_first + math.ceil((f.onset_s - t_first) / self.block_s - 1e-9) * self.block_s)
            for f in self.faults}

    # ------------------------------------------------------------------ metadata
    def meta(self) -> dict:
        """What the ``meta`` queryable answers and the MCAP metadata records hold."""
        return {
            "rig_id": self.rig_id,
            "start_ns": self.start_ns,
            "config": self.cfg,
            "calibration": self.calibration,
            "profile": {"t_s": list(map(float, self.profile.t)),
                        "rpm": list(map(float, self.profile.rpm))},
            "block_s": self.block_s,
            "model": self.model_summary,
            **({"scenario": self.scenario} if self.scenario is not None else {}),
            "software": {"name": "virtual-rotor-rig", "version": software_version(),
                         "python": sys.version.split()[0], "platform": platform.platform()},
        }

    @functools.cached_property
    def model_summary(self) -> dict:
        """What the rig's linear model says that a recording's reader may compare with:
        the 3# Frame local mode at standstill (`rig modal`'s stator mode, Hz)."""
        from sim.modal import stator_mode

        return {"frame_mode_hz": stator_mode(self.sim.model, 0.0)}

    def mcap_metadata(self) -> dict[str, dict[str, str]]:
        name, data = wire.meta_record(self.meta())
        return {name: data}

    # ------------------------------------------------------------------ blocks
    def _next_seq(self, key: str) -> int:
        s = self._seq.get(key, 0)
        self._seq[key] = s + 1
        return s

    def _ns(self, t_s: float) -> int:
        return self.start_ns + int(round(t_s * 1e9))

    def prime(self) -> None:
        """Run the settle and the first block's physics now, and the model's modes for the
        meta (a live rig does this before its clock starts); message times are made later,
        from ``start_ns`` as it is then."""
        self.model_summary  # noqa: B018 (computed now, not on the clock)
        if getattr(self, "_stream", None) is None:
            self._stream = self.sim.stream(self.profile, block=self.block_steps, settle=self.settle_s,
                                           faults=self.schedule)
            self._pending = next(self._stream, None)

    def blocks(self) -> Iterator[Block]:
        """The run's blocks in order. The physics of the next block is computed on a thread
        while this one is measured and encoded: the kernel releases the GIL, so on two cores
        a block costs the larger of the two instead of their sum (at 8 × 409.6 kHz the DAQ
        and the encoding are a third of it)."""
        self.prime()
        if self._pending is not None:
            r, self._pending = self._pending, None
            yield self._block(r)
        physics = Ahead(self._stream, PHYSICS_AHEAD)
        try:
            while (r := physics.get()) is not None:
                yield self._block(r)
        finally:
            physics.close()

    def _measure(self, r):
        """The DAQ's block for simulator block r, with the sensor faults: (MeasuredBlock,
        channels lost, keyphasor pulses that fired)."""
        t0_s = float(r.t[0])
        t_end = float(r.t[-1]) + 1.0 / self.fs_sim
        self.sensor_faults.before(self.daq, t0_s, t_end)
        mb = self.daq.process(t0_s, r.rpm, r.shaft_angle, r.y, r.v)
        lost, kp = self.sensor_faults.after(t0_s, t_end, mb.keyphasor_times_s)
        return mb, lost, kp

    def fault_labels(self, t0_s: float, t_end_s: float) -> list[pb.FaultLabel]:
        """Labels of every fault of the run for the block [t0_s, t_end_s) (profile time
        from the run start): effective onset, active or not."""
        out = []
        for f in self.faults:
            on = self.effective_onset_s[id(f)]
            active = (t0_s - 1.0 / self.fs_sim >= on - 1e-9) if isinstance(f, Fault) else f.active(t0_s, t_end_s)
            out.append(pb.FaultLabel(name=f.label, severity=float(f.severity), onset_ns=self._ns(on),
                                     active=bool(active)))
        return out

    def clearance_at(self, t_block_s: float) -> float:
        if self.schedule is None:
            return float(self.cfg["bearing3"]["clearance"])
        return float(self.schedule(t_block_s).clearance)

    def arrays(self) -> dict:
        """The whole run measured, as arrays instead of messages: ``channels`` (engineering
        units, NaN where a block was lost), ``fs_hz``, ``t0_s`` (first sample, s), ``rpm``
        (the speed readings at the block centres, interpolated per sample), ``keyphasor_s``
        (pulses, s), ``units``, ``truth`` (per block: t0_s, contact fraction, clearance,
        fault labels as dicts)."""
        chans: dict[str, list[np.ndarray]] = {c: [] for c in CHANNELS}
        kps, sp_t, sp_v, truth = [], [], [], []
        t0 = None
        fs = self.daq.fs_hz
        self.prime()
        pend, self._pending = self._pending, None
        for r in itertools.chain([pend] if pend is not None else [], self._stream):
            mb, lost, kp = self._measure(r)
            if t0 is None:
                t0 = mb.t0_s
            for c, v in mb.counts.items():
                x = to_engineering(v, self.calibration[c])
                chans[c].append(np.full(len(x), np.nan) if c in lost else x)
            kps.append(kp)
            t_end = float(r.t[-1]) + 1.0 / self.fs_sim
            sp_t.append(0.5 * (float(r.t[0]) + t_end))
            sp_v.append(mb.speed_rpm)
            truth.append({"t0_s": float(r.t[0]), "contact_fraction": float(np.mean(r.contact)),
                          "clearance_m": self.clearance_at(float(r.t[0]) - 1.0 / self.fs_sim),
                          "faults": [{"name": lb.name, "severity": lb.severity,
                                      "onset_s": (lb.onset_ns - self.start_ns) / 1e9, "active": lb.active}
                                     for lb in self.fault_labels(float(r.t[0]), t_end)]})
        out = {c: np.concatenate(v) if v else np.zeros(0) for c, v in chans.items()}
        n = len(out[CHANNELS[0]])
        t = (t0 or 0.0) + np.arange(n) / fs
        return {"channels": out, "fs_hz": fs, "t0_s": float(t0 or 0.0),
                "rpm": np.interp(t, sp_t, sp_v) if sp_t else np.zeros(0),
                "keyphasor_s": np.concatenate(kps) if kps else np.zeros(0),
                "units": {c: self.calibration[c]["unit"] for c in CHANNELS}, "truth": truth}

    def _block(self, r) -> Block:
        """Messages for the samples at r.t; the block covers [r.t[0], r.t[-1] + 1/fs)."""
        t0_s = float(r.t[0])
        mb, lost, kp_s = self._measure(r)
        out: list[wire.Outgoing] = []
        t0_ns = self._ns(mb.t0_s)
        for ch, counts in mb.counts.items():
            key = wire.topic(self.rig_id, "sensor", ch)
            seq = self._next_seq(key)
            if ch in lost:
                continue          # lost on the way: the sequence number is gone with it
            out.append(wire.Outgoing(key, "rig.v1.SampleBlock",
                                     wire.sample_block(ch, self._cal[ch], t0_ns, mb.fs_hz, seq, counts),
                                     t0_ns, seq))
        t_end = float(r.t[-1]) + 1.0 / self.fs_sim
        t_mid_ns = self._ns(0.5 * (t0_s + t_end))
        key = wire.topic(self.rig_id, "speed")
        seq = self._next_seq(key)
        out.append(wire.Outgoing(key, "rig.v1.Speed", pb.Speed(
            t_ns=t_mid_ns, rpm=mb.speed_rpm, sequence=seq).SerializeToString(), t_mid_ns, seq))
        key = wire.topic(self.rig_id, "keyphasor")
        seq = self._next_seq(key)
        kp = pb.Keyphasor(t0_ns=self._ns(t0_s), t_end_ns=self._ns(t_end), sequence=seq)
        kp.pulse_ns.extend(int(self.start_ns + round(t * 1e9)) for t in kp_s)
        out.append(wire.Outgoing(key, "rig.v1.Keyphasor", kp.SerializeToString(), kp.t0_ns, seq))
        key = wire.topic(self.rig_id, "truth")
        seq = self._next_seq(key)
        fb = np.hypot(r.bearing_force[:, 0], r.bearing_force[:, 1]) if len(r.t) else np.zeros(1)
        contact = float(np.mean(r.contact)) if len(r.t) else 0.0
        truth = pb.GroundTruth(t0_ns=self._ns(t0_s), t_end_ns=self._ns(t_end), contact_fraction=contact,
                               contact_events=len(r.event_times),
                               bearing_force_peak_n=float(np.max(fb)),
                               clearance_m=self.clearance_at(t0_s - 1.0 / self.fs_sim), sequence=seq)
        truth.faults.extend(self.fault_labels(t0_s, t_end))
        out.append(wire.Outgoing(key, "rig.v1.GroundTruth", truth.SerializeToString(), truth.t0_ns, seq))
        return Block(out, t_end, float(r.rpm[-1]), contact, r.stats)

    def status(self, *, state: str, wall_ns: int, sim_s: float, lag_s: float, overruns: int,
               blocks: int, rpm: float, speed_factor: float, message: str = "",
               node: str = "rig") -> wire.Outgoing:
        key = wire.topic(self.rig_id, "status")
        seq = self._next_seq(key)
        st = pb.RigStatus(node=node, state=state, wall_ns=wall_ns, sim_ns=int(round(sim_s * 1e9)),
                          lag_s=lag_s, overruns=overruns, blocks=blocks, rpm=rpm,
                          speed_factor=speed_factor, sequence=seq, message=message)
        return wire.Outgoing(key, "rig.v1.RigStatus", st.SerializeToString(), wall_ns, seq)
